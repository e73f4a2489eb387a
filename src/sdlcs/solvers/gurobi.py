"""Gurobi through gurobipy: an optional MIQP backend (``pip install sdlcs[gurobi]``).

The pip wheel carries a size-limited licence.  A model beyond its limits raises Gurobi
error 10010; this backend reports that as :class:`~sdlcs.errors.SolverLicenseError` with
the model's size, never as an opaque solver failure.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import SolverError, SolverLicenseError
from sdlcs.solvers.highs import feasible, fixed_integer_qp
from sdlcs.solvers.miqp import MIQP
from sdlcs.solvers.base import SolverResult, SolverSettings, Termination, relative_gap, solver_parameters

__all__ = ["GurobiBackend"]

log = logging.getLogger(__name__)

_SIZE_LIMIT = 10010
_NO_LICENSE = (10009, 10032, 10024)


class GurobiBackend:
    """MIQP backend on Gurobi (gurobipy's matrix API)."""

    name = "gurobi"
    kinds = ("miqp",)
    install_hint = "pip install 'sdlcs[gurobi]'  (or pip install gurobipy; a full licence lifts the size limit)"

    def available(self) -> bool:
        """Whether gurobipy imports."""
        try:
            import gurobipy  # noqa: F401
        except ImportError:
            return False
        return True

    def version(self) -> str:
        """Gurobi's version."""
        import gurobipy as gp

        return "Gurobi " + ".".join(str(v) for v in gp.gurobi.version())

    def license_state(self) -> str:
        """A short description of the licence: "full", "size-limited (pip)" or an error."""
        import gurobipy as gp

        try:
            with gp.Env(params={"OutputFlag": 0}) as env, gp.Model(env=env) as m:
                x = m.addMVar(201, ub=1.0)
                m.setObjective(x @ x)
                m.optimize()
            return "full licence"
        except gp.GurobiError as exc:
            if exc.errno == _SIZE_LIMIT:
                return "size-limited licence (pip): at most 200 variables in a quadratic model, 2000 in a linear one"
            return f"licence error {exc.errno}: {exc}"

    def solve(self, prob: MIQP, settings: SolverSettings) -> SolverResult:
        """Solve ``prob``; raises :class:`SolverLicenseError` when the licence refuses it."""
        import gurobipy as gp
        from gurobipy import GRB

        version = self.version()
        t0 = time.perf_counter()
        try:
            env = gp.Env(empty=True)
            env.setParam("OutputFlag", 1 if settings.verbose else 0)
            env.start()
        except gp.GurobiError as exc:
            raise SolverLicenseError(f"Gurobi could not start ({exc}); check the licence with 'sdlcs solvers' or use --solver scip") from None
        try:
            m = gp.Model("sdlcs", env=env)
            vtype = np.where(prob.integer, GRB.INTEGER, GRB.CONTINUOUS)
            vtype = np.where(prob.integer & (prob.lb >= 0) & (prob.ub <= 1), GRB.BINARY, vtype)
            x = m.addMVar(prob.n, lb=np.where(np.isfinite(prob.lb), prob.lb, -GRB.INFINITY),
                          ub=np.where(np.isfinite(prob.ub), prob.ub, GRB.INFINITY), vtype=vtype)
            if prob.A_eq.shape[0]:
                m.addMConstr(sp.csr_matrix(prob.A_eq), x, "=", prob.b_eq)
            options = solver_parameters(settings.options)    # SCIP's search rules do not apply here
            use_ind = bool(options.pop("sdlcs/indicators", True)) and prob.indicators is not None
            A_in, b_in = sp.csr_matrix(prob.A_in), prob.b_in
            if use_ind:
                ind = prob.indicators.padded(prob.n)
                keep = np.ones(A_in.shape[0], bool)
                keep[ind.replaces] = False
                A_in = sp.vstack([A_in[keep], sp.csr_matrix(ind.A_lin)], format="csr")
                b_in = np.concatenate([b_in[keep], ind.b_lin])
            if A_in.shape[0]:
                m.addMConstr(A_in, x, "<", b_in)
            if use_ind:
                xs = x.tolist()
                Ai = sp.csr_matrix(ind.A)
                for q in range(Ai.shape[0]):
                    lo, hi = Ai.indptr[q], Ai.indptr[q + 1]
                    expr = gp.LinExpr(Ai.data[lo:hi].tolist(), [xs[int(j)] for j in Ai.indices[lo:hi]])
                    m.addGenConstrIndicator(xs[int(ind.var[q])], bool(ind.value[q]), expr, GRB.LESS_EQUAL, float(ind.b[q]))
            m.setMObjective(0.5 * sp.csr_matrix(prob.P), prob.q, float(prob.c), sense=GRB.MINIMIZE)
            m.Params.MIPGap = float(settings.mip_gap)
            m.Params.MIPGapAbs = 0.0
            m.Params.Threads = int(settings.threads)
            m.Params.Seed = int(settings.seed)
            if settings.time_limit is not None:
                m.Params.TimeLimit = float(settings.time_limit)
            for k, val in options.items():
                m.setParam(k, val)
            if prob.priority is not None:
                x.BranchPriority = prob.priority.astype(int)
            if prob.start is not None:
                x.Start = np.where(np.isfinite(prob.start), prob.start, GRB.UNDEFINED)
            m.update()
            build = time.perf_counter() - t0
            t1 = time.perf_counter()
            try:
                m.optimize()
            except gp.GurobiError as exc:
                if exc.errno == _SIZE_LIMIT:
                    raise SolverLicenseError(
                        f"Gurobi's size-limited licence refuses this model ({prob.n} variables, "
                        f"{prob.n_quadratic} in the quadratic objective; the pip licence allows 200 in a "
                        f"quadratic model). Use --solver scip, or install a full Gurobi licence.") from None
                if exc.errno in _NO_LICENSE:
                    raise SolverLicenseError(f"Gurobi has no valid licence ({exc}); use --solver scip") from None
                raise SolverError(f"Gurobi failed: {exc} (error {exc.errno})") from None
            solve = time.perf_counter() - t1
            status = m.Status
            xs = None
            obj = float("nan")
            repaired = False
            if m.SolCount > 0:
                xs = np.array(x.X, dtype=float)
                xs[prob.integer] = np.round(xs[prob.integer])
                if not feasible(prob, xs):     # binaries within IntFeasTol of 0/1, big-M rows off by M times it
                    fixed = fixed_integer_qp(prob, xs)
                    if fixed is not None:
                        xs, repaired = fixed, True
                obj = prob.objective(xs)
            try:
                bound = float(m.ObjBound)
            except (gp.GurobiError, AttributeError):
                bound = float("nan")
            gap = relative_gap(obj if xs is not None else None, bound)
            nodes = int(m.NodeCount) if hasattr(m, "NodeCount") else 0
            if status == GRB.OPTIMAL and xs is not None:
                term = Termination.OPTIMAL
            elif status in (GRB.INFEASIBLE, GRB.INF_OR_UNBD):
                term = Termination.INFEASIBLE
            elif xs is not None and status in (GRB.TIME_LIMIT, GRB.NODE_LIMIT, GRB.SOLUTION_LIMIT, GRB.INTERRUPTED,
                                                 GRB.ITERATION_LIMIT, GRB.SUBOPTIMAL, GRB.WORK_LIMIT, GRB.MEM_LIMIT):
                term = Termination.FEASIBLE
            elif xs is None and status in (GRB.TIME_LIMIT, GRB.NODE_LIMIT, GRB.ITERATION_LIMIT, GRB.INTERRUPTED,
                                             GRB.WORK_LIMIT, GRB.MEM_LIMIT):
                term = Termination.TIME_LIMIT_NO_INCUMBENT
            else:
                term = Termination.ERROR
            return SolverResult(term, xs, obj, bound, gap, nodes, build, solve, self.name, version,
                                message=f"Gurobi status {status}", info={"lp_iterations": int(m.IterCount),
                                      **({"repaired_at_integers": True} if repaired else {})})
        finally:
            try:
                m.dispose()  # type: ignore[possibly-undefined]
            except Exception:
                pass
            env.dispose()
