"""Joint risk allocation: the state rows' individual risks as decisions of the MIQP (``allocation="joint"``).

The paper splits the state budget uniformly over the rows and steps (Boole's inequality,
eqs. (6)-(8)), so every row carries the same quantile α = Φ⁻¹(1 − r) of eq. (14e).  Most rows
are slack, and the risk they hold is wasted; where the spread is large (the dual
manipulators' terminal window under mode-aware propagation) the uniform share leaves no plan
at all.  Here the risk r_l of each state row and its quantile α_l are variables
(Blackmore & Ono 2009; the iterative heuristic of Ono & Williams 2008 is
:mod:`sdlcs.control.riskalloc`):

.. math::

    a_l' \\bar x_{k_l} + [\\text{phantom}_l] + κ_l α_l \\le b_l − \\text{shift}_l,\\qquad
    r_l \\ge \\hat Φ(α_l),\\qquad Σ_l r_l \\le B,

where :math:`\\hat Φ` is the piecewise-linear interpolant of the tail :math:`Φ(−α)` on a
grid of risks (ratio :data:`GRID_RATIO` from :data:`R_MIN` to B).  Φ(−α) is convex for
α >= 0, so its interpolant lies above it and equals the maximum of its chord lines: the rows
``r_l >= chord_j(α_l)`` are linear and *conservative* (the risk charged is never below the
true one; by at most a few per cent for the default grid).  The problem stays an MIQP, solved
once; the allocation is optimal for the given κ up to the grid.

The budget.  The complementarity pairs keep the task's θ each (eqs. 14h-14i unchanged), but a
pair whose ψ is 0 has a deterministic gap: it meets its rows with probability one and needs no
risk.  So the state rows share ``B = Δ − θ · #{(k, i): ψ_{k,i} > 0}`` and the joint chance
constraint (5c) still holds by Boole's inequality.

Every plan is verified against its own allocation (:func:`allocation_of`): each row gets the
exact risk Φ(−s_l/κ_l) of its slack s_l (not the grid's), the plan's task carries those shares
(:func:`sdlcs.model.transforms.split_task`) and its margins the quantiles, and the sum is
checked against B.  A compiler never solves; the hook that builds a plan's margins from its
point is :attr:`sdlcs.formulations.base.Compiled.finish`, called by :func:`sdlcs.api.plan_from_result`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from scipy.stats import norm

from sdlcs.errors import TaskError, VerificationError
from sdlcs.formulations.base import Compiled, PointMargins
from sdlcs.formulations.common import Margins
from sdlcs.model.task import Task
from sdlcs.model.transforms import split_task
from sdlcs.solvers.miqp import MIQP, Block

__all__ = ["ALLOCATIONS", "GRID_RATIO", "R_MIN", "JointBudget", "joint_budget", "risk_grid", "loosest_margins",
           "add_joint_allocation", "extend_allocation", "allocation_of", "AllocationCheck", "JointAllocation", "ALLOCATION_ROWS"]

#: How a compiler splits the state budget: the paper's uniform shares, or jointly with the plan.
ALLOCATIONS = ("uniform", "joint")
#: Ratio of consecutive risks of the grid of the tail's interpolant.
GRID_RATIO = 1.5
#: The smallest risk of the grid: a row may not be given less (its α is at most Φ⁻¹(1 − R_MIN)).
R_MIN = 1e-9
#: Row names of the allocation (excluded from residual checks of a method's own rows).
ALLOCATION_ROWS = ("risk allocation: chord of the tail", "risk allocation: budget")


@dataclass(frozen=True)
class JointBudget:
    """The state budget of the joint allocation.

    Attributes
    ----------
    delta : float
    theta : float
        Risk of each complementarity pair at risk.
    pairs_at_risk : int
        Pairs (k, i) with ψ > 0.
    state : float
        B = Δ − θ · pairs_at_risk, shared by the state rows.
    """

    delta: float
    theta: float
    pairs_at_risk: int

    @property
    def state(self) -> float:
        """B, the risk of the state rows."""
        return float(self.delta - self.theta * self.pairs_at_risk)


def joint_budget(task: Task, margins: Margins) -> JointBudget:
    """The budget of the state rows (module docstring).

    Raises
    ------
    TaskError
        The complementarity pairs at risk take the whole budget.
    """
    b = JointBudget(delta=float(task.delta), theta=float(margins.theta),
                    pairs_at_risk=int(np.count_nonzero(margins.psi > 0)))
    if b.state <= R_MIN * 10:
        raise TaskError(f"allocation='joint': the {b.pairs_at_risk} complementarity pairs at risk take θ = {b.theta:.3g} "
                        f"each, the whole budget Δ = {b.delta:g}; lower comp_share or raise Δ")
    return b


def risk_grid(B: float, r_min: float = R_MIN, ratio: float = GRID_RATIO) -> tuple[np.ndarray, np.ndarray]:
    """Grid points (α_j, r_j) of the tail r = Φ(−α), r from min(B, 1/2) down to r_min by ``ratio``.

    Returns
    -------
    alpha, risk : ndarray (J + 1,), alpha increasing
    """
    top = min(float(B), 0.5)
    n = max(1, int(np.ceil(np.log(top / r_min) / np.log(ratio))))
    r = top * ratio ** -np.arange(n + 1, dtype=float)
    r[-1] = min(r[-1], r_min) if r[-1] < r_min else r[-1]
    return norm.isf(r), r


def loosest_margins(m: Margins, B: float) -> Margins:
    """The margins of the loosest allocation (every row with the whole budget B): α = Φ⁻¹(1 − B).

    A model built on them contains every allocation's feasible set, so its derived bounds and
    fixed modes (:mod:`sdlcs.formulations.strengthen`) are valid for the joint model.
    """
    a_min = float(norm.isf(min(B, 0.5)))
    alpha = np.full(len(m.ineq), a_min)
    shift = 0.0 if m.shift is None else m.shift
    return replace(m, alpha=alpha, tightening=alpha * m.kappa + shift)


def _add_columns(prob: MIQP, name: str, n_new: int, lb: np.ndarray, ub: np.ndarray) -> MIQP:
    """Append a continuous block ``name`` (zero cost, no rows yet)."""
    n = prob.n
    pad = lambda A: sp.hstack([A, sp.csr_matrix((A.shape[0], n_new))], format="csr")  # noqa: E731
    P = sp.block_diag([prob.P, sp.csc_matrix((n_new, n_new))], format="csc")
    start = None if prob.start is None else np.concatenate([prob.start, np.full(n_new, np.nan)])
    pri = None if prob.priority is None else np.concatenate([prob.priority, np.zeros(n_new, prob.priority.dtype)])
    return replace(prob, P=P, q=np.concatenate([prob.q, np.zeros(n_new)]), A_eq=pad(prob.A_eq), A_in=pad(prob.A_in),
                   lb=np.concatenate([prob.lb, lb]), ub=np.concatenate([prob.ub, ub]),
                   integer=np.concatenate([prob.integer, np.zeros(n_new, bool)]),
                   layout={**prob.layout, name: Block(n, (n_new,))}, start=start, priority=pri)


def add_joint_allocation(compiled: Compiled, margins: Margins) -> Compiled:
    """Turn the state rows of ``compiled`` (built on :func:`loosest_margins`) into the joint allocation.

    The rows of each state inequality l are the rows named "14e ..." (in inequality order) and
    those listed in ``compiled.info["tightened_ineq"]`` (the consistent formulation's
    phantom-tightened rows).  Each gets ``κ_l (α_l − α_min)`` on its left; the chords and the
    budget are appended.

    Parameters
    ----------
    compiled : Compiled
        Built on the loosest margins.
    margins : Margins
        The margins of the task (its κ and shift; its α is replaced by the allocation's).
    """
    prob: MIQP = compiled.problem
    task = compiled.task
    ineq = margins.ineq
    L = len(ineq)
    budget = joint_budget(task, margins)
    B = budget.state
    a_grid, r_grid = risk_grid(B)
    a_min, a_max = float(a_grid[0]), float(a_grid[-1])
    kappa = np.asarray(margins.kappa, float)
    free = kappa > 0
    names = np.asarray(prob.row_names_in, dtype=object)
    rows14 = np.flatnonzero([str(nm).startswith("14e") for nm in names])
    if rows14.size != L:
        raise TaskError(f"allocation='joint': the model has {rows14.size} rows of eq. (14e), the task {L} inequalities")
    row_ineq = [(rows14, np.arange(L))]
    tl = np.asarray(compiled.info.get("tightened_ineq", np.zeros(0, int)), int)
    if tl.size:
        first = int(compiled.info["tightened_first_row"])
        row_ineq.append((first + np.arange(tl.size), tl))
    n0 = prob.n
    prob = _add_columns(prob, "alpha", L, np.where(free, a_min, a_min), np.where(free, a_max, a_min))
    prob = _add_columns(prob, "risk", L, np.where(free, min(R_MIN, B), 0.0), np.where(free, B, 0.0))
    ao, ro = prob.layout["alpha"].offset, prob.layout["risk"].offset
    A = prob.A_in.tolil()
    b_in = prob.b_in.copy()
    alloc_rows = []
    for rows, ls in row_ineq:
        for r, l in zip(rows, ls):
            if free[l]:
                A[int(r), ao + int(l)] = kappa[l]
                b_in[int(r)] += a_min * kappa[l]
            alloc_rows.append(int(r))
    # chords: r_l >= r_j + s_j (α_l − α_j)  ⇔  s_j α_l − r_l <= s_j α_j − r_j
    slope = np.diff(r_grid) / np.diff(a_grid)
    fl = np.flatnonzero(free)
    J = slope.size
    rr = np.arange(fl.size * J)
    lr = np.repeat(fl, J)
    jj = np.tile(np.arange(J), fl.size)
    C = sp.csr_matrix((np.concatenate([slope[jj], -np.ones(rr.size)]),
                       (np.concatenate([rr, rr]), np.concatenate([ao + lr, ro + lr]))), shape=(rr.size, prob.n))
    c_rhs = slope[jj] * a_grid[jj] - r_grid[jj]
    Bud = sp.csr_matrix((np.ones(fl.size), (np.zeros(fl.size, int), ro + fl)), shape=(1, prob.n))
    prob = replace(prob, A_in=sp.vstack([A.tocsr(), C, Bud], format="csr"),
                   b_in=np.concatenate([b_in, c_rhs, [B]]),
                   row_names_in=tuple(prob.row_names_in) + (ALLOCATION_ROWS[0],) * rr.size + (ALLOCATION_ROWS[1],),
                   meta={**prob.meta, "allocation": "joint"})
    info = {**compiled.info, "allocation": {"kind": "joint", "budget": B, "delta": budget.delta, "theta": budget.theta,
                                            "pairs_at_risk": budget.pairs_at_risk, "grid_points": int(a_grid.size),
                                            "alpha_min": a_min, "alpha_max": a_max, "rows": alloc_rows,
                                            "n_columns": prob.n - n0}}
    finish = JointAllocation(margins=margins, budget=budget, rows=tuple(row_ineq), alpha_min=a_min)
    return replace(compiled, problem=prob, info=info, finish=finish,
                   options={**compiled.options, "allocation": "joint"})


def extend_allocation(compiled: Compiled, rows: np.ndarray, ineq_index: np.ndarray) -> Compiled:
    """Give more rows of a joint-allocation model their state inequality's quantile term κ_l (α_l − α_min).

    For a compiler that wraps another one (the consistent formulation's phantom-tightened
    rows, built on the loosest margins like the rows of eq. 14e).
    """
    fin = compiled.finish
    if not isinstance(fin, JointAllocation):
        raise TaskError("extend_allocation: the model has no joint allocation")
    rows, ineq_index = np.asarray(rows, int), np.asarray(ineq_index, int)
    if rows.size == 0:
        return compiled
    prob: MIQP = compiled.problem
    kappa = np.asarray(fin.margins.kappa, float)
    ao = prob.layout["alpha"].offset
    free = kappa[ineq_index] > 0
    add = sp.csr_matrix((kappa[ineq_index][free], (rows[free], ao + ineq_index[free])), shape=prob.A_in.shape)
    b_in = prob.b_in.copy()
    b_in[rows[free]] += fin.alpha_min * kappa[ineq_index][free]
    info = dict(compiled.info)
    info["allocation"] = {**info["allocation"], "rows": list(info["allocation"]["rows"]) + rows.tolist()}
    return replace(compiled, problem=replace(prob, A_in=(prob.A_in + add).tocsr(), b_in=b_in), info=info,
                   finish=replace(fin, rows=fin.rows + ((rows, ineq_index),)))


@dataclass(frozen=True)
class AllocationCheck:
    """The exact allocation of a point (:func:`allocation_of`).

    Attributes
    ----------
    risks : ndarray (L,)
        The risk each state row needs at the point, Φ(−s_l/κ_l) (0 where κ_l = 0).
    total : float
        Their sum.
    budget : float
        B.
    ok : bool
        total <= B (to rounding).
    worst : str
        Why not, when not.
    """

    risks: np.ndarray
    total: float
    budget: float
    ok: bool
    worst: str = ""


@dataclass(frozen=True, eq=False)
class JointAllocation:
    """The :attr:`~sdlcs.formulations.base.Compiled.finish` hook of a joint-allocation model.

    Called with the compiled model and a point, it returns the task and margins that point is
    verified against and that its plan carries: each state row's share is the exact risk its
    slack needs (at least 1e-12 Δ), so its quantile α_l = Φ⁻¹(1 − r_l) is met by the point,
    and the task is the original one split per (row, step) with those shares
    (:func:`sdlcs.model.transforms.split_task`).

    Attributes
    ----------
    margins : Margins
        The task's margins (κ, shift, ψ; α is the allocation's).
    budget : JointBudget
    rows : tuple of (rows, inequalities)
        Which rows of ``A_in`` carry which state inequality.
    alpha_min : float
        The loosest quantile, Φ⁻¹(1 − B).
    """

    margins: Margins
    budget: JointBudget
    rows: tuple[tuple[np.ndarray, np.ndarray], ...]
    alpha_min: float

    def check(self, prob: MIQP, v: np.ndarray, tol: float = 1e-9) -> AllocationCheck:
        """The exact risks the point ``v`` needs (:func:`allocation_of`)."""
        m = self.margins
        L = len(m.ineq)
        kappa = np.asarray(m.kappa, float)
        ao = prob.layout["alpha"].offset
        al = v[ao:ao + L]
        need = np.full(L, np.inf)
        for rr, ls in self.rows:
            val = prob.A_in[rr] @ v - np.where(kappa[ls] > 0, kappa[ls] * al[ls], 0.0)
            s = prob.b_in[rr] - val
            with np.errstate(divide="ignore", invalid="ignore"):
                a = np.where(kappa[ls] > 0, s / np.where(kappa[ls] > 0, kappa[ls], 1.0),
                             np.where(s >= -tol * np.maximum(1.0, np.abs(prob.b_in[rr])), np.inf, -np.inf))
            np.minimum.at(need, ls, a)
        risks = np.where(need == -np.inf, 1.0, norm.sf(need))
        total = float(risks.sum())
        B = self.budget.state
        ok = bool(total <= B * (1 + 1e-9) + 1e-12)
        return AllocationCheck(risks=risks, total=total, budget=B, ok=ok,
                               worst="" if ok else f"the state rows need risk {total:.6g} > the budget {B:.6g}")

    def __call__(self, compiled: Compiled, v: np.ndarray) -> tuple[Task, Margins]:
        """(task, margins) of the point ``v`` of ``compiled``.

        Raises
        ------
        VerificationError
            The risks the point needs exceed the budget B (Boole's inequality would not hold).
        """
        chk = self.check(compiled.problem, np.asarray(v, float))
        if not chk.ok:
            raise VerificationError(f"joint risk allocation: {chk.worst}; the point is not returned as a plan")
        m = self.margins
        task = compiled.task
        d = float(task.delta)
        shares = np.clip(np.maximum(chk.risks, 1e-12 * d) / d, 1e-300, 1.0)
        tk = split_task(task, shares=shares)
        alpha = norm.isf(shares * d)
        shift = 0.0 if m.shift is None else m.shift
        mv = replace(m, ineq=tk.inequalities(), alpha=alpha, tightening=alpha * m.kappa + shift)
        return PointMargins(tk, mv, mv, {})


def allocation_of(compiled: Compiled, v: np.ndarray, tol: float = 1e-9) -> AllocationCheck:
    """The risks a point of a joint-allocation model needs, from its slacks (exact Φ, not the grid).

    For every state row, the slack it leaves for its quantile term is
    ``s = rhs − (A v − κ α(v))``; the inequality needs α_l = s/κ_l (the smallest over its
    rows) and so the risk Φ(−α_l).

    Raises
    ------
    TaskError
        The model has no joint allocation.
    """
    fin = compiled.finish
    if not isinstance(fin, JointAllocation):
        raise TaskError("allocation_of: the model has no joint allocation (compile with allocation='joint')")
    return fin.check(compiled.problem, np.asarray(v, float), tol)
