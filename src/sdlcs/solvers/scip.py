"""SCIP through PySCIPOpt: the default MIQP backend (Apache-2.0, binaries in the wheel).

SCIP's objective must be linear, so the convex quadratic part goes into epigraph
variables: one ``t_j >= ½ P_jj v_j²`` per variable when P is diagonal (tighter outer
approximation), else one ``t >= ½ v'Pv``.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..miqp import MIQP
from .base import SolverResult, SolverSettings, Termination, relative_gap

__all__ = ["ScipBackend"]

log = logging.getLogger(__name__)


class ScipBackend:
    """MIQP backend on SCIP (PySCIPOpt)."""

    name = "scip"
    kinds = ("miqp",)
    install_hint = "pip install pyscipopt  (it is a core dependency of sdlcs: reinstall with pip install sdlcs)"

    def available(self) -> bool:
        """Whether PySCIPOpt imports."""
        try:
            import pyscipopt  # noqa: F401
        except ImportError:
            return False
        return True

    def version(self) -> str:
        """SCIP and PySCIPOpt versions."""
        import pyscipopt

        m = pyscipopt.Model()
        return f"SCIP {m.version()} (PySCIPOpt {pyscipopt.__version__})"

    def license_state(self) -> str:
        """Always "open source (Apache-2.0)"."""
        return "open source (Apache-2.0)"

    def build(self, prob: MIQP, settings: SolverSettings) -> tuple[Any, list[Any]]:
        """Translate ``prob`` into a ``pyscipopt.Model``; returns the model and its variables."""
        import pyscipopt as scip

        model = scip.Model("sdlcs")
        if not settings.verbose:
            model.hideOutput()
        n = prob.n
        inf = model.infinity()
        lb = np.where(np.isfinite(prob.lb), prob.lb, -inf)
        ub = np.where(np.isfinite(prob.ub), prob.ub, inf)
        v = [model.addVar(name=f"v{j}", vtype="B" if prob.integer[j] and lb[j] >= 0 and ub[j] <= 1 else
                          ("I" if prob.integer[j] else "C"), lb=float(lb[j]), ub=float(ub[j])) for j in range(n)]

        def add_rows(A: sp.csr_matrix, b: np.ndarray, sense: str, tag: str) -> None:
            A = A.tocsr()
            for r in range(A.shape[0]):
                lo, hi = A.indptr[r], A.indptr[r + 1]
                if lo == hi:
                    if (sense == "==" and abs(b[r]) > 1e-9) or (sense == "<=" and b[r] < -1e-9):
                        raise SolverError(f"row {tag}{r} has no variables but an unsatisfiable right-hand side {b[r]}")
                    continue
                expr = scip.quicksum(float(c) * v[j] for j, c in zip(A.indices[lo:hi], A.data[lo:hi]))
                model.addCons(expr == float(b[r]) if sense == "==" else expr <= float(b[r]), name=f"{tag}{r}")

        add_rows(prob.A_eq, prob.b_eq, "==", "eq")
        add_rows(prob.A_in, prob.b_in, "<=", "in")
        lin = scip.quicksum(float(prob.q[j]) * v[j] for j in np.nonzero(prob.q)[0])
        P = sp.csc_matrix(prob.P)
        offdiag = P - sp.diags(P.diagonal())
        obj = lin + float(prob.c)
        if P.nnz:
            if offdiag.count_nonzero() == 0:
                d = P.diagonal()
                for j in np.nonzero(d)[0]:
                    t = model.addVar(name=f"t{j}", lb=0.0, ub=inf)
                    model.addCons(0.5 * float(d[j]) * v[j] * v[j] <= t, name=f"epi{j}")
                    obj = obj + t
            else:
                coo = P.tocoo()
                t = model.addVar(name="t", lb=0.0, ub=inf)
                model.addCons(scip.quicksum(0.5 * float(c) * v[i] * v[j] for i, j, c in zip(coo.row, coo.col, coo.data)) <= t,
                              name="epi")
                obj = obj + t
        model.setObjective(obj, "minimize")
        if prob.priority is not None:
            for j in np.nonzero(prob.priority)[0]:
                model.chgVarBranchPriority(v[j], int(prob.priority[j]))
        # The epigraph rows carry the objective: with SCIP's default feasibility tolerance
        # (1e-6) the true objective at the returned point can exceed the reported one by
        # more than a 1e-6 gap, so rows are held to 1e-8.
        model.setParam("numerics/feastol", 1e-8)
        model.setParam("limits/gap", float(settings.mip_gap))
        model.setParam("limits/absgap", 0.0)
        if settings.time_limit is not None:
            model.setParam("limits/time", float(settings.time_limit))
        model.setParam("randomization/randomseedshift", int(settings.seed) % 2**31)
        model.setParam("parallel/maxnthreads", int(settings.threads))
        for k, val in settings.options.items():
            model.setParam(k, val)
        if prob.start is not None and np.all(np.isfinite(prob.start)):
            sol = model.createSol()
            for j in range(n):
                model.setSolVal(sol, v[j], float(prob.start[j]))
            model.addSol(sol, free=True)
        return model, v

    def solve(self, prob: MIQP, settings: SolverSettings) -> SolverResult:
        """Solve ``prob`` with SCIP; never raises for infeasibility or limits."""
        import pyscipopt

        version = self.version()
        t0 = time.perf_counter()
        try:
            model, v = self.build(prob, settings)
        except KeyError as exc:
            raise SolverError(f"SCIP rejected a parameter: {exc}; check --option names against SCIP's parameter list") from None
        build = time.perf_counter() - t0
        t1 = time.perf_counter()
        try:
            model.optimize()
        except Exception as exc:  # PySCIPOpt raises plain Exceptions
            return SolverResult(Termination.ERROR, None, float("nan"), float("nan"), float("inf"), 0, build,
                                time.perf_counter() - t1, self.name, version, message=f"SCIP failed: {exc}")
        solve = time.perf_counter() - t1
        status = model.getStatus()
        nsols = model.getNSols()
        nodes = int(model.getNNodes())
        bound = float(model.getDualbound()) if status not in ("infeasible",) else float("inf")
        x = None
        obj = float("nan")
        if nsols > 0:
            sol = model.getBestSol()
            x = np.array([model.getSolVal(sol, vj) for vj in v])
            ints = prob.integer
            x[ints] = np.round(x[ints])
            obj = prob.objective(x)
        gap = relative_gap(obj if x is not None else None, bound)
        if status == "infeasible":
            term = Termination.INFEASIBLE
        elif status == "inforunbd" or status == "unbounded":
            term = Termination.INFEASIBLE if x is None else Termination.ERROR
        elif x is not None:
            term = Termination.OPTIMAL if (status in ("optimal", "gaplimit") and gap <= max(settings.mip_gap, 1e-9) * 1.0001
                                           or status == "optimal") else Termination.FEASIBLE
        elif status in ("timelimit", "nodelimit", "totalnodelimit", "stallnodelimit", "memlimit", "userinterrupt",
                        "sollimit", "bestsollimit", "restartlimit"):
            term = Termination.TIME_LIMIT_NO_INCUMBENT
        else:
            term = Termination.ERROR
        if term == Termination.OPTIMAL and status == "optimal":
            gap = min(gap, relative_gap(obj, bound))
        return SolverResult(term, x, obj, bound, gap, nodes, build, solve, self.name, version,
                            message=f"SCIP status {status}", info={"n_solutions": int(nsols)})
