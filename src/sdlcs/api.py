"""The Python API that reads like the paper: ``plan = sdlcs.solve(system, task, delta=0.1)``.

One straight line: System + Task -> compile (a method) -> backend -> verify -> Plan.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections import OrderedDict
from dataclasses import replace
from typing import Any

import numpy as np

from sdlcs.errors import NoPlanError, SdlcsError, VerificationError
from sdlcs.formulations.base import Compiled, get_method
from sdlcs.formulations.erm import InitialGuess
from sdlcs.plan import Plan
from sdlcs.solvers.base import SolverResult, SolverSettings, Termination, get_backend
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.validate import check_type
from sdlcs.verify import VERIFY_TOL, verify_point

__all__ = ["compile", "solve", "solve_compiled", "plan_from_result", "default_solver", "DEFAULT_SOLVER",
           "explain_infeasible"]

log = logging.getLogger(__name__)

#: The default backend of each kind of problem: the one rule, used by every caller of the pipeline.
DEFAULT_SOLVER = {"miqp": "scip", "nlp": "ipopt"}

#: Deterministic MIQP plans used as initial guesses of the NLP baselines, per (system, task, solver).
_INIT_CACHE: "OrderedDict[str, InitialGuess]" = OrderedDict()
_INIT_CACHE_SIZE = 16


def default_solver(kind: str) -> str:
    """The backend used for a ``kind`` ("miqp" or "nlp") problem when none is named."""
    return DEFAULT_SOLVER[kind]


def compile(system: SDLCS, task: Task, method: str = "miqpcc", **options: Any) -> Compiled:  # noqa: A001
    """Compile ``task`` on ``system`` with ``method`` (see :data:`sdlcs.formulations.base.METHODS`).

    For the NLP baselines with ``init="deterministic"`` (their default) the deterministic
    MIQP plan of the same task is solved here first, through this module's pipeline, and
    passed to the compiler as its initial guess (cached per system, task and solver within
    the process, so a β sweep solves it once).  If it fails, the compiler's nominal rollout
    is used instead, and the plan's ``info["init_note"]`` says why.
    """
    check_type("system", system, SDLCS, where="compile: ", what="an sdlcs.SDLCS")
    check_type("task", task, Task, where="compile: ", what="an sdlcs.Task")
    spec = get_method(method)
    if spec.initial_plan and isinstance(options.get("init", "deterministic"), str) \
            and options.get("init", "deterministic") == "deterministic":
        options = {**options, "init": _deterministic_guess(system, task, options.get("init_solver"),
                                                           options.get("init_time_limit"))}
    return spec.load()(system, task, **options)


def _deterministic_guess(system: SDLCS, task: Task, solver: str | None, time_limit: float | None) -> InitialGuess | str:
    """The deterministic MIQP plan as an :class:`InitialGuess` ("rollout" if it fails)."""
    t0 = time.perf_counter()
    key = _digest(system, task, {"solver": solver, "time_limit": time_limit})
    if key in _INIT_CACHE:
        _INIT_CACHE.move_to_end(key)
        hit = _INIT_CACHE[key]
        return replace(hit, info={"init": "deterministic", "init_time": time.perf_counter() - t0, "init_cached": True})
    try:
        plan = solve(system, task, method="deterministic", solver=solver, time_limit=time_limit)
    except SdlcsError as exc:
        log.warning("initial guess: the deterministic MIQP failed (%s); using a nominal rollout instead", exc)
        return InitialGuess.rollout_after(f"deterministic MIQP failed ({type(exc).__name__}: {exc}); fell back to a "
                                          "nominal rollout", time.perf_counter() - t0)
    guess = InitialGuess(x=np.array(plan.x), u=np.array(plan.u), lam=np.array(plan.lam), source="deterministic",
                         info={"init": "deterministic", "init_time": time.perf_counter() - t0, "init_cached": False,
                               "init_status": plan.status, "init_objective": plan.objective})
    _INIT_CACHE[key] = guess
    while len(_INIT_CACHE) > _INIT_CACHE_SIZE:
        _INIT_CACHE.popitem(last=False)
    return guess


def _digest(system: SDLCS, task: Task, extra: Any) -> str:
    h = hashlib.sha256()
    for k, v in sorted(system.arrays().items()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(v, dtype=float).tobytes())
    h.update(json.dumps(system.to_dict(), sort_keys=True, default=str).encode())
    h.update(json.dumps(task.to_dict(), sort_keys=True, default=str).encode())
    h.update(json.dumps(extra, sort_keys=True, default=str).encode())
    return h.hexdigest()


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
    # what this point is verified against and its plan carries (its own risk allocation, or
    # for an elastic model the rows its slack loosened): the one hook, Compiled.finish
    task_v, margins_v, margins_check, relax_info = compiled.point_margins(result.x)
    ver = verify_point(compiled.system, task_v, margins_check, sol, tol=tol, check_modes=has_modes)
    if not ver.ok:
        raise VerificationError(
            f"the {result.solver} point for {compiled.system.name} ({compiled.method}) fails re-verification: "
            f"{ver.worst} exceeds the tolerance {tol:g}; it is not returned as a plan", )
    violations = dict(ver.violations)
    extra_info: dict[str, Any] = {}
    if compiled.kind == "nlp":
        # The NLP's own checks: gap definition and lower bounds, variable bounds, and the final
        # relaxed complementarity within s_final + comp_tol (sdlcs.solvers.nlp.NLP.check).
        ok, nlp_viol, worst = prob.check(result.x, tol=tol)
        if not ok:
            raise VerificationError(
                f"the {result.solver} point for {compiled.system.name} ({compiled.method}) fails re-verification: "
                f"{worst}; it is not returned as a plan")
        violations.update(nlp_viol)
        extra_info = {k: v for k, v in compiled.info.items() if k not in ("precheck",)}
    if "allocation" in compiled.info:
        al = {k: v for k, v in compiled.info["allocation"].items() if k != "rows"}
        al["state_risk"] = float(np.sum(task_v.inequalities().share) * task_v.delta)
        extra_info["allocation"] = al
    s, t, m = compiled.system, task_v, margins_v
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
                info={**extra_info, **relax_info, **{k: v for k, v in result.info.items() if k != "solution"}},
                point=None if result.x is None else np.asarray(result.x, dtype=float))


def solve_compiled(compiled: Compiled, solver: str | None = None, settings: SolverSettings | None = None,
                   start: np.ndarray | None = None) -> Plan:
    """Solve a compiled problem, verify the point, and return its plan: the one pipeline.

    Every caller (:func:`solve`, the CLI, risk allocation, certification, the closed loop,
    sweeps) solves through this function, so there is one rule for the default backend
    (:data:`DEFAULT_SOLVER`) and every returned plan has passed :func:`plan_from_result`.

    Parameters
    ----------
    compiled : Compiled
    solver : str, optional
        Backend name; default :func:`default_solver` of the problem's kind.
    settings : SolverSettings, optional
    start : ndarray (n,), optional
        A full MIP start (the flat variable vector of the same compiled model, e.g.
        ``plan.point`` of an earlier solve).  Ignored unless it has the model's size and is
        finite; the backend checks its feasibility.

    Raises
    ------
    NoPlanError
        No point (its ``result`` holds the backend's termination, bound and timings).
    VerificationError, SolverNotAvailableError, SolverLicenseError, SolverError
    """
    settings = settings or SolverSettings()
    prob = compiled.problem
    if start is not None:
        v = np.asarray(start, dtype=float)
        if v.shape == (prob.n,) and np.all(np.isfinite(v)):
            compiled = replace(compiled, problem=replace(prob, start=v))
        else:
            log.info("start ignored: it has shape %s, the model has %d variables", v.shape, prob.n)
    backend = get_backend(solver or default_solver(compiled.kind), kind=compiled.kind)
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
    check_type("system", system, SDLCS, where="solve: ", what="an sdlcs.SDLCS")
    check_type("task", task, Task, where="solve: ", what="an sdlcs.Task")
    if delta is not None:
        task = task.with_delta(delta)
    settings = settings or SolverSettings()
    if time_limit is not None:
        settings = settings.replace(time_limit=time_limit)
    if mip_gap is not None:
        settings = settings.replace(mip_gap=mip_gap)
    compiled = compile(system, task, method, **options)
    return solve_compiled(compiled, solver, settings)


def explain_infeasible(system: SDLCS, task: Task, *, method: str = "miqpcc", solver: str | None = None,
                       settings: SolverSettings | None = None, penalty: float | None = None) -> dict[str, Any]:
    """Why ``task`` has no plan: the elastic problem's least-violating plan and what it relaxes.

    Solves the elastic form of ``method`` (:mod:`sdlcs.formulations.elastic`: L1 slacks on
    the state chance constraints, exact penalty) through :func:`solve_compiled`.

    Returns
    -------
    dict with ``relaxations`` (list of :class:`~sdlcs.formulations.elastic.Relaxation`,
    largest first), ``slack_total``, ``objective`` (the cost without the penalty), ``plan``
    (the elastic plan, verified with those bounds loosened), ``status``.

    Raises
    ------
    NoPlanError, InfeasibleTaskError
        When not even the elastic problem has a plan (the complementarity rows or the input
        box cannot be met; they stay hard).
    """
    from sdlcs.formulations.elastic import PENALTY, explain

    compiled = compile(system, task, "elastic", base=method, penalty=penalty)
    plan = solve_compiled(compiled, solver, settings)
    slack = np.asarray(plan.info.get("slack", np.zeros(0)), float)
    rho = PENALTY if penalty is None else float(penalty)
    return {"relaxations": explain(task, compiled.margins, slack), "slack_total": float(slack.sum()),
            "objective": float(plan.objective - rho * slack.sum()), "plan": plan, "status": plan.status}
