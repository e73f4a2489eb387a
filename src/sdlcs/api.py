"""The Python API that reads like the paper: ``plan = sdlcs.solve(system, task, delta=0.1)``.

One straight line: System + Task -> compile (a method) -> backend -> verify -> Plan.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from .errors import NoPlanError, VerificationError
from .formulations.base import Compiled, get_compiler
from .plan import Plan
from .solvers.base import SolverResult, SolverSettings, Termination, get_backend
from .system import SDLCS
from .task import Task
from .verify import VERIFY_TOL, verify_point

__all__ = ["compile", "solve", "solve_compiled", "plan_from_result"]

log = logging.getLogger(__name__)

_DEFAULT_SOLVER = {"miqp": "scip", "nlp": "ipopt"}


def compile(system: SDLCS, task: Task, method: str = "miqpcc", **options: Any) -> Compiled:  # noqa: A001
    """Compile ``task`` on ``system`` with ``method`` (see :data:`sdlcs.formulations.base.METHODS`)."""
    return get_compiler(method)(system, task, **options)


def plan_from_result(compiled: Compiled, result: SolverResult, settings: SolverSettings | None = None,
                     *, tol: float = VERIFY_TOL) -> Plan:
    """Verify a backend's point and turn it into a :class:`Plan`.

    Raises
    ------
    NoPlanError
        When the result has no point (infeasible, time limit without incumbent, error).
    VerificationError
        When the point fails re-verification against the model.
    """
    if not result.has_solution and compiled.kind == "nlp":
        notes = compiled.info.get("notes") or []
        extra = "".join(f" Note: {nt}." for nt in notes)
        raise NoPlanError(f"no plan for {compiled.system.name} ({compiled.method}): {result.message}.{extra}",
                          result=result)
    if not result.has_solution:
        what = {Termination.INFEASIBLE: "the solver proved the problem infeasible; relax the state chance "
                                        "constraints (their bounds or Δ), raise ε, or widen the input box",
                Termination.TIME_LIMIT_NO_INCUMBENT: "the time limit was reached before any feasible point was found "
                                                     f"(best bound {result.bound:.6g}); raise --time-limit",
                Termination.ERROR: f"the solver failed: {result.message}"}.get(result.termination, result.message)
        raise NoPlanError(f"no plan for {compiled.system.name} ({compiled.method}, Δ={compiled.task.delta:g}): {what}",
                          result=result)
    prob = compiled.problem
    sol = prob.extract(result.x) if hasattr(prob, "extract") else dict(result.info["solution"])
    has_modes = compiled.kind == "miqp"
    ver = verify_point(compiled.system, compiled.task, compiled.margins, sol, tol=tol, check_modes=has_modes)
    if not ver.ok:
        raise VerificationError(
            f"the {result.solver} point for {compiled.system.name} ({compiled.method}) fails re-verification: "
            f"{ver.worst} exceeds the tolerance {tol:g}; it is not returned as a plan", )
    violations = dict(ver.violations)
    extra_info: dict[str, Any] = {}
    if compiled.kind == "nlp":
        # The NLP's own checks: gap definition and lower bounds, variable bounds, and the final
        # relaxed complementarity within s_final + comp_tol (sdlcs.nlp.NLP.check).
        ok, nlp_viol, worst = prob.check(result.x, tol=tol)
        if not ok:
            raise VerificationError(
                f"the {result.solver} point for {compiled.system.name} ({compiled.method}) fails re-verification: "
                f"{worst}; it is not returned as a plan")
        violations.update(nlp_viol)
        extra_info = {k: v for k, v in compiled.info.items() if k not in ("precheck",)}
    s, t, m = compiled.system, compiled.task, compiled.margins
    x, u, lam = sol["x"], sol["u"], sol["lam"]
    z = np.round(sol["z"]) if has_modes else (lam > tol).astype(float)
    y = x[:-1] @ s.D.T + u @ s.E.T + lam @ s.F.T + s.h
    return Plan(method=compiled.method, x=x, u=u, lam=lam, z=z, y=y, Sigma_x=m.Sigma_x, psi=m.psi,
                tightening=m.tightening, alpha=m.alpha, kappa=m.kappa, zeta=m.zeta, eta=m.eta, theta=m.theta,
                status=result.termination.value, objective=result.objective, bound=result.bound, gap=result.gap,
                nodes=result.nodes, build_time=compiled.build_time + result.build_time, solve_time=result.solve_time,
                solver=result.solver, solver_version=result.solver_version, system=s, task=t,
                options=dict(compiled.options),
                settings={} if settings is None else {k: v for k, v in vars(settings).items()},
                verification={"tol": ver.tol, **violations},
                info={**extra_info, **{k: v for k, v in result.info.items() if k != "solution"}})


def solve_compiled(compiled: Compiled, solver: str | None = None, settings: SolverSettings | None = None) -> Plan:
    """Solve an already compiled problem and return its verified plan."""
    settings = settings or SolverSettings()
    backend = get_backend(solver or _DEFAULT_SOLVER[compiled.kind], kind=compiled.kind)
    result = backend.solve(compiled.problem, settings)
    log.info("%s on %s: %s, objective %.6g, gap %.2g, %.3f s", backend.name, compiled.system.name,
             result.termination.value, result.objective, result.gap, result.solve_time)
    return plan_from_result(compiled, result, settings)


def solve(system: SDLCS, task: Task, *, delta: float | None = None, method: str = "miqpcc", solver: str | None = None,
          settings: SolverSettings | None = None, time_limit: float | None = None, mip_gap: float | None = None,
          **options: Any) -> Plan:
    """Plan a trajectory: compile with ``method``, solve, verify, return a :class:`Plan`.

    Parameters
    ----------
    system : SDLCS
    task : Task
    delta : float, optional
        Overrides ``task.delta``.
    method : str
        "miqpcc" (eq. 14, default), "deterministic", "erm", "ccc-nlp".
    solver : str, optional
        Backend name; default SCIP for MIQPs and IPOPT for NLPs.
    settings : SolverSettings, optional
    time_limit, mip_gap : float, optional
        Shortcuts that override ``settings``.
    **options
        Passed to the method's compiler.

    Raises
    ------
    InfeasibleTaskError, NoPlanError, VerificationError, SolverNotAvailableError, SolverLicenseError
    """
    if delta is not None:
        task = task.with_delta(delta)
    settings = settings or SolverSettings()
    if time_limit is not None:
        settings = settings.replace(time_limit=time_limit)
    if mip_gap is not None:
        settings = settings.replace(mip_gap=mip_gap)
    compiled = compile(system, task, method, **options)
    return solve_compiled(compiled, solver, settings)
