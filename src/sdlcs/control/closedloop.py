"""Closed loop: shrinking-horizon re-planning against the exact LCP with noise.

The paper's conclusion proposes to re-plan from measured states.  :func:`closed_loop`
simulates it.  At every step t = 0..N−1 of every sample:

1. **Measure** the state x_t exactly (full state feedback, no sensor noise).
2. **Re-plan** the MIQPCC (``method``, e.g. "miqpcc" or "miqpcc-consistent") over the
   remaining horizon N − t from x_t with Σ_0 = 0.  The sub-task keeps the state
   inequalities at the steps still to come (k > t, shifted by −t); those at k <= t are
   already decided by the measured states.  **Remaining budget** (``budget``):

   - ``"allocated"`` (default): every remaining inequality and every remaining
     complementarity pair keeps the individual risk the open-loop Boole split gave it, so
     the risks of the sub-task add up to Δ minus the risk allocated to the steps already
     executed.  Margins still shrink, because Σ restarts from 0 at the measured state.
   - ``"full"``: the remaining risks are scaled up so that they add up to the whole budget
     again at every re-plan (the "re-spend Δ" rule of many SMPC schemes; no guarantee).

3. **Warm start.** The previous plan's modes, shifted by one step, are fixed and the
   resulting convex QP is solved with HiGHS (milliseconds; path "qp").  If that QP is
   infeasible, the mode sequences that move one mode switch by one step are tried
   ("qp-neighbor", :func:`mode_neighbors`).  Only then the full MIQP is solved with SCIP
   ("miqp", the *fallback*).  If the chance-constrained re-plan is infeasible from the
   measured state (it can be: the margins are fixed, the state is not), the same chain runs
   on the deterministic twin of the sub-task (margins 0; "relaxed-qp", "relaxed-miqp").
   If nothing is found, the previous plan's next input is applied ("none", counted as
   ``no_plan``).  Every re-plan is re-verified (:func:`sdlcs.verify.verify_point`) before
   it is used.
4. **Apply** u_t and step the *exact* LCP (ε = 0) with the sample's parameters (drawn once
   per trajectory, by :class:`sdlcs.evaluation.montecarlo.RolloutModel`) and noise w_t, v_t, using
   :func:`sdlcs.evaluation.step.lcs_step` for all samples at once (a sample whose state
   diverges is unsolved from then on, and is not re-planned).

A sample violates if any untightened state inequality of the task fails at any step, or an
LCP could not be solved, as in :mod:`sdlcs.evaluation.montecarlo`.  The violation rate gets an exact
Clopper-Pearson interval.  The cost is the realized Σ_t x_t'Q x_t + u_t'R u_t.  Every
re-plan's wall time is recorded, with which path (QP or MIQP fallback) produced it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from sdlcs.api import compile as compile_
from sdlcs.api import default_solver, solve, solve_compiled
from sdlcs.errors import InfeasibleTaskError, NoPlanError, TaskError, VerificationError
from sdlcs.evaluation.montecarlo import BLOCK, RolloutModel, clopper_pearson
from sdlcs.evaluation.step import lcs_step, matvec_lr
from sdlcs.formulations.miqpcc import x0_free_options
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.transforms import BUDGET_RULES, replace_x0, subtask
from sdlcs.plan import Plan
from sdlcs.solvers.base import SolverSettings, get_backend
from sdlcs.solvers.modesearch import FixedModeQP, mode_neighbors
from sdlcs.verify import verify_point

__all__ = ["ClosedLoopResult", "closed_loop", "PATHS", "FALLBACK_PATHS"]

log = logging.getLogger(__name__)

_VIOL_TOL = 1e-9


# ------------------------------------------------------------------------------------
# the shrinking-horizon sub-task
# ------------------------------------------------------------------------------------
# ------------------------------------------------------------------------------------
# results
# ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """The closed-loop simulation's verdict.

    Attributes
    ----------
    system, method, delta, budget : str, str, float, str
    samples, seed, confidence
    violations : int
    rate, ci_low, ci_high : float
        Violation rate and its Clopper-Pearson interval.
    cost_mean, cost_std : float
        Realized cost Σ x'Qx + u'Ru over the samples.
    open_loop_objective : float
        The open-loop plan's cost (the first re-plan, shared by every sample).
    open_loop_solve_time : float
    solve_times : ndarray
        Seconds of every re-plan at t >= 1 (QP or fallback MIQP, with verification).
    fallback : ndarray of bool
        Same length: whether that re-plan needed a full MIQP or the relaxed problem
        (:data:`FALLBACK_PATHS`).
    path : ndarray of str
        Same length: how that re-plan was obtained (:data:`PATHS`).
    replan_step : ndarray of int
        Same length: the step t of that re-plan.
    no_plan : int
        Re-plans that found no plan (the previous plan's input was applied).
    lcp_unsolved : int
        Samples with an unsolved LCP (counted as violations).
    per_inequality : ndarray (L,)
        Fraction of samples failing each one-sided inequality.
    inequality_names : tuple of str
    trajectories : ndarray (samples, N + 1, nx)
    inputs : ndarray (samples, N, nu)
    elapsed : float
    """

    system: str
    method: str
    delta: float
    budget: str
    samples: int
    seed: Any
    confidence: float
    violations: int
    rate: float
    ci_low: float
    ci_high: float
    cost_mean: float
    cost_std: float
    open_loop_objective: float
    open_loop_solve_time: float
    solve_times: np.ndarray
    fallback: np.ndarray
    path: np.ndarray
    replan_step: np.ndarray
    no_plan: int
    lcp_unsolved: int
    per_inequality: np.ndarray
    inequality_names: tuple[str, ...]
    trajectories: np.ndarray
    inputs: np.ndarray
    elapsed: float
    info: dict[str, Any] = field(default_factory=dict)

    def timing(self) -> dict[str, float]:
        """Per-re-plan time statistics (seconds) and the fallback fraction."""
        st = self.solve_times
        if not st.size:
            return {"replans": 0}
        qp = st[~self.fallback]
        fb = st[self.fallback]
        return {"replans": int(st.size), "median": float(np.median(st)), "p90": float(np.quantile(st, 0.9)),
                "p99": float(np.quantile(st, 0.99)), "max": float(st.max()), "mean": float(st.mean()),
                "qp_median": float(np.median(qp)) if qp.size else float("nan"),
                "qp_max": float(qp.max()) if qp.size else float("nan"),
                "fallback_fraction": float(self.fallback.mean()), "fallback_count": int(self.fallback.sum()),
                "fallback_median": float(np.median(fb)) if fb.size else float("nan"),
                "fallback_max": float(fb.max()) if fb.size else float("nan")}

    def summary(self) -> dict[str, Any]:
        """Scalars for tables and JSON."""
        return {"system": self.system, "method": self.method, "delta": self.delta, "budget": self.budget,
                "samples": self.samples, "seed": self.seed, "confidence": self.confidence,
                "violations": self.violations, "rate": self.rate, "ci_low": self.ci_low, "ci_high": self.ci_high,
                "cost_mean": self.cost_mean, "cost_std": self.cost_std, "open_loop_objective": self.open_loop_objective,
                "open_loop_solve_time": self.open_loop_solve_time, "no_plan": self.no_plan,
                "lcp_unsolved": self.lcp_unsolved, "elapsed": self.elapsed,
                **{f"time_{k}": v for k, v in self.timing().items()}}


# ------------------------------------------------------------------------------------
# the simulator
# ------------------------------------------------------------------------------------
@dataclass
class _Stage:
    """Everything of the re-plan at one step t that does not depend on the sample."""

    t: int
    task: Task
    compiled: Any
    qp: FixedModeQP | None
    ok: bool
    method: str = "miqpcc"
    options: dict[str, Any] = field(default_factory=dict)


def _stage(system: SDLCS, task: Task, t: int, x_nom: np.ndarray, method: str, budget: str,
           options: dict[str, Any]) -> _Stage:
    tk = subtask(system, task, t, x_nom, budget)
    try:
        compiled = compile_(system, tk, method, **{**options, **x0_free_options()})
    except InfeasibleTaskError as exc:
        log.warning("closed loop: the re-plan at t=%d cannot be compiled (%s); samples keep their previous plans",
                    t, exc)
        return _Stage(t, tk, None, None, False, method, dict(options))
    return _Stage(t, tk, compiled, FixedModeQP(compiled.problem), True, method, dict(options))


def _verified(stage: _Stage, system: SDLCS, v: np.ndarray, x0: np.ndarray) -> dict[str, np.ndarray] | None:
    """Re-verify a re-plan against the model (with the measured initial state); None if it fails."""
    sol = stage.compiled.problem.extract(v)
    ver = verify_point(system, replace_x0(stage.task, x0), stage.compiled.margins, sol)
    return sol if ver.ok else None


def closed_loop(system: SDLCS, task: Task, *, delta: float | None = None, samples: int = 200,
                seed: int | np.random.SeedSequence = 0, method: str = "miqpcc", budget: str = "allocated",
                solver: str | None = None, fallback_settings: SolverSettings | None = None, confidence: float = 0.95,
                open_loop: Plan | None = None, neighbors: bool = True, jobs: int = 1, chunk: int | None = None,
                progress: Callable[[int, int], None] | None = None, **options: Any) -> ClosedLoopResult:
    """Simulate shrinking-horizon re-planning against the exact LCP with noise (module docstring).

    Parameters
    ----------
    system, task
    delta : float, optional
        Overrides ``task.delta``.
    samples : int
        Closed-loop episodes.
    seed : int or SeedSequence
        Parameters and noise are drawn as in :mod:`sdlcs.evaluation.montecarlo` (block 0, 1, ... of
        :data:`~sdlcs.evaluation.montecarlo.BLOCK` samples), so episode s sees the same parameters and
        noise as sample s of an open-loop evaluation with the same seed.
    method : str
        The re-planning compiler.
    budget : {"allocated", "full"}
        Remaining-budget rule.
    solver : str
        Backend of the fallback MIQP.
    fallback_settings : SolverSettings, optional
        Settings of the fallback MIQP (default: 60 s time limit, gap 1e-4).
    confidence : float
    open_loop : Plan, optional
        The open-loop plan at t = 0 if already solved (must match ``method`` and Δ).
    neighbors : bool
        When the shifted modes give an infeasible QP, also try the mode sequences that move
        one mode switch by one step (see :func:`mode_neighbors`) before the MIQP fallback.
    jobs : int
        Worker processes; the samples are split into chunks of ``chunk`` (the random numbers
        are drawn before the split, so the results do not depend on either, only the timings).
    chunk : int, optional
        Samples per unit of work (default: the samples split into about 2 units per job,
        at most 25 samples each).
    progress : callable(done, samples), optional
    **options
        The compiler's options.
    """
    if delta is not None:
        task = task.with_delta(delta)
    if budget not in BUDGET_RULES:
        raise TaskError(f"budget must be one of {BUDGET_RULES}, got {budget!r}")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise TaskError(f"samples must be a positive integer, got {samples!r}")
    t_start = time.perf_counter()
    fb_set = fallback_settings or SolverSettings(time_limit=60.0, mip_gap=1e-4)
    if open_loop is None:
        open_loop = solve(system, task, method=method, solver=solver, **options)
    P0 = open_loop
    S = int(samples)
    model = RolloutModel.from_plan(P0, "exact")
    # random numbers: the blocks of sdlcs.evaluation.montecarlo
    xi_l, w_l, v_l = [], [], []
    for b in range(-(-S // BLOCK)):
        rnd = model.draw(seed, b, min(BLOCK, S - b * BLOCK))
        xi_l.append(rnd["xi"])
        w_l.append(rnd["w"])
        v_l.append(rnd["v"])
    xi = np.concatenate(xi_l, axis=0)
    wn = np.concatenate(w_l, axis=1)
    vn = np.concatenate(v_l, axis=1)
    solver = solver or default_solver("miqp")
    backend = get_backend(solver, kind="miqp")
    if chunk is None:
        chunk = max(1, min(25, -(-S // (2 * max(int(jobs), 1)))))
    if int(jobs) < 1 or int(chunk) < 1:
        raise TaskError("jobs and chunk must be at least 1")
    bounds = list(range(0, S, int(chunk))) + [S]
    units = [(system, task, P0, model, method, budget, options, neighbors, solver, fb_set,
              xi[i:j], wn[:, i:j], vn[:, i:j]) for i, j in zip(bounds[:-1], bounds[1:])]
    done = [0]

    def arrived(i: int, r: dict[str, Any]) -> None:
        done[0] += r["x"].shape[0]
        if progress:
            progress(done[0], S)

    from sdlcs.evaluation.parallel import run_units

    parts = run_units(_simulate_chunk, units, jobs=int(jobs), on_result=arrived)
    x = np.concatenate([r["x"] for r in parts])
    U = np.concatenate([r["u"] for r in parts])
    unsolved = np.concatenate([r["unsolved"] for r in parts])
    times = [v for r in parts for v in r["times"]]
    paths = [v for r in parts for v in r["paths"]]
    steps = [v for r in parts for v in r["steps"]]
    N = task.N
    ineq = task.inequalities()
    vals = np.einsum("slj,lj->sl", x[:, ineq.k, :], ineq.a)
    viol = vals > ineq.b + _VIOL_TOL * np.maximum(1.0, np.abs(ineq.b))
    bad = viol.any(axis=1) | unsolved
    cost = (np.einsum("ski,ij,skj->s", x[:, :N], task.Q, x[:, :N]) + np.einsum("ski,ij,skj->s", U, task.R, U))
    k = int(bad.sum())
    lo, hi = clopper_pearson(k, S, confidence)
    seed_rec: Any = (seed.entropy if isinstance(seed, np.random.SeedSequence) else int(seed))
    info = {"solver_version": f"HiGHS (fixed-mode QP) + {backend.version()} (fallback)",
            "seed_spawn_key": list(seed.spawn_key) if isinstance(seed, np.random.SeedSequence) else [],
            "fallback_settings": {"time_limit": fb_set.time_limit, "mip_gap": fb_set.mip_gap},
            "options": dict(options), "neighbors": bool(neighbors),
            "paths": {p_: int(sum(1 for q_ in paths if q_ == p_)) for p_ in PATHS}}
    path_arr = np.array(paths, dtype=object)
    return ClosedLoopResult(system=system.name, method=method, delta=task.delta, budget=budget, samples=S,
                            seed=seed_rec, confidence=confidence, violations=k, rate=k / S, ci_low=lo, ci_high=hi,
                            cost_mean=float(cost.mean()), cost_std=float(cost.std(ddof=1)) if S > 1 else 0.0,
                            open_loop_objective=float(P0.objective), open_loop_solve_time=float(P0.solve_time),
                            solve_times=np.array(times), fallback=np.isin(path_arr, FALLBACK_PATHS),
                            path=path_arr.astype(str),
                            replan_step=np.array(steps, int), no_plan=int(np.sum(path_arr == "none")),
                            lcp_unsolved=int(unsolved.sum()),
                            per_inequality=viol.mean(axis=0), inequality_names=ineq.names, trajectories=x, inputs=U,
                            elapsed=time.perf_counter() - t_start, info=info)


def _simulate_chunk(args: tuple) -> dict[str, Any]:
    """Simulate the closed loop for one chunk of samples (module-level, so workers can run it)."""
    (system, task, P0, model, method, budget, options, neighbors, solver, fb_set, xi, wn, vn) = args
    N, nx, nu = task.N, system.nx, system.nu
    S = xi.shape[0]
    Cs, Fs, hs = model.params(xi)
    x = np.empty((S, N + 1, nx))
    x[:, 0] = task.x0
    U = np.zeros((S, N, nu))
    # the current plan of every sample: its inputs, modes and forces from step t on
    cur_u = [P0.u.copy() for _ in range(S)]
    cur_z = [P0.z.copy() for _ in range(S)]
    cur_lam = [P0.lam.copy() for _ in range(S)]
    times: list[float] = []
    paths: list[str] = []
    steps: list[int] = []
    unsolved = np.zeros(S, bool)
    basis = np.full(S, -1, dtype=np.int64)
    dead = np.zeros(S, bool)
    for t in range(N):
        if t > 0:
            stage = _stage(system, task, t, P0.x[t], method, budget, options)
            relaxed: list[_Stage] = []   # built on first need
            for s in range(S):
                if dead[s]:  # a diverged sample has no state to re-plan from; it keeps its inputs
                    cur_u[s], cur_z[s], cur_lam[s] = cur_u[s][1:], cur_z[s][1:], cur_lam[s][1:]
                    continue
                t0 = time.perf_counter()
                zprev = cur_z[s][1:] if cur_z[s].shape[0] > 1 else cur_z[s]
                sol, how = _replan_chain(stage, relaxed, system, task, t, P0, budget, x[s, t], zprev, neighbors,
                                         solver, fb_set)
                times.append(time.perf_counter() - t0)
                paths.append(how)
                steps.append(t)
                if sol is None:
                    cur_u[s] = cur_u[s][1:]
                    cur_z[s] = cur_z[s][1:]
                    cur_lam[s] = cur_lam[s][1:]
                else:
                    cur_u[s], cur_z[s], cur_lam[s] = sol["u"], np.round(sol["z"]), sol["lam"]
        u_t = np.array([cu[0] for cu in cur_u])
        U[:, t] = u_t
        prefer = np.array([cl[0] > 1e-9 * max(1.0, float(np.abs(cl[0]).max())) for cl in cur_lam])
        st = lcs_step(system, x[:, t], u_t, h=hs, F=Fs, C=Cs, warm=basis, prefer=prefer, dead=dead,
                      v=matvec_lr(model.Lv, vn[t]) if model.Lv.shape[1] else None,
                      w=matvec_lr(model.Lw, wn[t]) if model.Lw.shape[1] else None)
        basis, dead = st.basis, st.dead
        unsolved |= st.unsolved
        x[:, t + 1] = st.x
    return {"x": x, "u": U, "unsolved": unsolved, "times": times, "paths": paths, "steps": steps}


def _warm_replan(stage: _Stage, system: SDLCS, x0: np.ndarray, zprev: np.ndarray,
                 neighbors: bool) -> tuple[dict[str, np.ndarray] | None, str]:
    """The fixed-mode QP with the shifted modes, then (optionally) with their neighbours."""
    v, _ = stage.qp.solve(x0, zprev)
    if v is not None:
        sol = _verified(stage, system, v, x0)
        if sol is not None:
            return sol, "shifted"
    if not neighbors:
        return None, ""
    best, best_obj = None, np.inf
    prob = stage.compiled.problem
    for zz in mode_neighbors(zprev):
        v, _ = stage.qp.solve(x0, zz)
        if v is None:
            continue
        obj = prob.objective(v)
        if obj < best_obj:
            sol = _verified(stage, system, v, x0)
            if sol is not None:
                best, best_obj = sol, obj
    return (best, "neighbor") if best is not None else (None, "")


#: How a re-plan was obtained, in the order they are tried.
PATHS = ("qp", "qp-neighbor", "miqp", "relaxed-qp", "relaxed-miqp", "none")
#: The paths that count as a fallback (a full MIQP was needed, or no chance-constrained plan existed).
FALLBACK_PATHS = ("miqp", "relaxed-qp", "relaxed-miqp", "none")


def _replan_chain(stage: _Stage, relaxed: list[_Stage], system: SDLCS, task: Task, t: int, P0: Plan, budget: str,
                  x0: np.ndarray, zprev: np.ndarray, neighbors: bool, solver: str,
                  settings: SolverSettings) -> tuple[dict[str, np.ndarray] | None, str]:
    """Re-plan from ``x0``: fixed-mode QP, its neighbours, the MIQP; then the same on the
    deterministic twin (margins 0) when the chance-constrained re-plan is infeasible."""
    if stage.ok:
        sol, how = _warm_replan(stage, system, x0, zprev, neighbors)
        if sol is not None:
            return sol, "qp" if how == "shifted" else "qp-neighbor"
        sol = _fallback(stage, system, x0, solver, settings)
        if sol is not None:
            return sol, "miqp"
    if not relaxed:
        relaxed.append(_stage(system, task, t, P0.x[t], "deterministic", budget,
                              {k: v for k, v in stage.options.items() if k in ("formulation",)}))
    rst = relaxed[0]
    if rst.ok:
        sol, _ = _warm_replan(rst, system, x0, zprev, neighbors)
        if sol is not None:
            return sol, "relaxed-qp"
        sol = _fallback(rst, system, x0, solver, settings)
        if sol is not None:
            return sol, "relaxed-miqp"
    return None, "none"


def _fallback(stage: _Stage, system: SDLCS, x0: np.ndarray, solver: str,
              settings: SolverSettings) -> dict[str, np.ndarray] | None:
    """The full MIQP from ``x0``, compiled for that state; None when it finds no verified plan."""
    try:
        c = compile_(system, replace_x0(stage.task, x0), stage.method, **stage.options)
        plan = solve_compiled(c, solver, settings)
    except (NoPlanError, VerificationError, InfeasibleTaskError) as exc:
        log.debug("closed loop: fallback MIQP at t=%d found no plan: %s", stage.t, exc)
        return None
    return {"u": plan.u, "z": plan.z, "lam": plan.lam, "x": plan.x}
