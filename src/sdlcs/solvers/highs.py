"""HiGHS (MIT) through highspy: a MIQP backend by outer approximation of the convex cost.

HiGHS's MIP solver takes linear objectives only.  The convex quadratic ``½ v'Pv`` goes into
epigraph variables (one ``t_j >= ½ P_jj v_j²`` per variable when P is diagonal, as in all
the paper's problems; else one ``t >= ½ v'Pv``), which the MILP sees only through tangent
cuts ``t_j >= ½ P_jj (2 a v_j − a²)``.  The loop

1. solves the MILP (a lower bound: the cuts under-estimate the cost);
2. fixes the integers of its point and solves the convex QP that remains with HiGHS's QP
   solver: a feasible point, an upper bound;
3. adds tangent cuts at both points and passes the best point as the next MILP start,

until the relative gap between the best QP value and the MILP bound is at most the
requested gap.  For a separable cost this is exact in the limit (Kelley's cutting planes
with the optimal points of the fixed-mode QPs among the tangent points).  Termination,
bound and gap are reported honestly: a time limit returns the incumbent with its gap.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.solvers.miqp import MIQP, is_diagonal
from sdlcs.solvers.base import SolverResult, SolverSettings, Termination, relative_gap

__all__ = ["HighsBackend", "new_highs", "highs_qp", "fixed_integer_qp", "feasible"]

log = logging.getLogger(__name__)


def new_highs() -> Any:
    """A ``highspy.Highs`` instance, created without its banner on stdout.

    HiGHS prints a copyright banner from C++ when an instance is created, before any option
    can switch output off; on the process's stdout it would corrupt ``--json`` output of the
    CLI.  File descriptor 1 is pointed at the null device for the construction only.
    """
    import os
    import sys

    import highspy

    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:                      # no real stdout (embedded interpreter): nothing to hide
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        return h
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                h = highspy.Highs()
            finally:
                os.dup2(saved, 1)
    finally:
        os.close(saved)
    h.setOptionValue("output_flag", False)
    return h


#: The QP iteration limit of :func:`highs_qp` models, per column and row.
QP_ITERATIONS_PER_SIZE = 20


def highs_qp(A: Any, P: Any, cost: np.ndarray, col_lower: np.ndarray, col_upper: np.ndarray,
             row_lower: np.ndarray, row_upper: np.ndarray, offset: float = 0.0) -> Any:
    """A one-thread ``highspy.Highs`` holding min ½ v'Pv + cost'v (+ offset), row_lower <= A v <= row_upper.

    Infinite bounds may be given as ±inf.  Used by the fixed-mode QPs
    (:mod:`sdlcs.solvers.modesearch`, :mod:`sdlcs.solvers.condensed`), which re-solve the
    instance with new bounds.
    """
    import highspy

    inf = highspy.kHighsInf
    fin = lambda a, side: np.where(np.isfinite(a), a, side * inf)  # noqa: E731
    A = sp.csc_matrix(A)
    A.sort_indices()
    n, m = A.shape[1], A.shape[0]
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, m
    lp.col_cost_ = np.asarray(cost, float)
    lp.offset_ = float(offset)
    lp.col_lower_, lp.col_upper_ = fin(np.asarray(col_lower, float), -1), fin(np.asarray(col_upper, float), 1)
    lp.row_lower_, lp.row_upper_ = fin(np.asarray(row_lower, float), -1), fin(np.asarray(row_upper, float), 1)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = A.indptr.astype(np.int32)
    lp.a_matrix_.index_ = A.indices.astype(np.int32)
    lp.a_matrix_.value_ = A.data.astype(float)
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n, m
    model = highspy.HighsModel()
    model.lp_ = lp
    Pt = sp.tril(sp.csc_matrix(P), format="csc")
    Pt.sort_indices()
    if Pt.nnz:
        hess = highspy.HighsHessian()
        hess.dim_ = n
        hess.format_ = highspy.HessianFormat.kTriangular
        hess.start_ = Pt.indptr.astype(np.int32)
        hess.index_ = Pt.indices.astype(np.int32)
        hess.value_ = Pt.data.astype(float)
        model.hessian_ = hess
    h = new_highs()
    h.setOptionValue("threads", 1)
    # HiGHS' QP active-set method can cycle on a degenerate fixed-mode QP: seen on a 10-step
    # cartpole window (94 columns, 120 rows), 455,812 iterations in 3 s without an end, where
    # DAQP on the same QP takes 2.  An active-set method needs a few times (columns + rows)
    # iterations; past the limit HiGHS reports an iteration limit, which every caller counts
    # as not solved.
    h.setOptionValue("qp_iteration_limit", int(QP_ITERATIONS_PER_SIZE * (n + m) + 1000))
    h.passModel(model)
    return h


def fixed_integer_qp(prob: MIQP, x: np.ndarray, deadline: float | None = None) -> np.ndarray | None:
    """The convex QP of ``prob`` with its integers fixed at ``x``'s, rounded: its optimal
    point if it satisfies ``prob`` (:func:`feasible`), else None (also when ``deadline``, a
    ``time.perf_counter()`` value, passes first).

    The HiGHS backend's QP step, and the repair of a Gurobi point: a MIQP solver accepts a
    binary within its integrality tolerance of 0 or 1 (Gurobi's default: 1e-5); rounded, a
    big-M row (eq. 14g-14i) then holds only to M times that (3e-5 on the sliding box at
    Δ = 0.01, beyond the plan's 1e-6 verification), and this QP gives the continuous part
    that the rounded modes call for.
    """
    import highspy

    if deadline is not None and deadline - time.perf_counter() <= 0:
        return None
    z = np.round(np.asarray(x, float)[prob.integer])
    lb, ub = prob.lb.copy(), prob.ub.copy()
    lb[prob.integer] = ub[prob.integer] = z
    A = sp.vstack([sp.csr_matrix(prob.A_eq), sp.csr_matrix(prob.A_in)], format="csr")
    lo = np.concatenate([prob.b_eq, np.full(prob.A_in.shape[0], -np.inf)])
    hi = np.concatenate([prob.b_eq, prob.b_in])
    # HiGHS's own tolerances: at 1e-9 its QP solver ended in "Solve error" on the sliding box's
    # fixed-mode QP (Δ = 0.01); the point is checked against the rows at 1e-7 below
    h = highs_qp(A, prob.P, prob.q, lb, ub, lo, hi, prob.c)
    if deadline is not None:  # HiGHS's QP solver may take minutes (the dual manipulators)
        h.setOptionValue("time_limit", max(deadline - time.perf_counter(), 1e-3))
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    xq = np.asarray(h.getSolution().col_value, float)
    xq[prob.integer] = z
    return xq if feasible(prob, xq) else None


def feasible(prob: MIQP, x: np.ndarray, tol: float = 1e-7) -> bool:
    """Whether ``x`` satisfies the rows and bounds of ``prob`` to ``tol`` (relative to its
    largest entry) and its integers to 1e-9."""
    r = prob.residuals(x)
    scale = max(1.0, float(np.abs(x).max(initial=0.0)))
    return max(r["eq"], r["ineq"], r["bounds"]) <= tol * scale and r["integrality"] <= 1e-9


class HighsBackend:
    """MIQP backend on HiGHS (MILP with tangent cuts, QP for the fixed modes)."""

    name = "highs"
    kinds = ("miqp",)
    install_hint = "pip install highspy"

    def available(self) -> bool:
        """Whether highspy imports."""
        try:
            import highspy  # noqa: F401
        except ImportError:
            return False
        return True

    def version(self) -> str:
        """HiGHS version."""
        return f"HiGHS {new_highs().version()}"

    def license_state(self) -> str:
        """Always "open source (MIT)"."""
        return "open source (MIT)"

    # ------------------------------------------------------------------
    @staticmethod
    def _new(settings: SolverSettings) -> Any:
        h = new_highs()
        h.setOptionValue("output_flag", bool(settings.verbose))
        h.setOptionValue("threads", int(settings.threads))
        h.setOptionValue("random_seed", int(settings.seed))
        return h

    def solve(self, prob: MIQP, settings: SolverSettings) -> SolverResult:
        """Solve ``prob`` by outer approximation; never raises for infeasibility or limits."""
        import highspy

        version = self.version()
        t0 = time.perf_counter()
        n = prob.n
        inf = highspy.kHighsInf
        P = sp.csc_matrix(prob.P)
        d = P.diagonal()
        separable = is_diagonal(P)
        qj = np.nonzero(d)[0] if separable else np.array([], int)
        nt = len(qj) if separable else (1 if P.nnz else 0)
        A = sp.vstack([sp.csr_matrix(prob.A_eq), sp.csr_matrix(prob.A_in)], format="csr")
        m0 = A.shape[0]
        row_lo = np.concatenate([prob.b_eq, np.full(prob.A_in.shape[0], -inf)])
        row_hi = np.concatenate([prob.b_eq, prob.b_in])
        lb = np.where(np.isfinite(prob.lb), prob.lb, -inf)
        ub = np.where(np.isfinite(prob.ub), prob.ub, inf)

        mip = self._new(settings)
        lp = highspy.HighsLp()
        lp.num_col_ = n + nt
        lp.num_row_ = m0
        lp.col_cost_ = np.concatenate([prob.q, np.ones(nt)])
        lp.offset_ = float(prob.c)
        lp.col_lower_ = np.concatenate([lb, np.zeros(nt) if separable else np.full(nt, -inf)])
        lp.col_upper_ = np.concatenate([ub, np.full(nt, inf)])
        lp.row_lower_ = row_lo
        lp.row_upper_ = row_hi
        Ac = sp.hstack([A, sp.csr_matrix((m0, nt))], format="csc")
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = Ac.indptr
        lp.a_matrix_.index_ = Ac.indices
        lp.a_matrix_.value_ = Ac.data
        lp.integrality_ = ([highspy.HighsVarType.kInteger if b else highspy.HighsVarType.kContinuous
                            for b in prob.integer] + [highspy.HighsVarType.kContinuous] * nt)
        mip.passModel(lp)
        mip.setOptionValue("mip_rel_gap", max(float(settings.mip_gap) * 0.25, 1e-9))
        mip.setOptionValue("mip_abs_gap", 0.0)

        def add_cuts(x: np.ndarray) -> int:
            """Tangents at x where the epigraph is under-estimated; returns the number added."""
            if nt == 0:
                return 0
            if separable:
                rows_idx, rows_val, rhs = [], [], []
                for k, j in enumerate(qj):
                    # t_j >= d a v_j - ½ d a²   <=>   d a v_j - t_j <= ½ d a²
                    a = x[j]
                    rows_idx.append(np.array([j, n + k], dtype=np.int32))
                    rows_val.append(np.array([d[j] * a, -1.0]))
                    rhs.append(0.5 * d[j] * a * a)
            else:
                g = P @ x
                f = 0.5 * x @ g
                nz = np.nonzero(g)[0]
                rows_idx = [np.concatenate([nz, [n]]).astype(np.int32)]
                rows_val = [np.concatenate([g[nz], [-1.0]])]
                rhs = [float(g @ x - f)]
            starts = np.cumsum([0] + [len(r) for r in rows_idx[:-1]]).astype(np.int32)
            mip.addRows(len(rhs), np.full(len(rhs), -inf), np.array(rhs), int(sum(len(r) for r in rows_idx)),
                        starts, np.concatenate(rows_idx), np.concatenate(rows_val))
            return len(rhs)

        def epi(x: np.ndarray) -> np.ndarray:
            if nt == 0:
                return np.zeros(0)
            return 0.5 * d[qj] * x[qj] ** 2 if separable else np.array([0.5 * x @ (P @ x)])

        # initial tangents at 0 and at finite bounds
        add_cuts(np.zeros(n))
        for side in (lb, ub):
            pts = np.where(np.isfinite(side), side, 0.0)
            if np.any(pts != 0):
                add_cuts(pts)
        build = time.perf_counter() - t0

        t1 = time.perf_counter()
        deadline = None if settings.time_limit is None else t1 + float(settings.time_limit)
        best_x: np.ndarray | None = None
        best = np.inf
        lower = -np.inf
        nodes = 0
        it = 0
        message = ""
        term = Termination.ERROR
        MS = highspy.HighsModelStatus
        while True:
            it += 1
            if deadline is not None:
                left = deadline - time.perf_counter()
                if left <= 0:
                    term = Termination.FEASIBLE if best_x is not None else Termination.TIME_LIMIT_NO_INCUMBENT
                    message = f"time limit after {it - 1} MILP rounds"
                    break
                mip.setOptionValue("time_limit", float(left))
            if best_x is not None:
                mip.setSolution(self._solution(best_x, epi(best_x)))
            mip.run()
            st = mip.getModelStatus()
            info = mip.getInfo()
            nodes += int(info.mip_node_count)
            if st in (MS.kInfeasible,):
                term = Termination.INFEASIBLE if best_x is None else Termination.ERROR
                message = "HiGHS: the MILP is infeasible"
                break
            if st == MS.kUnboundedOrInfeasible or st == MS.kUnbounded:
                term = Termination.INFEASIBLE if best_x is None else Termination.ERROR
                message = f"HiGHS status {mip.modelStatusToString(st)}"
                break
            has_sol = info.primal_solution_status == 2
            if has_sol:
                xm = np.asarray(mip.getSolution().col_value, float)[:n]
                lower = max(lower, float(info.mip_dual_bound))
            else:
                xm = None
                lower = max(lower, float(info.mip_dual_bound)) if np.isfinite(info.mip_dual_bound) else lower
            if xm is not None:
                xm[prob.integer] = np.round(xm[prob.integer])
                fm = prob.objective(xm)
                if fm < best and feasible(prob, xm):
                    best, best_x = fm, xm.copy()
                xq = fixed_integer_qp(prob, xm, deadline)
                if xq is not None:
                    fq = prob.objective(xq)
                    if fq < best:
                        best, best_x = fq, xq.copy()
                    add_cuts(xq)
                add_cuts(xm)
            if st == MS.kTimeLimit:
                term = Termination.FEASIBLE if best_x is not None else Termination.TIME_LIMIT_NO_INCUMBENT
                message = f"time limit in MILP round {it}"
                break
            if st != MS.kOptimal:
                term = Termination.FEASIBLE if best_x is not None else Termination.ERROR
                message = f"HiGHS status {mip.modelStatusToString(st)} in MILP round {it}"
                break
            if best_x is not None and relative_gap(best, lower) <= settings.mip_gap:
                term = Termination.OPTIMAL
                message = f"gap closed after {it} MILP rounds"
                break
            if it >= 200:
                term = Termination.FEASIBLE if best_x is not None else Termination.ERROR
                message = "200 MILP rounds without closing the gap"
                break
        solve = time.perf_counter() - t1
        gap = relative_gap(best if best_x is not None else None, lower)
        obj = float(best) if best_x is not None else float("nan")
        return SolverResult(term, best_x, obj, float(lower), gap, nodes, build, solve, self.name, version,
                            message=message, info={"rounds": it})

    @staticmethod
    def _solution(x: np.ndarray, t: np.ndarray) -> Any:
        import highspy

        s = highspy.HighsSolution()
        s.col_value = list(np.concatenate([x, t]))
        s.value_valid = True
        return s
