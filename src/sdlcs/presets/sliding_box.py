"""Sliding box with Coulomb friction, eq. (16) of the paper (Table II, Figs. 4 and 7)."""

from __future__ import annotations

import numpy as np

from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task
from sdlcs.model.preset import Preset
from sdlcs.presets import params as chk

__all__ = ["sliding_box"]


def sliding_box(delta: float = 0.1, *, u_max: float = np.inf, lambda_wc: float = 100.0, psi_model: str = "full",
                dt: float = 0.033, N: int = 20, alpha: float = 4.0, m: float = 1.0, mu: float = 0.1,
                g: float = 9.81, M: float = 100.0, R: float = 0.01, eps: float = 0.01, noise_std: float = 4e-4,
                mu_std: float = 1e-5) -> Preset:
    """The sliding box with friction, pinned as in BENCHMARKS.md.

    Parameters
    ----------
    delta : float
        The joint budget Δ.
    u_max : float
        Input bound (a choice: unbounded).
    lambda_wc : float
        Worst-case λ and λ_u (a choice: 100).
    psi_model : str
        ψ sources (a choice: "full").

    Raises
    ------
    TaskError, ModelTypeError
        For an argument of the wrong type or outside its range (named, before anything is built).
    """
    name = "sliding_box"
    N, u_max, lambda_wc, psi_model = chk.common(name, N, u_max, lambda_wc, psi_model)
    dt, alpha, m, M, R, eps = chk.each(chk.positive, name, dt=dt, alpha=alpha, m=m, M=M, R=R, eps=eps)
    g = chk.number(name, "g", g)
    mu, noise_std, mu_std = chk.each(chk.nonnegative, name, mu=mu, noise_std=noise_std, mu_std=mu_std)
    Ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    Bc = np.array([[0.0], [1.0 / alpha]])
    Cc = np.array([[0.0, 0.0, 0.0], [0.0, 1.0 / alpha, -1.0 / alpha]])
    D = np.zeros((3, 2))
    E = np.array([[0.0], [1.0], [-1.0]])
    F = np.array([[0.0, -1.0, -1.0], [1.0, 1.0, -1.0], [1.0, -1.0, 1.0]])
    h = np.array([mu * m * g, 0.0, 0.0])
    W = np.diag([noise_std ** 2, 0.0])
    system = SDLCS.from_continuous(Ac, Bc, Cc, np.zeros(2), D, E, F, h, dt, W=W,
                                   std_h=[m * g * mu_std, 0.0, 0.0], name="sliding_box",
                                   state_names=("position", "velocity"), input_names=("force",),
                                   contact_names=("gamma", "lambda+", "lambda-"))
    e1, e2 = np.eye(2)
    share = 1.0 / (2 * N)
    cons = (
        ChanceConstraint(e1, lo=0.885, steps=range(N), share=share, name="x1"),
        ChanceConstraint(e1, lo=0.89, hi=0.91, steps=(N,), share=share, name="x1_N"),
        ChanceConstraint(e2, lo=-0.1, hi=0.1, steps=(N,), share=share, name="x2_N"),
    )
    task = Task(N=N, x0=[1.0, -1.0], Q=np.zeros((2, 2)), R=[[R]], delta=delta, eps=eps, M=M,
                lambda_u=lambda_wc, lambda_wc=lambda_wc, u_min=-u_max, u_max=u_max, constraints=cons,
                psi_model=psi_model)
    return Preset(name="sliding_box", system=system, task=task, table_deltas=(0.5, 0.1, 0.01, 0.002),
                  paper_rates={"miqpcc": (0.080, 0.051, 0.027, 0.010), "erm": (1.0, 1.0, 1.0), "ccc": 0.91},
                  choices={"u_max": u_max, "lambda_wc": lambda_wc, "psi_model": psi_model},
                  constrained_state=0, table="Table II")
