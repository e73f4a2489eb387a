"""Task transforms: new tasks made from a task, used by the methods beyond the paper.

- :func:`split_task`: one one-sided chance constraint per (row, step), with its own
  right-hand side and risk share (risk allocation, certification);
- :func:`subtask`: the shrinking-horizon re-plan at step t from a measured state (closed loop);
- :func:`receding_task`: the fixed-horizon (receding) re-plan at step t, the task's terminal
  constraints held as a terminal set beyond its horizon (MPC);
- :func:`decided_rows`: the rows of a re-plan that its inputs cannot move, already held by
  an earlier re-plan (MPC);
- :func:`replace_x0`: another initial mean.

Each returns an ordinary :class:`~sdlcs.model.task.Task`, validated like any other.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdlcs.errors import TaskError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task

__all__ = ["split_task", "subtask", "receding_task", "decided_rows", "locked_steps", "replace_x0", "BUDGET_RULES",
           "TERMINAL_SET"]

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


#: Marks the name of a terminal-set row of :func:`receding_task` (a row past the task's horizon).
TERMINAL_SET = "[terminal set]"


def receding_task(system: SDLCS, task: Task, t: int, x0: np.ndarray, horizon: int,
                  budget: str = "allocated", terminal_set: bool = True) -> Task:
    """The task of a receding-horizon re-plan at step ``t``: H = ``horizon`` steps from ``x0``.

    The window covers the original steps t..t+H, with Σ_0 = 0 at the measured state.  The
    rule for the task's constraints (an episode lasts the task's N steps; ``t`` may go on
    past N, e.g. a robot that keeps holding its goal):

    - a state inequality of the task at step k with t < k <= min(t + H, N) is kept at window
      step k − t with its own risk share (as in :func:`subtask`);
    - the task's **terminal constraints** (the inequalities at k = N) become a **terminal
      set**: they are repeated at every window step k − t with N < k <= t + H, with the
      terminal rows' shares, and named with :data:`TERMINAL_SET` appended.  The MPC treats
      these rows as a **terminal cost** (an exact L1 penalty on leaving the set, never a
      reason for "no plan"): the plan must meet the task's rows up to N and stays in the
      goal afterwards if it can; once t >= N every window step holds the terminal set;
    - the stage cost is the task's Q and R at every window step.

    Budget rules as in :func:`subtask`: ``"allocated"`` keeps every row's and every
    complementarity pair's own risk; ``"full"`` scales the risks of the rows at steps
    k <= N and of the pairs so that they add up to the task's whole budget again.

    Parameters
    ----------
    system, task
        The original problem.
    t : int
        The current step, t >= 0.
    x0 : ndarray (nx,)
        The measured state.
    horizon : int
        H >= 1.
    budget : {"allocated", "full"}
    terminal_set : bool
        False leaves out the rows past N (the hard part of the window alone).
    """
    if budget not in BUDGET_RULES:
        raise TaskError(f"budget must be one of {BUDGET_RULES}, got {budget!r}")
    H = int(horizon)
    if H < 1:
        raise TaskError(f"receding_task: horizon must be at least 1, got {horizon!r}")
    if t < 0:
        raise TaskError(f"receding_task: t must be >= 0, got {t}")
    N = task.N
    ineq = task.inequalities()
    theta = task.theta(system)
    rows = []  # (l, window step)
    for l in range(len(ineq)):
        k = int(ineq.k[l])
        if t < k <= min(t + H, N):
            rows.append((l, k - t))
        if k == N and terminal_set:
            for kk in range(max(N, t) + 1, t + H + 1):
                rows.append((l, kk - t))
    f = 1.0
    if budget == "full":
        within = [l for l, j in rows if t + j <= N]
        pairs = max(min(t + H, N) - t, 0) * system.nc
        spent = float(ineq.share[within].sum()) * task.delta + theta * pairs
        if spent > 0:
            f = task.total_risk(system) * task.delta / spent
    cons = tuple(ChanceConstraint(ineq.a[l], hi=float(ineq.b[l]), steps=(j,), share=min(float(ineq.share[l] * f), 1.0),
                                  name=task.constraints[int(ineq.constraint[l])].name
                                  + (f" {TERMINAL_SET}" if t + j > N else ""))
                 for l, j in sorted(rows, key=lambda r: (r[1], r[0])))
    return task.replace(N=H, x0=np.asarray(x0, float), Sigma0=np.zeros((system.nx, system.nx)), constraints=cons,
                        comp_share=min(theta * f / task.delta, 1.0))


def locked_steps(system: SDLCS, a: np.ndarray, H: int, tol: float = 1e-12) -> int:
    """How many steps the row ``a' x`` stays out of reach of the inputs and the forces.

    The largest j (0 <= j <= H) such that ``a' A^m B = 0`` and ``a' A^m C = 0`` for
    m = 0..j-1 (eq. 3): from a measured x_t, the values a' x_{t+m}, m = 1..j, depend on x_t
    and the noise alone, not on u_t, u_{t+1}, ... nor on the contact forces.  A position row
    of a system whose inputs and forces act on accelerations has j = 1.
    """
    A, B, C = system.A, system.B, system.C
    row = np.asarray(a, float)
    scale = max(float(np.abs(row).max()), 1.0) * max(float(np.abs(np.hstack([B, C])).max(initial=0.0)), 1.0)
    j = 0
    while j < H:
        if np.abs(row @ B).max(initial=0.0) > tol * scale or np.abs(row @ C).max(initial=0.0) > tol * scale:
            break
        row = row @ A
        j += 1
    return j


def decided_rows(system: SDLCS, task: Task, t: int, horizon: int | None = None) -> np.ndarray:
    """The rows of a re-plan at step ``t`` that its inputs cannot move, already held by an earlier re-plan.

    A row a' x at window step j (absolute step s = t + j) of the re-plan from the measured
    x_t is *decided* when its value depends on x_t and the noise alone
    (:func:`locked_steps` of ``a`` >= j): no input or force of this re-plan reaches it.  Its
    chance constraint was imposed, with the spread of every step's noise in its margin, by
    the last re-plan whose inputs did reach it, the one at step s − (ℓ + 1) with ℓ =
    :func:`locked_steps` (eq. 14e there: Pr(a' x_s > b | x_{s−ℓ−1}) <= r_l, whatever the
    re-plans in between do, since they cannot move it).  So this re-plan leaves it out.  A
    row that no earlier re-plan reached stays: every row of the first re-plan (t = 0), a row
    at s <= ℓ (the first steps of the episode, from x_0), and, for re-plans of a fixed
    length ``horizon`` (receding windows), a row with ℓ + 1 > ``horizon`` (the re-plan that
    reaches it does not see that far).  A terminal-set row of a receding window
    (:data:`TERMINAL_SET`, past the task's horizon) is a cost, not a chance constraint, and
    always stays.  With ``budget="full"`` the windows' shares were scaled before the rows are
    left out, so such a window spends a little less than Δ (that rule has no guarantee).

    Parameters
    ----------
    system, task
        The re-plan's task (Σ_0 = 0 at the measured state; window steps 1..N).
    t : int
        The absolute step of the re-plan.
    horizon : int, optional
        The length of every re-plan (receding windows); None for shrinking windows, which
        cover the rest of the episode (an earlier one always reaches as far).

    Returns
    -------
    ndarray of bool (L,), over ``task.inequalities()``.
    """
    ineq = task.inequalities()
    out = np.zeros(len(ineq), bool)
    if t <= 0:
        return out
    for l in range(len(ineq)):
        j = int(ineq.k[l])
        if j < 1 or TERMINAL_SET in ineq.names[l]:
            continue
        ell = locked_steps(system, ineq.a[l], t + j)
        out[l] = j <= ell and t + j >= ell + 1 and (horizon is None or ell + 1 <= horizon)
    return out


def replace_x0(task: Task, x0: np.ndarray) -> Task:
    """``task`` with another initial mean (validated like any Task)."""
    return task.replace(x0=np.asarray(x0, float))
