"""The closed-loop harness: controllers against a plant, episode by episode, in parallel.

:func:`closed_loop` runs ``samples`` episodes of the task's N steps.  In every episode

1. the **plant** (:class:`Plant`; default :class:`LCSPlant`, the exact LCP) is reset to x0
   with the episode's parameters and noise;
2. at every step the **controller** (:data:`CONTROLLERS`) answers the measured state (full
   state feedback, no sensor noise), then gets its idle time (the background MIQP of an
   MPC with ``background="idle"``), and the plant steps with the input.

Controllers
-----------
``"mpc"``
    :class:`~sdlcs.control.mpc.MPC` in receding mode (horizon ``horizon``, default N).
``"shrinking"``
    :class:`~sdlcs.control.mpc.MPC` in shrinking mode (the window N − t; the earlier
    simulation study, now with the anytime controller), planning exact contact at the
    mean by default (``contact``, :func:`~sdlcs.control.mpc.default_contact`).
``"deterministic"``
    The receding MPC on the deterministic twin (margins 0): what C3 and Benders-MPC solve.
``"open-loop"``
    The paper's open-loop plan (eq. 14 at Δ), applied as planned.
``"certified"``
    The certified open-loop plan (:func:`sdlcs.control.certify.certify`).

Randomness
----------
Parameters and noise are those of :mod:`sdlcs.evaluation.montecarlo` (blocks of
:data:`~sdlcs.evaluation.montecarlo.BLOCK` samples from ``seed``, parameters drawn once per
episode): episode s sees the parameters and noise of Monte Carlo sample s with the same seed,
and every controller of one run sees the same episodes.  An episode depends only on its own
numbers (the controller's QP workspaces and time estimates are reset with it), so the
results do not depend on ``jobs`` or ``chunk`` as long as no step runs out of time (with a
deadline, which tries fit is wall-clock behaviour).

Verdicts
--------
An episode violates if any untightened state inequality of the task fails at any step, or
an LCP could not be solved (as in the Monte Carlo).  The violation rate has an exact
Clopper-Pearson interval.  The cost is the realized Σ_t x_t'Q x_t + u_t'R u_t.  Every step
records its latency, path, whether its input was verified, and its slack.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from sdlcs.api import solve
from sdlcs.control.mpc import CONTACTS, MPC, PATHS as MPC_PATHS, default_contact
from sdlcs.errors import TaskError
from sdlcs.evaluation.montecarlo import BLOCK, RolloutModel, clopper_pearson
from sdlcs.evaluation.step import lcs_step, matvec_lr
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.transforms import BUDGET_RULES
from sdlcs.plan import Plan
from sdlcs.solvers.base import SolverSettings

__all__ = ["ClosedLoopResult", "closed_loop", "CONTROLLERS", "PATHS", "FALLBACK_PATHS", "Plant", "LCSPlant",
           "EpisodeSample", "OpenLoopController", "PLANTS"]

log = logging.getLogger(__name__)

_VIOL_TOL = 1e-9

#: The controllers of :func:`closed_loop`.
CONTROLLERS = ("mpc", "shrinking", "deterministic", "open-loop", "certified")
#: The harness controllers that are an :class:`~sdlcs.control.mpc.MPC`.
_MPC_CONTROLLERS = ("mpc", "shrinking", "deterministic")
#: Every path a step can take: the MPC's, and "open-loop" for a plan applied as planned.
PATHS = (*MPC_PATHS, "open-loop")
#: The paths that mean the re-plan could not meet the tightened rows with the shifted or
#: adopted modes alone (a neighbour, the elastic problem, or the previous plan was needed).
FALLBACK_PATHS = ("qp-neighbor", "elastic", "shifted")


# ------------------------------------------------------------------------------------
# plants
# ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class EpisodeSample:
    """The random numbers of one episode (the Monte Carlo layout).

    Attributes
    ----------
    index : int
        The episode (= Monte Carlo sample) number.
    C, F, h : ndarray or None
        The episode's parameters (None where the system's own are used).
    w : ndarray (N, nx)
        Process noise added to x_{k+1}.
    v : ndarray (N, nc)
        Contact noise added to the LCP's q.
    """

    index: int
    C: np.ndarray | None
    F: np.ndarray | None
    h: np.ndarray
    w: np.ndarray
    v: np.ndarray | None


class Plant(Protocol):
    """What the harness steps: reset to x0 with an episode's sample, then x, u -> x'.

    A simulator other than the exact LCP (e.g. a multibody engine) implements these two
    methods and is passed to :func:`closed_loop` as ``plant=factory`` (called once per unit
    of work with the system).
    """

    def reset(self, x0: np.ndarray, sample: EpisodeSample) -> np.ndarray:
        """Start an episode; return the first measured state."""
        ...

    def step(self, x: np.ndarray, u: np.ndarray, prefer: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """Apply u at x; return the next state and whether the step was solved (False: unsolved)."""
        ...


class LCSPlant:
    """The SDLCS of eq. (3) with the exact LCP (:func:`sdlcs.evaluation.step.lcs_step`).

    The episode's C, F, h and noise come from its :class:`EpisodeSample`; the LCP's basis is
    warm started from the previous step; ``prefer`` (the controller's planned contact set)
    breaks ties between several LCP solutions, the Monte Carlo's rule.
    """

    def __init__(self, system: SDLCS) -> None:
        self.system = system
        self.sample: EpisodeSample | None = None
        self.k = 0
        self.basis = np.full(1, -1, dtype=np.int64)
        self.dead = np.zeros(1, bool)

    def reset(self, x0: np.ndarray, sample: EpisodeSample) -> np.ndarray:
        self.sample, self.k = sample, 0
        self.basis = np.full(1, -1, dtype=np.int64)
        self.dead = np.zeros(1, bool)
        return np.asarray(x0, float).copy()

    def step(self, x: np.ndarray, u: np.ndarray, prefer: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        s, sm, k = self.system, self.sample, self.k
        st = lcs_step(s, np.asarray(x, float)[None], np.asarray(u, float), h=sm.h[None],
                      F=None if sm.F is None else sm.F[None], C=None if sm.C is None else sm.C[None],
                      warm=self.basis, prefer=None if prefer is None else np.asarray(prefer, bool)[None],
                      dead=self.dead, v=None if sm.v is None else sm.v[k][None], w=sm.w[k][None])
        self.basis, self.dead = st.basis, st.dead
        self.k += 1
        return st.x[0], not bool(st.unsolved[0])


#: Plant factories by name (the CLI's ``--simulator``).
PLANTS: dict[str, Callable[[SDLCS], Plant]] = {"lcp": LCSPlant}


# ------------------------------------------------------------------------------------
# the open-loop baselines as controllers
# ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _OpenLoopStep:
    u: np.ndarray
    t: int
    path: str = "open-loop"
    latency: float = 0.0
    deadline_miss: bool = False
    verified: bool = True
    slack: float = 0.0
    plan: dict[str, np.ndarray] | None = None
    qps: int = 0


class OpenLoopController:
    """A plan applied as planned: ``u_t`` of the plan whatever the state (a baseline).

    ``verified`` is True: the plan was verified from x0 when it was solved.
    """

    def __init__(self, plan: Plan, clock: Callable[[], float] | None = None) -> None:
        self.plan = plan
        self.clock = clock or time.perf_counter
        self._t = 0

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._t = 0

    def step(self, x: Any) -> _OpenLoopStep:
        t0 = self.clock()
        t = self._t
        u = np.asarray(self.plan.u[min(t, self.plan.u.shape[0] - 1)], float).copy()
        self._t += 1
        return _OpenLoopStep(u=u, t=t, latency=self.clock() - t0,
                             plan={"lam": self.plan.lam[t:]} if t < self.plan.lam.shape[0] else None)

    def idle(self) -> None:
        return None

    def close(self) -> None:
        return None


# ------------------------------------------------------------------------------------
# results
# ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """The closed-loop run's verdict for one controller.

    Attributes
    ----------
    system, controller, method, delta, budget : str, str, str, float, str
    samples, seed, confidence
        Episodes, their seed, the level of the interval.
    deadline : float or None
    violations : int
    rate, ci_low, ci_high : float
        Violation rate and its Clopper-Pearson interval.
    cost_mean, cost_std : float
        Realized cost Σ x'Qx + u'Ru over the episodes.
    open_loop_objective : float
        The cost of the paper's open-loop plan at Δ (the reference).
    latency : ndarray (samples, N)
        Seconds of every step.
    path : ndarray of str (samples, N)
        How every step's input was obtained (:data:`PATHS`).
    verified : ndarray of bool (samples, N)
    slack : ndarray (samples, N)
        L1 slack of the state rows each step used.
    deadline_miss : ndarray of bool (samples, N)
    lcp_unsolved : int
        Episodes with an unsolved LCP (counted as violations).
    per_inequality : ndarray (L,)
        Fraction of episodes failing each one-sided inequality.
    inequality_names : tuple of str
    trajectories : ndarray (samples, N + 1, nx)
    inputs : ndarray (samples, N, nu)
    elapsed : float
    info : dict
        Background statistics, the controller's settings, the solver versions.
    decided : ndarray of bool (samples, N), optional
        Steps at which a row left out of the MPC's re-plan as decided had its mean (fixed
        by the measured state) past its own tightened bound (:class:`~sdlcs.control.mpc.MPCStep`
        ``decided``); no slack, nothing the input could change.
    """

    system: str
    controller: str
    method: str
    delta: float
    budget: str
    samples: int
    seed: Any
    confidence: float
    deadline: float | None
    violations: int
    rate: float
    ci_low: float
    ci_high: float
    cost_mean: float
    cost_std: float
    open_loop_objective: float
    latency: np.ndarray
    path: np.ndarray
    verified: np.ndarray
    slack: np.ndarray
    deadline_miss: np.ndarray
    lcp_unsolved: int
    per_inequality: np.ndarray
    inequality_names: tuple[str, ...]
    trajectories: np.ndarray
    inputs: np.ndarray
    elapsed: float
    info: dict[str, Any] = field(default_factory=dict)
    decided: np.ndarray | None = None

    @property
    def path_counts(self) -> dict[str, int]:
        """Steps per path (every path of :data:`PATHS`, zeros included)."""
        return {p: int(np.sum(self.path == p)) for p in PATHS}

    def timing(self) -> dict[str, float]:
        """Latency statistics (seconds) over every step of every episode."""
        lat = self.latency.ravel()
        if not lat.size:
            return {"steps": 0}
        return {"steps": int(lat.size), "p50": float(np.median(lat)), "p90": float(np.quantile(lat, 0.9)),
                "p99": float(np.quantile(lat, 0.99)), "max": float(lat.max()), "mean": float(lat.mean())}

    def summary(self) -> dict[str, Any]:
        """Scalars for tables and JSON (times in seconds)."""
        tm = self.timing()
        return {"system": self.system, "controller": self.controller, "method": self.method, "delta": self.delta,
                "budget": self.budget, "episodes": self.samples, "samples": self.samples, "seed": self.seed,
                "confidence": self.confidence, "deadline": self.deadline, "violations": self.violations,
                "violation_rate": self.rate, "rate": self.rate, "ci_low": self.ci_low, "ci_high": self.ci_high,
                "cost_mean": self.cost_mean, "cost_std": self.cost_std,
                "open_loop_objective": self.open_loop_objective,
                "latency_p50": tm.get("p50", float("nan")), "latency_p90": tm.get("p90", float("nan")),
                "latency_p99": tm.get("p99", float("nan")), "latency_max": tm.get("max", float("nan")),
                "latency_mean": tm.get("mean", float("nan")), "steps": tm.get("steps", 0),
                "deadline_misses": int(self.deadline_miss.sum()),
                "slack_steps": int(np.sum(self.slack > 0)), "slack_max": float(self.slack.max(initial=0.0)),
                "decided_steps": int(np.sum(self.decided)) if self.decided is not None else 0,
                "unverified_steps": int(np.sum(~self.verified)), "lcp_unsolved": self.lcp_unsolved,
                "paths": self.path_counts, **{f"path_{k}": v for k, v in self.path_counts.items()},
                "elapsed": self.elapsed, "contact": self.info.get("contact"),
                **{k: v for k, v in self.info.items() if k.startswith(("background_", "cpu_", "steps_with", "skipped"))}}


# ------------------------------------------------------------------------------------
# the harness
# ------------------------------------------------------------------------------------
def _episodes(model: RolloutModel, seed: Any, S: int) -> list[EpisodeSample]:
    """The random numbers of episodes 0..S−1 (blocks of the Monte Carlo layout)."""
    out: list[EpisodeSample] = []
    for b in range(-(-S // BLOCK)):
        size = min(BLOCK, S - b * BLOCK)
        rnd = model.draw(seed, b, size)
        C, F, h = model.params(rnd["xi"])
        for i in range(size):
            w = matvec_lr(model.Lw, rnd["w"][:, i]) if model.Lw.shape[1] else np.zeros((model.N, model.system.nx))
            v = matvec_lr(model.Lv, rnd["v"][:, i]) if model.Lv.shape[1] else None
            out.append(EpisodeSample(index=b * BLOCK + i, C=None if C is None else C[i], F=None if F is None else F[i],
                                     h=h[i], w=w, v=v))
    return out


def closed_loop(system: SDLCS, task: Task, *, controller: str = "shrinking", delta: float | None = None,
                samples: int = 200, seed: int | np.random.SeedSequence = 0, method: str | None = None,
                budget: str = "allocated", horizon: int | None = None, deadline: float | None = None,
                background: str | None = "idle", background_settings: SolverSettings | None = None,
                solver: str | None = None, qp_solver: str | None = None, confidence: float = 0.95,
                open_loop: Plan | None = None, certified: Plan | None = None, certify_samples: int = 10_000,
                tune_samples: int = 2_000, neighbors: bool = True, jobs: int = 1, chunk: int | None = None,
                plant: Callable[[SDLCS], Plant] | None = None, keep: bool = True,
                progress: Callable[[int, int], None] | None = None, contact: str | None = None,
                keep_decided: bool = False, **options: Any) -> ClosedLoopResult:
    """Run ``samples`` closed-loop episodes of ``controller`` against the plant (module docstring).

    Parameters
    ----------
    system, task
    controller : str
        One of :data:`CONTROLLERS`.
    delta : float, optional
        Overrides ``task.delta``.
    samples : int
        Episodes.
    seed : int or SeedSequence
        The Monte Carlo seed of the parameters and noise.
    method : {"miqpcc", "deterministic"}, optional
        The MPC's model (default "miqpcc"; "deterministic" for ``controller="deterministic"``).
    budget : {"allocated", "full"}
    horizon : int, optional
        Receding horizon (default N).
    deadline : float, optional
        Seconds per step (default None: every try runs).
    background : {"idle", "process", None}
        Where the MPC's background MIQP runs (default "idle": between steps, deterministic).
    background_settings, solver, qp_solver, neighbors
        Passed to :class:`~sdlcs.control.mpc.MPC`.
    confidence : float
    open_loop : Plan, optional
        The paper's plan at Δ, if already solved.
    certified : Plan, optional
        The certified plan, if already made (``controller="certified"``).
    certify_samples, tune_samples : int
        Certification sample sizes when the certified plan is made here.
    jobs, chunk : int
        Worker processes and episodes per unit of work (results do not depend on them).
    plant : callable(system) -> Plant, optional
        The simulator (default :class:`LCSPlant`, the exact LCP).
    keep : bool
        Keep the trajectories and inputs (False: empty arrays, less memory).
    progress : callable(done, samples), optional
    contact : {"exact", "relaxed"}, optional
        The MPC's contact model (:class:`~sdlcs.control.mpc.MPC`; default
        :func:`~sdlcs.control.mpc.default_contact` of the controller's mode).
    keep_decided : bool
        Keep the decided rows in the MPC's re-plans (:class:`~sdlcs.control.mpc.MPC`).
    **options
        Options of the initial and background MIQPs' compiler.
    """
    if controller not in CONTROLLERS:
        raise TaskError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    if delta is not None:
        task = task.with_delta(delta)
    if budget not in BUDGET_RULES:
        raise TaskError(f"budget must be one of {BUDGET_RULES}, got {budget!r}")
    if contact is not None and contact not in CONTACTS:
        raise TaskError(f"contact must be one of {CONTACTS}, got {contact!r}")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise TaskError(f"samples must be a positive integer, got {samples!r}")
    if method is None:
        method = "deterministic" if controller == "deterministic" else "miqpcc"
    if controller in _MPC_CONTROLLERS and method not in ("miqpcc", "deterministic"):
        raise TaskError(f"the MPC re-plans 'miqpcc' or 'deterministic' (the models with an elastic form), "
                        f"got method={method!r}")
    if int(jobs) < 1 or (chunk is not None and int(chunk) < 1):
        raise TaskError("jobs and chunk must be at least 1")
    t_start = time.perf_counter()
    S = int(samples)
    if open_loop is None:
        open_loop = solve(system, task, solver=solver, **options)
    plan = open_loop
    if controller == "certified" and certified is None:
        from sdlcs.control.certify import certify

        certified = certify(system, task, samples=certify_samples, tune_samples=tune_samples, seed=seed,
                            solver=solver, initial=open_loop, jobs=int(jobs), **options).plan
    if controller == "certified":
        plan = certified
    model = RolloutModel.from_plan(open_loop, "exact")
    eps = _episodes(model, seed, S)
    if chunk is None:
        chunk = max(1, min(25, -(-S // (2 * int(jobs)))))
    cfg = {"controller": controller, "method": method, "budget": budget, "horizon": horizon, "deadline": deadline,
           "background": background, "background_settings": background_settings, "solver": solver,
           "qp_solver": qp_solver, "neighbors": neighbors, "options": dict(options), "plan": plan, "keep": keep,
           "contact": contact, "keep_decided": bool(keep_decided)}
    bounds = list(range(0, S, int(chunk))) + [S]
    factory = plant or LCSPlant
    units = [(system, task, cfg, factory, eps[i:j]) for i, j in zip(bounds[:-1], bounds[1:])]
    done = [0]

    def arrived(i: int, r: dict[str, Any]) -> None:
        done[0] += r["cost"].shape[0]
        if progress:
            progress(done[0], S)

    from sdlcs.evaluation.parallel import run_units

    parts = run_units(run_episodes, units, jobs=int(jobs), on_result=arrived)
    cat = lambda k: np.concatenate([r[k] for r in parts])  # noqa: E731
    bad, viol, cost = cat("bad"), cat("viol"), cat("cost")
    k = int(bad.sum())
    lo, hi = clopper_pearson(k, S, confidence)
    seed_rec: Any = seed.entropy if isinstance(seed, np.random.SeedSequence) else int(seed)
    bg = {"background_submitted": int(sum(r["bg_submitted"] for r in parts)),
          "background_results": int(sum(r["bg_results"] for r in parts)),
          "background_adopted": int(sum(r["bg_adopted"] for r in parts))}
    bsec = np.concatenate([np.asarray(r["bg_seconds"], float) for r in parts])
    bg.update(background_median=float(np.median(bsec)) if bsec.size else float("nan"),
              background_max=float(bsec.max()) if bsec.size else float("nan"))
    cpu_all, skipped = cat("cpu"), cat("skipped")
    bg.update(skipped_tries=int(skipped.sum()))
    info = {**bg, "cpu_p50": float(np.median(cpu_all)), "cpu_p99": float(np.quantile(cpu_all, 0.99)),
            "cpu_max": float(cpu_all.max()), "steps_with_skipped_tries": int(np.sum(skipped > 0)),
            "seed_spawn_key": list(seed.spawn_key) if isinstance(seed, np.random.SeedSequence) else [],
            "horizon": horizon or task.N, "background": background, "qp_solver": qp_solver or "default",
            "contact": (contact or default_contact(_mode(controller))) if controller in _MPC_CONTROLLERS else None,
            "keep_decided": bool(keep_decided) if controller in _MPC_CONTROLLERS else None,
            "plan_objective": float(plan.objective), "prepare_seconds": float(max(r["prepare"] for r in parts))}
    return ClosedLoopResult(system=system.name, controller=controller, method=method, delta=task.delta,
                            budget=budget, samples=S, seed=seed_rec, confidence=confidence, deadline=deadline,
                            violations=k, rate=k / S, ci_low=lo, ci_high=hi, cost_mean=float(cost.mean()),
                            cost_std=float(cost.std(ddof=1)) if S > 1 else 0.0,
                            open_loop_objective=float(open_loop.objective), latency=cat("latency"),
                            path=cat("path").astype(str), verified=cat("verified"), slack=cat("slack"),
                            deadline_miss=cat("miss"), lcp_unsolved=int(cat("unsolved").sum()),
                            per_inequality=viol.mean(axis=0), inequality_names=task.inequalities().names,
                            trajectories=cat("x"), inputs=cat("u"), elapsed=time.perf_counter() - t_start, info=info,
                            decided=cat("decided"))


def _mode(controller: str) -> str:
    """The MPC mode of a harness controller."""
    return "shrinking" if controller == "shrinking" else "receding"


def make_controller(system: SDLCS, task: Task, cfg: dict[str, Any]) -> Any:
    """The controller of a harness configuration (``cfg`` as built by :func:`closed_loop`)."""
    name = cfg["controller"]
    if name in ("open-loop", "certified"):
        return OpenLoopController(cfg["plan"])
    return MPC(system, task, mode=_mode(name), horizon=cfg["horizon"],
               deadline=cfg["deadline"], budget=cfg["budget"], method=cfg["method"], qp_solver=cfg["qp_solver"],
               neighbors=cfg["neighbors"], background=cfg["background"],
               background_settings=cfg["background_settings"], solver=cfg["solver"],
               contact=cfg.get("contact"), keep_decided=bool(cfg.get("keep_decided", False)),
               **cfg["options"])


def run_episodes(args: tuple) -> dict[str, Any]:
    """Run one unit of episodes (module-level, so worker processes can run it)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):    # one thread per controller (and its plant)
        return _run_episodes(*args)


def _run_episodes(system: SDLCS, task: Task, cfg: dict[str, Any], factory: Callable[[SDLCS], Plant],
                  eps: list[EpisodeSample]) -> dict[str, Any]:
    N, nx, nu = task.N, system.nx, system.nu
    S = len(eps)
    ctrl = make_controller(system, task, cfg)
    t0 = time.perf_counter()
    if hasattr(ctrl, "prepare"):
        ctrl.prepare()
    prep = time.perf_counter() - t0
    plant = factory(system)
    keep = cfg["keep"]
    X = np.full((S, N + 1, nx), np.nan)
    U = np.zeros((S, N, nu))
    lat = np.zeros((S, N))
    cpu = np.zeros((S, N))
    skip = np.zeros((S, N), np.int64)
    miss = np.zeros((S, N), bool)
    ver = np.zeros((S, N), bool)
    slk = np.zeros((S, N))
    dec = np.zeros((S, N), bool)
    path = np.empty((S, N), dtype=object)
    unsolved = np.zeros(S, bool)
    ineq = task.inequalities()
    try:
        for e, sm in enumerate(eps):
            x = plant.reset(task.x0, sm)
            ctrl.reset(x)
            X[e, 0] = x
            for t in range(N):
                if unsolved[e]:       # a diverged episode has no state to answer; it is already a violation
                    path[e, t:] = "shifted"
                    break
                c0 = time.process_time()
                r = ctrl.step(x)
                cpu[e, t] = time.process_time() - c0
                lat[e, t], miss[e, t], ver[e, t], slk[e, t], path[e, t] = (r.latency, r.deadline_miss, r.verified,
                                                                         r.slack, r.path)
                skip[e, t] = getattr(r, "skipped", 0)
                dec[e, t] = bool(getattr(r, "decided", None))
                U[e, t] = r.u
                ctrl.idle()
                lam = None if r.plan is None else np.asarray(r.plan["lam"])
                prefer = None
                if lam is not None and lam.shape[0]:
                    prefer = lam[0] > 1e-9 * max(1.0, float(np.abs(lam[0]).max()))
                x, ok = plant.step(x, r.u, prefer)
                X[e, t + 1] = x
                if not ok or not np.all(np.isfinite(x)):
                    unsolved[e] = True
        stats = getattr(ctrl, "stats", {})
    finally:
        ctrl.close()
    with np.errstate(invalid="ignore"):
        vals = np.einsum("slj,lj->sl", X[:, ineq.k, :], ineq.a)
        viol = vals > ineq.b + _VIOL_TOL * np.maximum(1.0, np.abs(ineq.b))
    viol |= ~np.isfinite(vals)
    bad = viol.any(axis=1) | unsolved
    Xc = np.nan_to_num(X[:, :N])
    cost = np.einsum("ski,ij,skj->s", Xc, task.Q, Xc) + np.einsum("ski,ij,skj->s", U, task.R, U)
    adopted = int(np.sum(path == "background"))
    return {"x": X if keep else np.zeros((S, 0, nx)), "u": U if keep else np.zeros((S, 0, nu)), "latency": lat,
            "cpu": cpu, "skipped": skip,
            "miss": miss, "verified": ver, "slack": slk, "decided": dec, "path": path, "unsolved": unsolved,
            "viol": viol, "bad": bad,
            "cost": cost, "bg_submitted": stats.get("background_submitted", 0),
            "bg_results": stats.get("background_results", 0), "bg_adopted": adopted,
            "bg_seconds": list(stats.get("background_seconds", [])), "prepare": prep}
