"""Less conservative risk allocation: iterative risk allocation (IRA) over state rows, steps and contacts.

The paper splits Δ uniformly (Boole's inequality, eqs. (6)-(8)): each state inequality at
each step gets a fixed share, and every complementarity pair (k, i) gets θ = Δ/(2 N nc).
Most of these individual constraints are slack at the optimum, so their risk is wasted.

:func:`iterative_risk_allocation` follows Ono & Williams (2008, "Iterative risk allocation:
a new approach to robust model predictive control with a joint chance constraint"):

1. Start from the uniform split, scaled so that the individual risks add up to exactly Δ
   (the paper's shares add up to 1.025 Δ to 1.05 Δ; see docs/benchmarks.md).
2. Solve.  An individual state constraint ``l`` is *active* when its tightened row is tight
   (slack <= ``active_tol`` · max(1, |b_l|)).  Its *used* risk is
   ``r̂_l = 1 − Φ((b_l − extra_l − a_l' x̄_{k_l}) / κ_l)`` (0 where κ_l = 0), where extra_l is any
   additional tightening the formulation applied (the phantom rows of
   ``miqpcc-consistent``).
3. Inactive constraints move part of their unused risk: ``r_l ← mix·r_l + (1 − mix)·r̂_l``.
   The complementarity budget is one more group: the plan needs only
   ``θ̂ = max_{k,i} θ_{k,i}``, with ``θ_{k,i} = 2Φ(−min(ȳ, ε − ȳ)/ψ)`` in contact and
   ``Φ(−(ȳ − ε)/ψ)`` without, and gives ``θ ← mix·θ + (1 − mix)·θ̂`` when θ̂ < θ.
   A binary active test would never move the group's budget when it is binding (θ̂ = θ; on
   the cartpole the plan rides its gaps at ε − ζψ) although its margins ζψ are tiny.  So
   after the step above θ is also shrunk by 0.7, 0.5, 0.3, 0.1 and 0.01 in turn, the freed
   risk going to the active state rows, and each trial is judged by the QP with the plan's
   modes fixed (HiGHS); the cheapest trial that beats the step alone is taken (its QP
   point is the next MIP start).
4. The freed risk is shared equally among the active state constraints.  The sum of all
   individual risks stays exactly Δ, so the joint chance constraint (5c) still holds by
   Boole's inequality.
5. Re-solve, warm started from the previous point (which is feasible for the new
   allocation: active rows only loosen, inactive ones keep at least the risk they use).
   Stop when the cost falls by less than ``rtol`` (relative), when no constraint is
   active, or after ``max_iter`` solves.

The allocation is carried by an ordinary :class:`~sdlcs.model.task.Task`: one
:class:`~sdlcs.model.task.ChanceConstraint` per (row, step) with its own share, and
``comp_share``; :func:`sdlcs.model.transforms.split_task` builds it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.stats import norm

from sdlcs.api import compile as compile_
from sdlcs.api import solve_compiled
from sdlcs.errors import NoPlanError, SdlcsError, TaskError
from sdlcs.formulations.miqpcc import x0_free_options
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.transforms import split_task
from sdlcs.plan import Plan
from sdlcs.solvers.base import SolverSettings
from sdlcs.solvers.modesearch import solve_fixed_modes

__all__ = ["uniform_allocation", "task_for", "Allocation", "AllocationStep", "RiskAllocation",
           "iterative_risk_allocation", "state_row_slack", "comp_risk_needed"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Allocation:
    """Individual risks of one Boole split.

    Attributes
    ----------
    delta : float
        The joint budget Δ.
    state : ndarray (L,)
        Risk of each one-sided state inequality (absolute, not a fraction of Δ).
    theta : float
        Risk of each complementarity pair (k, i).
    n_pairs : int
        N · nc.
    """

    delta: float
    state: np.ndarray
    theta: float
    n_pairs: int

    @property
    def total(self) -> float:
        """Σ of the individual risks (at most Δ)."""
        return float(self.state.sum() + self.theta * self.n_pairs)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"delta": self.delta, "state": self.state.tolist(), "theta": self.theta, "n_pairs": self.n_pairs,
                "state_total": float(self.state.sum()), "comp_total": self.theta * self.n_pairs, "total": self.total}


@dataclass(frozen=True)
class AllocationStep:
    """One solve of :func:`iterative_risk_allocation`.

    Attributes
    ----------
    iteration : int
    objective : float
    status : str
    n_active : int
        State rows whose tightened constraint is active.
    state_total, comp_total : float
        Risk given to the state rows and to the complementarity pairs (sums).
    theta_used : float
        θ̂, the per-pair risk the plan's own gaps need (:func:`comp_risk_needed`).
    solve_time : float
    comp_moved_to : float or None
        The complementarity risk after the line search moved part of it, if it did.
    """

    iteration: int
    objective: float
    status: str
    n_active: int
    state_total: float
    comp_total: float
    theta_used: float
    solve_time: float
    comp_moved_to: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``comp_moved_to`` only when set)."""
        d = {k: getattr(self, k) for k in ("iteration", "objective", "status", "n_active", "state_total",
                                           "comp_total", "theta_used", "solve_time")}
        if self.comp_moved_to is not None:
            d["comp_moved_to"] = self.comp_moved_to
        return d


@dataclass(frozen=True, eq=False)
class RiskAllocation:
    """What :func:`iterative_risk_allocation` returns.

    Attributes
    ----------
    plan : Plan
        The best plan found; ``plan.task`` carries the allocation, and
        ``plan.info["risk_allocation"]`` holds :meth:`to_dict` (so a saved plan keeps it).
    allocation : Allocation
        The allocation of ``plan``.
    history : tuple of AllocationStep
    uniform_objective : float
        Cost of the first solve (the uniform split).
    elapsed : float
    mix, max_iter, rtol, include_comp, base_method
        The settings.
    """

    plan: Plan
    allocation: Allocation
    history: tuple[AllocationStep, ...]
    uniform_objective: float
    elapsed: float
    mix: float
    max_iter: int
    rtol: float
    include_comp: bool
    base_method: str

    rule = "iterative risk allocation (Ono & Williams 2008)"

    @property
    def iterations(self) -> int:
        """Solves made."""
        return len(self.history)

    @property
    def cost_reduction(self) -> float:
        """1 − cost / the uniform split's cost."""
        return 1.0 - self.plan.objective / self.uniform_objective

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in ``plan.info["risk_allocation"]``)."""
        return {"rule": self.rule, "mix": self.mix, "max_iter": self.max_iter, "rtol": self.rtol,
                "include_comp": self.include_comp, "iterations": self.iterations,
                "history": [h.to_dict() for h in self.history], "uniform_objective": self.uniform_objective,
                "allocation": self.allocation.to_dict(), "elapsed": self.elapsed, "base_method": self.base_method}


def uniform_allocation(system: SDLCS, task: Task, normalize: bool = True) -> Allocation:
    """The paper's uniform split, scaled to sum to exactly Δ when ``normalize``."""
    ineq = task.inequalities()
    d = task.delta
    state = ineq.share * d
    theta = task.theta(system)
    n_pairs = task.N * system.nc
    tot = state.sum() + theta * n_pairs
    if normalize and tot > 0:
        f = d / tot * (1.0 - 1e-12)
        state, theta = state * f, theta * f
    return Allocation(delta=d, state=state, theta=float(theta), n_pairs=n_pairs)


def task_for(task: Task, alloc: Allocation) -> Task:
    """The split task that carries ``alloc``."""
    d = alloc.delta
    return split_task(task, shares=np.clip(alloc.state / d, 1e-300, 1.0), comp_share=min(alloc.theta / d, 1.0),
                      delta=d)


def state_row_slack(compiled: Any, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per one-sided state inequality: slack of its tightest row, and the extra tightening beyond α κ.

    Returns
    -------
    slack : ndarray (L,)
        ``b_tight_l − extra_l − a_l' x̄_{k_l}`` (>= 0 up to the solver's tolerance).
    extra : ndarray (L,)
        Tightening beyond eq. (14e), from rows a formulation added (0 for the paper's MIQPCC).
    """
    m = compiled.margins
    ineq = m.ineq
    x = compiled.problem.extract(v)["x"]
    lhs = np.einsum("lj,lj->l", ineq.a, x[ineq.k])
    extra = np.zeros(len(ineq))
    info = compiled.info
    rows = np.asarray(info.get("tightened_ineq", np.zeros(0, int)), int)
    if rows.size:
        first = int(info["tightened_first_row"])
        A = compiled.problem.A_in[first:first + rows.size]
        extra[rows] = A @ v - lhs[rows]
    return m.b_tight - extra - lhs, extra


def comp_risk_needed(plan: Plan) -> float:
    """θ̂: the smallest per-pair risk at which the plan's own gaps meet eqs. (14h)-(14i) in their modes."""
    psi, y, z, eps = plan.psi, plan.y, plan.z > 0.5, plan.task.eps
    with np.errstate(divide="ignore", invalid="ignore"):
        zc = np.minimum(y, eps - y) / psi
        th_c = np.where(psi > 0, 2.0 * norm.sf(zc), 0.0)
        th_f = np.where(psi > 0, norm.sf((y - eps) / psi), 0.0)
    th = np.where(z, th_c, th_f)
    return float(np.nan_to_num(th, nan=0.0).max(initial=0.0))


def iterative_risk_allocation(system: SDLCS, task: Task, *, delta: float | None = None, method: str = "miqpcc",
                              solver: str | None = None, settings: SolverSettings | None = None, mix: float = 0.5,
                              max_iter: int = 10, rtol: float = 1e-4, active_tol: float = 1e-6,
                              include_comp: bool = True, **options: Any) -> RiskAllocation:
    """Plan with an iteratively re-allocated risk budget (module docstring).

    Parameters
    ----------
    system, task
    delta : float, optional
        Overrides ``task.delta``.
    method : str
        The compiler ("miqpcc" or "miqpcc-consistent").
    solver, settings
        Backend and its settings.
    mix : float in [0, 1)
        How much of an inactive constraint's old risk it keeps.
    max_iter : int
        Solves at most (the first is the uniform split).
    rtol : float
        Stop when the relative cost decrease falls below it.
    active_tol : float
        A row is active when its slack is at most this · max(1, |b|).
    include_comp : bool
        Also re-allocate the complementarity budget.
    **options
        The compiler's options.

    Returns
    -------
    RiskAllocation
        The best plan found, its allocation, the history and the uniform plan's cost;
        ``plan.task`` carries the allocation.
    """
    if options.get("allocation", "uniform") != "uniform":
        raise TaskError("iterative_risk_allocation re-allocates the task's shares itself; allocation='joint' is "
                        "the one-shot alternative, do not combine them")
    if delta is not None:
        task = task.with_delta(delta)
    if not 0.0 <= mix < 1.0:
        raise TaskError(f"mix must be in [0, 1), got {mix!r}")
    if int(max_iter) < 1:
        raise TaskError(f"max_iter must be at least 1, got {max_iter!r}")
    t0 = time.perf_counter()
    alloc = uniform_allocation(system, task)
    ineq = task.inequalities()
    b = ineq.b
    history: list[dict[str, Any]] = []
    best: tuple[Plan, Allocation] | None = None
    start = None
    prev_cost = np.inf
    for it in range(int(max_iter)):
        tk = task_for(task, alloc)
        try:
            compiled = compile_(system, tk, method, **options)
            plan = solve_compiled(compiled, solver, settings, start=start)
        except NoPlanError as exc:
            if best is None:
                raise
            log.warning("risk allocation: iteration %d found no plan (%s); keeping iteration %d", it, exc,
                        len(history) - 1)
            break
        v = plan.point
        slack, extra = state_row_slack(compiled, v)
        m = compiled.margins
        active = slack <= active_tol * np.maximum(1.0, np.abs(b))
        kappa = m.kappa
        with np.errstate(divide="ignore", invalid="ignore"):
            lhs = np.einsum("lj,lj->l", ineq.a, plan.x[ineq.k])
            used = np.where(kappa > 0, norm.sf((b - extra - lhs) / kappa), 0.0)
        used = np.minimum(np.nan_to_num(used, nan=0.0), alloc.state)
        th_used = min(comp_risk_needed(plan), alloc.theta) if include_comp else alloc.theta
        cost = plan.objective
        history.append({"iteration": it, "objective": cost, "status": plan.status, "n_active": int(active.sum()),
                        "state_total": float(alloc.state.sum()), "comp_total": alloc.theta * alloc.n_pairs,
                        "theta_used": th_used, "solve_time": plan.solve_time})
        log.info("risk allocation %d: cost %.8g, %d of %d state rows active, state risk %.4g, comp risk %.4g",
                 it, cost, int(active.sum()), len(active), alloc.state.sum(), alloc.theta * alloc.n_pairs)
        if best is None or cost < best[0].objective:
            best = (plan, alloc)
        if it > 0 and prev_cost - cost <= rtol * max(abs(prev_cost), 1e-12):
            break
        prev_cost = cost
        if not np.any(active):
            break
        # Ono-Williams: move unused risk from the inactive rows (and the complementarity group) to the active rows
        new_state = alloc.state.copy()
        new_state[~active] = mix * alloc.state[~active] + (1 - mix) * used[~active]
        new_theta = alloc.theta
        if include_comp and th_used < alloc.theta * (1 - 1e-9):
            new_theta = mix * alloc.theta + (1 - mix) * th_used
        freed = alloc.total - (new_state.sum() + new_theta * alloc.n_pairs)
        new_state[active] += max(freed, 0.0) / int(active.sum())
        step = Allocation(alloc.delta, new_state, float(new_theta), alloc.n_pairs)
        start = v
        moved = None
        if include_comp:
            # the complementarity group may still hold risk its tiny margins hardly use: try handing part
            # of it to the active rows, judged by the fixed-mode QP (same modes), keep the cheapest
            moved = _comp_line_search(system, task, step, active, plan, method, options)
            if moved is not None:
                step, start = moved
                history[-1]["comp_moved_to"] = step.theta * step.n_pairs
        if freed <= 1e-15 * alloc.delta and moved is None:
            break
        alloc = step
    assert best is not None
    plan, alloc = best
    res = RiskAllocation(plan=plan, allocation=alloc, history=tuple(AllocationStep(**h) for h in history),
                         uniform_objective=history[0]["objective"], elapsed=time.perf_counter() - t0, mix=mix,
                         max_iter=int(max_iter), rtol=rtol, include_comp=include_comp, base_method=method)
    return replace(res, plan=replace(plan, info={**plan.info, "risk_allocation": res.to_dict()}))


def _comp_line_search(system: SDLCS, task: Task, alloc: Allocation, active: np.ndarray, plan: Plan, method: str,
                      options: dict[str, Any],
                      factors: tuple[float, ...] = (0.7, 0.5, 0.3, 0.1, 0.01)) -> tuple[Allocation, np.ndarray] | None:
    """Shrink θ by each factor, give the freed risk to the active state rows, keep the cheapest.

    Every trial, and ``alloc`` itself, is judged by one fixed-mode QP (HiGHS) with the plan's
    modes.  Returns the cheapest trial and its QP point (a feasible MIP start) when it beats
    ``alloc``, else None.
    """
    def qp_cost(al: Allocation) -> tuple[float, np.ndarray | None]:
        # the plain formulation is enough to judge a trial with fixed modes (no bound derivation)
        try:
            c = compile_(system, task_for(task, al), method, **{**options, **x0_free_options()})
        except SdlcsError:
            return np.inf, None
        v, _ = solve_fixed_modes(c.problem, plan.z)
        return (np.inf, None) if v is None else (c.problem.objective(v), v)

    base_cost, _ = qp_cost(alloc)
    best: tuple[float, Allocation, np.ndarray] | None = None
    for f in factors:
        th = alloc.theta * f
        st = alloc.state.copy()
        st[active] += (alloc.theta - th) * alloc.n_pairs / int(active.sum())
        trial = Allocation(alloc.delta, st, float(th), alloc.n_pairs)
        obj, v = qp_cost(trial)
        if v is not None and obj < base_cost - 1e-7 * abs(base_cost) and (best is None or obj < best[0]):
            best = (obj, trial, v)
    if best is None:
        return None
    log.info("risk allocation: complementarity risk %.4g -> %.4g (fixed-mode QP cost %.8g instead of %.8g)",
             alloc.theta * alloc.n_pairs, best[1].theta * best[1].n_pairs, best[0], base_cost)
    return best[1], best[2]
