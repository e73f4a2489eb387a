"""Dual manipulators pushing a box with friction, eq. (17) of the paper (Table III, Figs. 5 and 8)."""

from __future__ import annotations

import numpy as np

from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task
from sdlcs.model.preset import Preset
from sdlcs.presets import params as chk

__all__ = ["dual_manipulators"]


def dual_manipulators(delta: float = 0.3, *, alpha: float = 4.0, u_max: float = np.inf, lambda_wc: float = 50.0,
                      psi_model: str = "state", share_stiffness_draw: bool = True, dt: float = 0.033, N: int = 20,
                      m: float = 1.0, k: float = 100.0, mu: float = 0.1, g: float = 9.81, M: float = 50.0,
                      R: float = 1.0, eps: float = 0.0042, noise_std: float = 2e-4, mu_std: float = 1e-4,
                      inv_k_std: float = 1e-4) -> Preset:
    """The dual manipulators, pinned as in BENCHMARKS.md.

    Parameters
    ----------
    delta : float
        The joint budget Δ.
    alpha : float
        Box damping; the paper's "α ẋ1 = ..." is read as α ẋ2 = λ1 − λ2 + λ+ − λ− with the
        box's α = 4 (a choice).
    u_max : float
        Input bound (a choice: unbounded).
    lambda_wc : float
        Worst-case λ and λ_u (a choice: 50).
    psi_model : str
        ψ sources (a choice: "state").
    share_stiffness_draw : bool
        One draw of 1/k shared by both arm contacts (a choice; with ``inv_k_std = 0`` there
        is no draw to share).

    Raises
    ------
    TaskError, ModelTypeError
        For an argument of the wrong type or outside its range (named, before anything is built).
    """
    name = "dual_manipulators"
    N, u_max, lambda_wc, psi_model = chk.common(name, N, u_max, lambda_wc, psi_model)
    share_stiffness_draw = chk.flag(name, "share_stiffness_draw", share_stiffness_draw)
    alpha, dt, m, k, M, R, eps = chk.each(chk.positive, name, alpha=alpha, dt=dt, m=m, k=k, M=M, R=R, eps=eps)
    g = chk.number(name, "g", g)
    mu, noise_std, mu_std, inv_k_std = chk.each(chk.nonnegative, name, mu=mu, noise_std=noise_std, mu_std=mu_std,
                                                inv_k_std=inv_k_std)
    Ac = np.zeros((6, 6))
    Ac[0, 1] = Ac[2, 3] = Ac[4, 5] = 1.0
    Bc = np.zeros((6, 2))
    Bc[3, 0] = Bc[5, 1] = 1.0
    Cc = np.zeros((6, 5))
    Cc[1] = np.array([1.0, -1.0, 0.0, 1.0, -1.0]) / alpha
    D = np.zeros((5, 6))
    D[0, 0], D[0, 2] = 1.0, -1.0
    D[1, 4], D[1, 0] = 1.0, -1.0
    E = np.zeros((5, 2))
    F = np.zeros((5, 5))
    F[0, 0] = F[1, 1] = 1.0 / k
    F[2, 3] = F[2, 4] = -1.0
    F[3] = [1.0, -1.0, 1.0, 1.0, -1.0]
    F[4] = [-1.0, 1.0, 1.0, -1.0, 1.0]
    h = np.array([0.0, 0.0, mu * m * g, 0.0, 0.0])
    W = np.zeros((6, 6))
    W[0, 0] = noise_std ** 2
    std_F = np.zeros((5, 5))
    std_F[0, 0] = std_F[1, 1] = inv_k_std
    shared = ((("F", 0, 0), ("F", 1, 1)),) if share_stiffness_draw and inv_k_std > 0 else ()
    system = SDLCS.from_continuous(Ac, Bc, Cc, np.zeros(6), D, E, F, h, dt, W=W, std_F=std_F,
                                   std_h=[0.0, 0.0, m * g * mu_std, 0.0, 0.0], shared=shared,
                                   name="dual_manipulators",
                                   state_names=("box position", "box velocity", "left arm position",
                                                "left arm velocity", "right arm position", "right arm velocity"),
                                   input_names=("left arm", "right arm"),
                                   contact_names=("left contact", "right contact", "gamma", "lambda+", "lambda-"))
    e1 = np.eye(6)[0]
    share = 1.0 / (2 * N)
    cons = (
        ChanceConstraint(e1, lo=-0.17, steps=range(N), share=share, name="x1"),
        ChanceConstraint(e1, lo=-0.01, hi=0.01, steps=(N,), share=share, name="x1_N"),
    )
    task = Task(N=N, x0=[0.1, -1.1, 0.0, 0.0, 0.1, 0.0], Q=np.zeros((6, 6)), R=R * np.eye(2), delta=delta,
                eps=eps, M=M, lambda_u=lambda_wc, lambda_wc=lambda_wc, u_min=-u_max, u_max=u_max,
                constraints=cons, psi_model=psi_model)
    return Preset(name="dual_manipulators", system=system, task=task, table_deltas=(0.5, 0.4, 0.3, 0.2),
                  paper_rates={"miqpcc": (0.419, 0.317, 0.257, 0.217), "erm": (1.0, 1.0, 1.0), "ccc": 1.0},
                  choices={"alpha": alpha, "u_max": u_max, "lambda_wc": lambda_wc, "psi_model": psi_model,
                           "share_stiffness_draw": share_stiffness_draw},
                  constrained_state=0, table="Table III")
