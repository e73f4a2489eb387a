"""Task transforms: new tasks made from a task, used by the methods beyond the paper.

- :func:`split_task`: one one-sided chance constraint per (row, step), with its own
  right-hand side and risk share (risk allocation, certification);
- :func:`subtask`: the shrinking-horizon re-plan at step t from a measured state (closed loop);
- :func:`replace_x0`: another initial mean.

Each returns an ordinary :class:`~sdlcs.model.task.Task`, validated like any other.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdlcs.errors import TaskError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task

__all__ = ["split_task", "subtask", "replace_x0", "BUDGET_RULES"]

#: Remaining-budget rules of a shrinking-horizon re-plan (:func:`subtask`).
BUDGET_RULES = ("allocated", "full")


def split_task(task: Task, b: Any = None, shares: Any = None, comp_share: float | None = None,
               delta: float | None = None) -> Task:
    """A copy of ``task`` with one one-sided chance constraint per (row, step).

    The one-sided inequalities of the result are those of ``task.inequalities()``, in the
    same order, with the right-hand sides ``b`` and the shares ``shares`` (fractions of Δ)
    where given.

    Parameters
    ----------
    task : Task
    b : array_like (L,), optional
        New right-hand sides ``a_l' x_{k_l} <= b_l`` (e.g. tightened bounds).
    shares : array_like (L,), optional
        New risk shares, each in (0, 1].
    comp_share : float, optional
        New risk share of each complementarity pair.
    delta : float, optional
        New Δ.
    """
    ineq = task.inequalities()
    L = len(ineq)
    b = ineq.b if b is None else np.asarray(b, dtype=float)
    sh = ineq.share if shares is None else np.asarray(shares, dtype=float)
    if b.shape != (L,) or sh.shape != (L,):
        raise TaskError(f"split_task: b and shares need one entry per one-sided inequality ({L}), got "
                        f"{b.shape} and {sh.shape}")
    cons = tuple(ChanceConstraint(ineq.a[l], hi=float(b[l]), steps=(int(ineq.k[l]),), share=float(sh[l]),
                                  name=task.constraints[int(ineq.constraint[l])].name)
                 for l in range(L))
    kw: dict[str, Any] = {"constraints": cons}
    if comp_share is not None:
        kw["comp_share"] = float(comp_share)
    if delta is not None:
        kw["delta"] = float(delta)
    return task.replace(**kw)


def subtask(system: SDLCS, task: Task, t: int, x0: np.ndarray, budget: str = "allocated") -> Task:
    """The task of a shrinking-horizon re-plan at step ``t`` from the measured state ``x0``.

    It covers the remaining horizon N − t from ``x0`` with Σ_0 = 0, and keeps the state
    inequalities at the steps still to come (k > t, shifted by −t); those at k <= t are
    decided by the measured states.  The remaining budget follows ``budget``:

    - ``"allocated"``: every remaining inequality and complementarity pair keeps the
      individual risk the open-loop Boole split (eqs. (6)-(8)) gave it, so the risks add up
      to Δ minus the risk allocated to the steps already executed;
    - ``"full"``: the remaining risks are scaled to add up to the whole budget again (the
      "re-spend Δ" rule of many stochastic MPC schemes; no guarantee).

    Parameters
    ----------
    system, task
        The original (open-loop) problem.
    t : int
        The current step, 0 <= t < N.
    x0 : ndarray (nx,)
        The measured state.
    budget : {"allocated", "full"}
        The remaining-budget rule.
    """
    if budget not in BUDGET_RULES:
        raise TaskError(f"budget must be one of {BUDGET_RULES}, got {budget!r}")
    N = task.N
    if not 0 <= t < N:
        raise TaskError(f"subtask: t must be in 0..{N - 1}, got {t}")
    ineq = task.inequalities()
    keep = ineq.k > t
    theta = task.theta(system)
    n_pairs = (N - t) * system.nc
    risk = ineq.share[keep] * task.delta
    f = 1.0
    if budget == "full":
        total = task.total_risk(system) * task.delta
        f = total / (risk.sum() + theta * n_pairs)
    cons = tuple(ChanceConstraint(ineq.a[l], hi=float(ineq.b[l]), steps=(int(ineq.k[l]) - t,),
                                  share=min(float(ineq.share[l] * f), 1.0),
                                  name=task.constraints[int(ineq.constraint[l])].name)
                 for l in np.nonzero(keep)[0])
    return task.replace(N=N - t, x0=np.asarray(x0, float), Sigma0=np.zeros((system.nx, system.nx)), constraints=cons,
                        comp_share=min(theta * f / task.delta, 1.0))


def replace_x0(task: Task, x0: np.ndarray) -> Task:
    """``task`` with another initial mean (validated like any Task)."""
    return task.replace(x0=np.asarray(x0, float))
