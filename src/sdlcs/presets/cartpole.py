"""Cartpole with soft walls, eq. (15) of the paper (Table I, Figs. 3 and 6)."""

from __future__ import annotations

import numpy as np

from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task
from sdlcs.model.preset import Preset
from sdlcs.presets import params as chk

__all__ = ["cartpole"]


def cartpole(delta: float = 0.1, *, u_max: float = 3.0, lambda_wc: float = 1.0, psi_model: str = "param",
             dt: float = 0.033, N: int = 20, g: float = 9.81, m_p: float = 0.1, m_c: float = 1.0, l: float = 0.5,
             d: float = 0.15, k1: float = 10.0, k2: float = 10.0, M: float = 100.0, R: float = 0.01,
             eps: float = 0.002, noise_std: float = 2e-4, stiffness_std: float = 1e-5) -> Preset:
    """The cartpole with soft walls, pinned as in BENCHMARKS.md.

    Parameters
    ----------
    delta : float
        The joint budget Δ.
    u_max : float
        Input bound |u| <= u_max (a choice: the paper says only "bounded").
    lambda_wc : float
        Worst-case λ for propagation and λ_u (a choice; λ_u = λ_wc).
    psi_model : str
        ψ sources (a choice: "param").
    Other parameters are the paper's values.

    Raises
    ------
    TaskError, ModelTypeError
        For an argument of the wrong type or outside its range (named, before anything is built).
    """
    name = "cartpole"
    N, u_max, lambda_wc, psi_model = chk.common(name, N, u_max, lambda_wc, psi_model)
    dt, m_p, m_c, l, k1, k2, M, R, eps = chk.each(chk.positive, name, dt=dt, m_p=m_p, m_c=m_c, l=l, k1=k1, k2=k2,
                                                  M=M, R=R, eps=eps)
    g, d = chk.each(chk.number, name, g=g, d=d)
    noise_std, stiffness_std = chk.each(chk.nonnegative, name, noise_std=noise_std, stiffness_std=stiffness_std)
    Ac = np.zeros((4, 4))
    Ac[0, 2] = Ac[1, 3] = 1.0
    Ac[2, 1] = g * m_p / m_c
    Ac[3, 1] = g * (m_c + m_p) / (l * m_c)
    Bc = np.array([[0.0], [0.0], [1.0 / m_c], [1.0 / (l * m_c)]])
    Cc = np.zeros((4, 2))
    Cc[3] = [1.0 / (l * m_p), -1.0 / (l * m_p)]
    D = np.array([[-1.0, l, 0.0, 0.0], [1.0, -l, 0.0, 0.0]])
    E = np.zeros((2, 1))
    F = np.diag([1.0 / k1, 1.0 / k2])
    h = np.array([d, d])
    W = np.diag([noise_std ** 2, noise_std ** 2, 0.0, 0.0])
    system = SDLCS.from_continuous(Ac, Bc, Cc, np.zeros(4), D, E, F, h, dt, W=W,
                                   std_F=np.diag([stiffness_std, stiffness_std]), name="cartpole",
                                   state_names=("cart position", "pole angle", "cart velocity", "pole rate"),
                                   input_names=("force",), contact_names=("wall 1", "wall 2"))
    e1, e2 = np.eye(4)[0], np.eye(4)[1]
    share = 1.0 / (4 * N)
    cons = (
        ChanceConstraint(e1, hi=0.05, steps=range(N), share=share, name="x1"),
        ChanceConstraint(e2, hi=0.15, steps=range(N), share=share, name="x2"),
        ChanceConstraint(e1, lo=-0.02, hi=0.02, steps=(N,), share=share, name="x1_N"),
        ChanceConstraint(e2, lo=-0.04, hi=0.04, steps=(N,), share=share, name="x2_N"),
    )
    task = Task(N=N, x0=[-0.15, 0.0, 0.0, 0.0], Q=np.zeros((4, 4)), R=[[R]], delta=delta, eps=eps, M=M,
                lambda_u=lambda_wc, lambda_wc=lambda_wc, u_min=-u_max, u_max=u_max, constraints=cons,
                psi_model=psi_model)
    return Preset(name="cartpole", system=system, task=task, table_deltas=(0.5, 0.2, 0.1, 0.02),
                  paper_rates={"miqpcc": (0.190, 0.147, 0.085, 0.020), "erm": (0.75, 1.0, 1.0), "ccc": 0.91},
                  choices={"u_max": u_max, "lambda_wc": lambda_wc, "psi_model": psi_model},
                  constrained_state=1, table="Table I")
