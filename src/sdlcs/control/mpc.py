"""Chance-constrained contact-implicit MPC that answers within its deadline.

``ctrl = MPC(system, task, horizon=H, delta=Δ, deadline=seconds)``, ``ctrl.reset(x0)``,
then ``result = ctrl.step(x_t)`` at every control tick.  The controller is *anytime*: at
every moment of a step it holds an answer, and each further piece of work runs only while
the clock says it fits before the deadline.

The re-plan at step t
---------------------
The window task (:func:`~sdlcs.model.transforms.receding_task` in mode ``"receding"``,
:func:`~sdlcs.model.transforms.subtask` in mode ``"shrinking"``) is the MIQPCC of eq. (14)
from the measured state with Σ_0 = 0, of the task itself or of its exact-contact model
(``contact``, :func:`contact_task`; below).  Its model does not depend on the state except
through x̄_0, so it is compiled once per window (in :meth:`MPC.reset`, offline) in its
elastic form (:mod:`sdlcs.formulations.elastic`) and condensed
(:class:`~sdlcs.solvers.condensed.CondensedQP`: binaries fixed, states eliminated, one QP
backend workspace kept per window).  ``step`` then tries, in order, and only while the
remaining time exceeds the recent worst time of one such try:

1. **background modes** — if the background MIQP (below) has finished since the last step,
   its mode sequence, shifted to the current step, with the fixed-mode QP from x_t;
2. **shifted modes** — the previous plan's modes shifted by one step (the last one
   repeated in receding mode), with the fixed-mode QP from x_t (path ``"qp"``);
3. **mode neighbours** — if neither gave a verified plan: the sequences that move one mode
   switch by one step (:func:`~sdlcs.solvers.modesearch.mode_neighbors`), the cheapest
   verified one (path ``"qp-neighbor"``);
4. **elastic** — if no mode sequence tried gives a plan that meets the tightened state
   rows, the same QPs with the L1 slacks of the elastic problem released: the input that
   violates least, with the slack reported (path ``"elastic"``);
5. **shifted plan** — if nothing verified fits in the time, the previous plan's next input
   (path ``"shifted"``, flagged ``verified=False``).

Every plan returned as verified passed :func:`sdlcs.verify.verify_point` from the measured
state (an elastic one with the bounds its slack loosened).  When the step needed more than
the shifted modes (paths 3-5), a **background MIQP** is requested: the full MIQPCC from x_t
(SCIP, the strengthened default formulation; its elastic form if it is infeasible) under
its own limits.  ``step`` never waits for it.  Its mode sequence is adopted at a later step
(1. above).  Where it runs (``background``):

- ``"process"``: a worker process (real concurrency; PySCIPOpt holds the GIL while SCIP
  runs, so a thread would stall ``step``; see ``docs/mpc.md``);
- ``"idle"``: in this process, when the caller calls :meth:`MPC.idle` between steps (the
  closed-loop harness does, after every step: the time between two control ticks).  With a
  node limit instead of a time limit this is deterministic, which makes simulations
  reproducible for any number of workers;
- ``None``: never.

Time
----
The controller runs on one thread (BLAS is held to one thread inside ``prepare``,
``reset`` and ``step``).  ``deadline`` is the time of one step.  The clock (``clock``, default
:func:`time.perf_counter`; injectable for tests) is read at the start of ``step``; a try
starts only if ``now + estimate <= start + (1 − reserve) · deadline``, where the estimate is
the largest duration of the last 16 tries (the first try of a step needs only time left) (QP build of the right-hand sides,
backend solve, reconstruction and verification together).  Each QP also gets the remaining
time as the backend's own time limit.  The step's ``latency`` is measured around all of it
(the Python around the solves included); ``deadline_miss`` is ``latency > deadline``.

Contact in the re-plans
-----------------------
``contact="exact"`` (the default of mode "shrinking", :func:`default_contact`): the windows
are compiled from :func:`contact_task`, the task with ψ = 0 and ε = min(ε, 10⁻⁶): in
contact mode the planned gap is 0 at the mean (to within 10⁻⁶), so the planned force is the
one the exact LCP produces from the planned state.  The state chance rows (14e) keep their
margins (eq. 13, Σ_0 = 0 from the measured state), with the risk the pairs no longer spend
added to theirs.
The chance complementarity of eqs. (10)-(12) is what makes an *open-loop* plan's forces
robust to the gap's spread, at the price of phantom forces: a plan in contact mode may keep
a gap of up to ε and still count on its force, which the exact contact does not give
(docs/beyond.md).  In closed loop the plant enforces complementarity itself at every step,
and the re-plan from the measured state sees the force it actually got; planning the
phantom force instead makes every step pay its actuator for a force that did not come
(docs/mpc.md measures it).  ``contact="relaxed"`` (the default of mode "receding") keeps the
task's own complementarity rows.  The exact windows keep the task's λ_u and M: a measured
state that commits the next force above λ_u, or a free gap above M, leaves them without a
plan, and the step falls back to the shifted input (flagged).

Decided rows
------------
A state row whose value at the window's next steps depends on the measured state and the
noise alone (a position row of a system whose inputs and forces act on accelerations, at
the next step: :func:`~sdlcs.model.transforms.locked_steps`) is *decided*: nothing the
re-plan chooses moves it.  Its chance constraint was imposed, with every step's noise in
its margin, by the last re-plan whose inputs reached it, and the re-plans in between cannot
change its probability.  So the windows of steps t >= 1 leave these rows out
(:func:`~sdlcs.model.transforms.decided_rows`; a receding window keeps a row that the
re-plan reaching it does not see, and its terminal-set rows, which are a cost); the
optimum of a window's QP is the same with them, since their slack would not depend on it.
Kept in, a decided row whose mean lies past its own one-step margin made the fixed-mode QP
infeasible, sent the step through the mode neighbours to the elastic QP, asked for a
background MIQP, and was counted as slack, although no input could change it
(``docs/mpc.md`` measures it: on the soft-landing file this was every slack step).  Such a
row is reported instead (``MPCStep.decided``: its name, step and how far its mean lies past
its bound; the harness's ``decided_steps``).

Risk in closed loop
-------------------
``budget="allocated"`` (default): every state row and complementarity pair keeps the risk
the open-loop Boole split gave it (with ``contact="exact"`` the pairs spend none, ψ = 0, and
:func:`contact_task` gives their part to the state rows).  Under the SDLCS model's Gaussian
assumptions the closed loop then violates with probability at most Σ of those risks <= Δ
*if no step used slack*: the event "row l fails at step k" needs the re-plan at step
k − 1 − ℓ_l, the last one whose inputs reach the row (ℓ_l = 0 unless the row is decided,
above), to fail ℓ_l + 1 steps ahead; that plan bounds its conditional probability by r_l
(Σ from the measured state), and Boole's inequality adds these up over k (the
complementarity pairs likewise).
The exact LCP replaces the ε-relaxed contact, so this bound is a model statement that
``benchmarks/mpc.py`` measures.  ``budget="full"`` re-spends Δ at every re-plan: no
guarantee (the first-step risks add up to about N Δ).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from sdlcs.api import compile as compile_
from sdlcs.api import default_solver, solve_compiled
from sdlcs.errors import InfeasibleTaskError, NoPlanError, ShapeError, TaskError, VerificationError
from sdlcs.formulations.elastic import ELASTIC_BASES, SLACK_TOL, explain
from sdlcs.formulations.miqpcc import x0_free_options
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.transforms import BUDGET_RULES, TERMINAL_SET, decided_rows, receding_task, subtask
from sdlcs.solvers.base import SolverSettings
from sdlcs.solvers.condensed import CondensedQP
from sdlcs.solvers.modesearch import mode_neighbors
from sdlcs.verify import PointVerifier

__all__ = ["MPC", "MPCStep", "MODES", "PATHS", "BACKGROUND", "CONTACTS", "EXACT_EPS", "contact_task",
           "default_contact", "window_task", "background_solve"]

log = logging.getLogger(__name__)

#: Controller modes.
MODES = ("receding", "shrinking")
#: How a step's input was obtained (see the module docstring).
PATHS = ("background", "qp", "qp-neighbor", "elastic", "shifted")
#: Where the background MIQP runs.
BACKGROUND = ("process", "idle", None)
#: Contact models of the re-plans (module docstring, "Contact in the re-plans").
CONTACTS = ("exact", "relaxed")
#: The ε of the exact-contact windows (at most the task's own): the gap of a contact in
#: contact mode lies in [0, ε] at the mean, so the planned force is the exact LCP's to
#: within ε/F_ii.
EXACT_EPS = 1e-6

_HISTORY = 16


#: The risk share left to each complementarity pair of an exact-contact window (ψ = 0 makes
#: it unused; it must be positive).
_NO_PAIR_RISK = 1e-12


def contact_task(system: SDLCS, task: Task, contact: str) -> Task:
    """The task the re-plans are compiled from: the task itself (``"relaxed"``) or its exact-contact model.

    ``"exact"``: ψ = 0 (``psi_model="none"``) and ε = min(ε, :data:`EXACT_EPS`), so the
    complementarity rows (14h)-(14i) hold at the mean with no margin, and the state chance
    rows (14e) keep their margins from eq. (13).  The pairs then spend no risk (the plant
    keeps complementarity itself), so Boole's split, eq. (7), gives their part of the budget
    to the state rows: every state row's share is scaled by the same factor, so that the
    state rows alone add up to the task's total risk (Δ_1 = 0, Δ_2 = Δ for the default split).
    """
    if contact not in CONTACTS:
        raise TaskError(f"contact must be one of {CONTACTS}, got {contact!r}")
    if contact == "relaxed":
        return task
    out = task.replace(eps=min(float(task.eps), EXACT_EPS), psi_model="none")
    state = float(task.inequalities().share.sum())
    if state <= 0.0:
        return out
    f = task.total_risk(system) / state
    cons = [replace(c, share=min(float(c.share) * f, 1.0)) for c in task.constraints]
    return out.replace(constraints=cons, comp_share=_NO_PAIR_RISK)


def default_contact(mode: str) -> str:
    """The default contact model of a controller mode, chosen by measurement (docs/mpc.md).

    ``"exact"`` for ``"shrinking"``: its closed loop costs less than with the relaxed contact
    on the cartpole, the box and the dual manipulators, and on the soft-landing file it costs
    0.1 % more but stops violating in every episode.  ``"relaxed"`` for ``"receding"``: with
    exact contact its terminal set past N costs more on the cartpole and the file, and on the
    dual manipulators its episodes take six to seven times as long (its background MIQPs).
    """
    return "exact" if mode == "shrinking" else "relaxed"


def window_task(system: SDLCS, task: Task, mode: str, t: int, x: np.ndarray, horizon: int, budget: str,
                terminal_set: bool = True, decided: bool = False) -> Task:
    """The re-plan's task at step ``t`` from ``x`` (receding or shrinking window).

    ``terminal_set=False`` leaves out a receding window's terminal-set rows past the task's
    horizon (the background MIQP solves the hard rows alone; the QPs add the terminal cost).
    ``decided=True`` keeps the rows the re-plan's inputs cannot move
    (:func:`~sdlcs.model.transforms.decided_rows`); by default they are left out (module
    docstring, "Decided rows").
    """
    if mode == "receding":
        tk = receding_task(system, task, t, x, horizon, budget, terminal_set=terminal_set)
    else:
        tk = subtask(system, task, t, x, budget)
    return tk if decided else _without(tk, _decided(system, tk, mode, t, horizon))


def _decided(system: SDLCS, window: Task, mode: str, t: int, horizon: int) -> np.ndarray:
    """The decided rows of a window (:func:`~sdlcs.model.transforms.decided_rows`; receding: a fixed length)."""
    return decided_rows(system, window, t, horizon if mode == "receding" else None)


def _without(task: Task, drop: np.ndarray) -> Task:
    """``task`` (one chance constraint per one-sided row, as a window's) without the rows ``drop``."""
    if not np.any(drop):
        return task
    if len(task.constraints) != drop.size:      # pragma: no cover - the windows are built one row each
        raise TaskError("internal: a window task must hold one chance constraint per one-sided row")
    return task.replace(constraints=tuple(c for c, d in zip(task.constraints, drop) if not d))


def background_solve(spec: dict[str, Any], t: int, x: np.ndarray) -> dict[str, Any]:
    """The full MIQP of the window at step ``t`` from ``x`` (its elastic form if infeasible).

    Module-level, so a worker process can run it.  ``spec`` holds the system, task, mode,
    horizon, budget, method, options, solver and settings of the controller, and
    ``keep_decided`` (default False).

    Returns
    -------
    dict with ``t``, ``z`` (modes of the window, or None), ``objective``, ``status``,
    ``elastic`` (bool), ``seconds``, ``nodes``.
    """
    t0 = time.perf_counter()
    system, method = spec["system"], spec["method"]
    tk = window_task(system, spec["task"], spec["mode"], t, x, spec["horizon"], spec["budget"], terminal_set=False,
                     decided=spec.get("keep_decided", False))
    out: dict[str, Any] = {"t": int(t), "z": None, "objective": float("nan"), "status": "none", "elastic": False,
                           "nodes": 0}
    try:
        plan = solve_compiled(compile_(system, tk, method, **spec["options"]), spec["solver"], spec["settings"])
        out.update(z=np.round(plan.z), objective=float(plan.objective), status=plan.status, nodes=int(plan.nodes))
    except (NoPlanError, VerificationError, InfeasibleTaskError) as exc:
        log.debug("background MIQP at t=%d: %s; trying the elastic form", t, exc)
        try:
            c = compile_(system, tk, "elastic", base=method, penalty=spec["penalty"])
            plan = solve_compiled(c, spec["solver"], spec["settings"])
            out.update(z=np.round(plan.z), objective=float(plan.objective), status=plan.status, elastic=True,
                       nodes=int(plan.nodes))
        except (NoPlanError, VerificationError, InfeasibleTaskError) as exc2:
            out["status"] = f"no plan: {exc2}"
    out["seconds"] = time.perf_counter() - t0
    return out


# ------------------------------------------------------------------------------------
# results
# ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MPCStep:
    """The answer of one :meth:`MPC.step`.

    Attributes
    ----------
    u : ndarray (nu,)
        The input to apply now.
    t : int
        The step.
    path : str
        How it was obtained (:data:`PATHS`).
    latency : float
        Seconds from the start of ``step`` to its return (everything it did).
    deadline_miss : bool
        ``latency > deadline``.
    verified : bool
        The plan behind ``u`` was verified from the measured state (False only for path
        "shifted": the previous plan's next input, verified from the previous state).
    slack : float
        Total L1 slack of the state rows (0 unless path "elastic").
    relaxed : list of Relaxation
        The rows that needed slack, with absolute steps (t + window step).
    decided : list of (str, float)
        The rows left out of the re-plan as decided (module docstring, "Decided rows") whose
        mean, which the measured state fixes, lies past their own tightened bound: name with
        the absolute step, and by how much.  Nothing the input could change; an earlier
        re-plan's margin holds their risk.
    plan : dict or None
        The window plan from x_t: ``x``, ``u``, ``lam``, ``z`` (window steps 0..H).
    objective : float
        Its cost (without the slack penalty); NaN for "shifted".
    qps : int
        Fixed-mode QPs solved in this step.
    background : str
        "adopted" (the background modes won), "submitted" (a background MIQP was asked
        for), "" otherwise.
    phases : dict of str to float
        Seconds spent per try (for the latency breakdown).
    skipped : int
        Tries left out because they did not fit before the deadline (0 without a deadline).
    """

    u: np.ndarray
    t: int
    path: str
    latency: float
    deadline_miss: bool
    verified: bool
    slack: float
    relaxed: list[Any]
    plan: dict[str, np.ndarray] | None
    objective: float
    qps: int
    background: str = ""
    phases: dict[str, float] = field(default_factory=dict)
    skipped: int = 0
    decided: list[tuple[str, float]] = field(default_factory=list)


@dataclass
class _Stage:
    """A compiled window: the elastic model and its condensed QP (built once)."""

    key: int
    task: Task
    compiled: Any
    qp: CondensedQP             # slacks held at 0 except the terminal set's
    qp_elastic: CondensedQP     # every slack free
    H: int
    soft: np.ndarray            # per row: a terminal-set row (its slack is a terminal cost, always free)
    verifier: PointVerifier
    norm: np.ndarray            # ||a_l|| of the state rows (the slack's unit)
    groups: np.ndarray          # the slack column of each row
    soft_columns: np.ndarray    # per slack column: the terminal set's (free in ``qp``)
    decided: tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]] | None = None
    # the decided rows left out: a (n, nx), window step (n,), tightened bound (n,), names without the step


@dataclass
class _Current:
    """The plan the controller follows: its window starts at step ``t``."""

    t: int
    x: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    z: np.ndarray


def _shift(z: np.ndarray, by: int, length: int) -> np.ndarray:
    """Modes ``z`` (H, nc) moved ``by`` steps forward, cut or padded (last row repeated) to ``length``."""
    z = np.round(np.asarray(z, float))
    rest = z[min(by, z.shape[0] - 1):] if z.shape[0] else z
    if rest.shape[0] >= length:
        return rest[:length].copy()
    pad = np.repeat(rest[-1:], length - rest.shape[0], axis=0)
    return np.concatenate([rest, pad], axis=0)


# ------------------------------------------------------------------------------------
# background
# ------------------------------------------------------------------------------------
class _IdleBackground:
    """The background MIQP run by :meth:`MPC.idle` in this process (deterministic)."""

    def __init__(self, spec: dict[str, Any]) -> None:
        self.spec = spec
        self.pending: tuple[int, np.ndarray] | None = None
        self.done: dict[str, Any] | None = None

    @property
    def busy(self) -> bool:
        return self.pending is not None

    def submit(self, t: int, x: np.ndarray) -> bool:
        if self.pending is not None:
            return False
        self.pending = (int(t), np.array(x, float))
        return True

    def work(self) -> dict[str, Any] | None:
        if self.pending is None:
            return None
        t, x = self.pending
        self.pending = None
        self.done = background_solve(self.spec, t, x)
        return self.done

    def poll(self) -> dict[str, Any] | None:
        r, self.done = self.done, None
        return r

    def close(self) -> None:
        self.pending = self.done = None


def _worker(conn: Any, spec: dict[str, Any]) -> None:  # pragma: no cover - runs in the child
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        t, x = msg
        try:
            conn.send(background_solve(spec, t, x))
        except Exception as exc:  # a failed background solve must not kill the controller
            conn.send({"t": t, "z": None, "status": f"error: {type(exc).__name__}: {exc}", "seconds": 0.0,
                       "elastic": False, "objective": float("nan"), "nodes": 0})


class _ProcessBackground:
    """The background MIQP in one worker process; ``poll`` never blocks."""

    def __init__(self, spec: dict[str, Any]) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, spec), daemon=True, name="sdlcs-mpc-background")
        self.proc.start()
        child.close()
        self.busy = False
        self.ready: dict[str, Any] | None = None

    def submit(self, t: int, x: np.ndarray) -> bool:
        if self.busy:
            return False
        self.conn.send((int(t), np.array(x, float)))
        self.busy = True
        return True

    def work(self) -> None:
        return None

    def poll(self) -> dict[str, Any] | None:
        if self.ready is not None:
            r, self.ready = self.ready, None
            return r
        if self.busy and self.conn.poll(0):
            self.busy = False
            return self.conn.recv()
        return None

    def wait(self, timeout: float | None = None) -> dict[str, Any] | None:
        """Block until the running job ends and keep its result for the next poll.

        For tests and shutdown only; ``step`` never calls it.
        """
        if self.busy and self.conn.poll(timeout):
            self.busy = False
            self.ready = self.conn.recv()
        return self.ready

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(timeout=2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=2.0)
        self.conn.close()


# ------------------------------------------------------------------------------------
# the controller
# ------------------------------------------------------------------------------------
class MPC:
    """Chance-constrained contact-implicit MPC with a deadline (module docstring).

    Parameters
    ----------
    system : SDLCS
    task : Task
        The episode: its N steps, costs, limits and chance constraints.
    horizon : int, optional
        H of the receding window (default ``task.N``); ignored in shrinking mode.
    delta : float, optional
        Overrides ``task.delta``.
    deadline : float, optional
        Seconds per step (default None: no deadline, every try runs).
    mode : {"receding", "shrinking"}
    budget : {"allocated", "full"}
        Remaining-budget rule (module docstring).
    method : {"miqpcc", "deterministic"}
        The re-planned model: eq. (14), or its deterministic twin (margins 0: the
        deterministic MPC baseline).
    qp_solver : str, optional
        Backend of the fixed-mode QPs (default
        :data:`~sdlcs.solvers.condensed.DEFAULT_QP_BACKEND`, chosen by measurement).
    neighbors : bool
        Try the mode neighbours when the shifted modes fail.
    background : {"process", "idle", None}
        Where the background MIQP runs (module docstring).
    background_settings : SolverSettings, optional
        Limits of the background MIQP (default: 1 s time limit with ``"process"``; with
        ``"idle"`` a 1000-node limit, deterministic, and a 10 s time limit as a safety net:
        a solve that reaches it depends on the machine's speed).
    initial_settings : SolverSettings, optional
        Limits of the MIQP solved by :meth:`reset` (default 60 s, gap 1e-6).
    solver : str, optional
        MIQP backend (default SCIP).
    penalty : float, optional
        Exact-penalty weight of the elastic problem (default
        :data:`sdlcs.formulations.elastic.PENALTY`).
    reserve : float
        Fraction of the deadline kept free for the return path (default 0.2).
    clock : callable, optional
        Returns seconds (default :func:`time.perf_counter`).
    contact : {"exact", "relaxed"}, optional
        Contact model of the re-plans (module docstring): ``"exact"`` plans the forces the exact
        LCP gives at the mean (:func:`contact_task`); ``"relaxed"`` plans with the task's
        ε-relaxed chance complementarity, eqs. (10)-(12), as the open-loop plan does.  Default
        (:func:`default_contact`): "exact" in mode "shrinking", "relaxed" in mode "receding".
    keep_decided : bool
        Keep the decided rows in the re-plans (module docstring, "Decided rows"; default
        False: they are left out and reported in ``MPCStep.decided``).  True keeps them, as
        the controller did before: a decided row past its bound then sends the step to the
        elastic QP (whose input may come from other modes) and counts as slack.
    **options
        Options of the background and initial MIQPs' compiler.
    """

    def __init__(self, system: SDLCS, task: Task, *, horizon: int | None = None, delta: float | None = None,
                 deadline: float | None = None, mode: str = "receding", budget: str = "allocated",
                 method: str = "miqpcc", qp_solver: str | None = None, neighbors: bool = True,
                 background: str | None = "process", background_settings: SolverSettings | None = None,
                 initial_settings: SolverSettings | None = None, solver: str | None = None,
                 penalty: float | None = None, reserve: float = 0.2, clock: Callable[[], float] | None = None,
                 contact: str | None = None, keep_decided: bool = False, **options: Any) -> None:
        if mode not in MODES:
            raise TaskError(f"mode must be one of {MODES}, got {mode!r}")
        if budget not in BUDGET_RULES:
            raise TaskError(f"budget must be one of {BUDGET_RULES}, got {budget!r}")
        if method not in ELASTIC_BASES:
            raise TaskError(f"method must be one of {ELASTIC_BASES} (the models with an elastic form), got {method!r}")
        if background not in BACKGROUND:
            raise TaskError(f"background must be one of {BACKGROUND}, got {background!r}")
        if contact is None:
            contact = default_contact(mode)
        if deadline is not None and (isinstance(deadline, bool) or not np.isfinite(deadline) or deadline <= 0):
            raise TaskError(f"deadline must be a positive number of seconds or None, got {deadline!r}")
        if not 0 <= reserve < 1:
            raise TaskError(f"reserve must be in [0, 1), got {reserve!r}")
        if delta is not None:
            task = task.with_delta(delta)
        task.check_against(system)
        H = task.N if horizon is None else horizon
        if isinstance(H, bool) or not isinstance(H, (int, np.integer)) or H < 1:
            raise TaskError(f"horizon must be a positive integer, got {horizon!r}")
        self.system, self.task = system, task
        self.model_task = contact_task(system, task, contact)     # refuses an unknown contact model
        self.contact = contact
        self.keep_decided = bool(keep_decided)
        self.mode, self.budget, self.method = mode, budget, method
        self.horizon = int(H) if mode == "receding" else task.N
        self.deadline = None if deadline is None else float(deadline)
        self.qp_solver = qp_solver
        self.neighbors = bool(neighbors)
        self.reserve = float(reserve)
        self.clock = clock or time.perf_counter
        self.solver = solver or default_solver("miqp")
        self.penalty = penalty
        self.options = dict(options)
        self.initial_settings = initial_settings or SolverSettings(time_limit=60.0)
        if background_settings is None:
            background_settings = (SolverSettings(time_limit=1.0, mip_gap=1e-4) if background == "process" else
                                   SolverSettings(time_limit=10.0, mip_gap=1e-4, options={"limits/nodes": 1000}))
        self.background_mode = background
        self.background_settings = background_settings
        self._spec = {"system": system, "task": self.model_task, "mode": mode, "horizon": self.horizon,
                      "budget": budget, "method": method, "options": dict(options), "solver": self.solver,
                      "settings": background_settings, "penalty": penalty, "keep_decided": self.keep_decided}
        self._stages: dict[int, _Stage] = {}
        self._initial: dict[bytes, Any] = {}
        self._bg: Any = None
        self._cur: _Current | None = None
        self._t = 0
        self._est: deque[float] = deque(maxlen=_HISTORY)
        self._threads = _one_thread()
        self.stats = {"background_submitted": 0, "background_results": 0, "background_seconds": []}

    # -------------------------------------------------------------------- windows
    def _key(self, t: int) -> int:
        if self.mode == "shrinking":
            if t >= self.task.N:
                raise TaskError(f"shrinking mode: the episode has {self.task.N} steps; step {t} is past its end")
            return t
        return min(t, self.task.N)

    def _stage(self, t: int) -> _Stage:
        key = self._key(t)
        st = self._stages.get(key)
        if st is None:
            full = window_task(self.system, self.model_task, self.mode, key, self.task.x0, self.horizon, self.budget,
                               decided=True)
            dec = (np.zeros(len(full.inequalities()), bool) if self.keep_decided else
                   _decided(self.system, full, self.mode, key, self.horizon))
            tk = _without(full, dec)
            names = tk.inequalities().names
            soft = np.array([TERMINAL_SET in nm for nm in names], bool)
            # the copies of one terminal row past N share one slack (the worst violation is priced)
            label: dict[str, int] = {}
            groups = np.empty(len(names), int)
            for l, nm in enumerate(names):
                key_ = nm.rsplit(" @k=", 1)[0] if soft[l] else f"row {l}"
                groups[l] = label.setdefault(key_, len(label))
            c = compile_(self.system, tk, "elastic", base=self.method, penalty=self.penalty, groups=groups,
                         **x0_free_options())
            col_soft = np.zeros(len(label), bool)
            col_soft[groups[soft]] = True
            rho = {"slack": self._penalty()}
            st = _Stage(key, tk, c, CondensedQP(c.problem, self.qp_solver, fixed={"slack": ~col_soft}, diag=rho),
                        CondensedQP(c.problem, self.qp_solver, diag=rho), tk.N, soft,
                        PointVerifier(self.system, tk, c.margins), c.finish.norm, groups, col_soft,
                        self._decided_rows(full, dec))
            self._stages[key] = st
        return st

    def _decided_rows(self, full: Task, dec: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                   tuple[str, ...]] | None:
        """The decided rows of a window, with the bounds its own margins would give them (for the report)."""
        if not np.any(dec):
            return None
        from sdlcs.formulations.common import prepare

        ineq = full.inequalities()
        tight = prepare(self.system, full, stochastic=self.method == "miqpcc").tightening
        names = tuple(nm.rsplit(" @k=", 1)[0] for nm in np.asarray(ineq.names)[dec])
        return ineq.a[dec], ineq.k[dec].astype(int), (ineq.b - tight)[dec], names

    def prepare(self) -> float:
        """Compile and condense every window of the episode now (offline); returns seconds."""
        with self._threads():
            return self._prepare()

    def _prepare(self) -> float:
        t0 = time.perf_counter()
        last = self.task.N - 1 if self.mode == "shrinking" else self.task.N
        for t in range(last + 1):
            self._stage(t)
        return time.perf_counter() - t0

    # -------------------------------------------------------------------- episode
    def reset(self, x0: np.ndarray | None = None) -> None:
        """Start an episode at ``x0`` (default ``task.x0``): compile the windows, solve the first plan.

        The first plan is the full MIQP of the first window (SCIP, ``initial_settings``; its
        elastic form if it is infeasible), cached per x0.  Offline: no deadline applies.

        Raises
        ------
        NoPlanError
            If not even the elastic problem has a plan from ``x0`` (the complementarity
            rows, which stay hard, cannot be met).
        """
        with self._threads():
            self._reset(x0)

    def _reset(self, x0: np.ndarray | None) -> None:
        x0 = self.task.x0 if x0 is None else self._state(x0)
        self._prepare()
        key = np.asarray(x0, float).tobytes()
        init = self._initial.get(key)
        if init is None:
            tk = window_task(self.system, self.model_task, self.mode, 0, x0, self.horizon, self.budget,
                             terminal_set=False)
            try:
                plan = solve_compiled(compile_(self.system, tk, self.method, **self.options), self.solver,
                                      self.initial_settings)
            except (NoPlanError, VerificationError):
                c = compile_(self.system, tk, "elastic", base=self.method, penalty=self.penalty)
                plan = solve_compiled(c, self.solver, self.initial_settings)
            init = _Current(0, plan.x.copy(), plan.u.copy(), plan.lam.copy(), np.round(plan.z))
            self._initial[key] = init
        self._cur = _Current(init.t, init.x, init.u, init.lam, init.z)
        self._t = 0
        if self._bg is None and self.background_mode is not None:
            self._bg = (_ProcessBackground(self._spec) if self.background_mode == "process"
                        else _IdleBackground(self._spec))
        elif self._bg is not None:
            if self.background_mode == "process":
                self._bg.wait(None)       # a job of the last episode: finish it, drop its result
                self._bg.ready = None
            else:
                self._bg.close()
        # Fresh QP workspaces and timing history: an episode does not depend on the ones before
        # it (warm starts stay within the episode), so a simulation gives the same numbers for
        # any split of its episodes.  The warm-up solves set the first time estimates, and
        # leave each window's QP with the working set of the first plan at that window's
        # step (its state and its shifted modes): where the closed loop follows the plan, the
        # step's QP starts next to its optimum (about half the iterations of a start from x0).
        self._est.clear()
        last = init.x.shape[0] - 1
        for key, st in self._stages.items():
            xk = np.asarray(init.x[min(key, last)], float)
            for q in (st.qp, st.qp_elastic):
                q.reset_backend()
                r = q.solve(xk, _shift(init.z, key, st.H))
                self._est.append(r.seconds)

    @property
    def t(self) -> int:
        """The step the next :meth:`step` answers."""
        return self._t

    def _state(self, x: Any) -> np.ndarray:
        xa = np.asarray(x, dtype=float)
        if xa.shape != (self.system.nx,):
            raise ShapeError(f"MPC: the state must have shape ({self.system.nx},), got {xa.shape}")
        if not np.all(np.isfinite(xa)):
            raise TaskError("MPC: the measured state has a non-finite entry")
        return xa

    def idle(self) -> dict[str, Any] | None:
        """Do the background work that is due (background="idle"); call between steps.

        Returns the background result it produced, or None.
        """
        if self._bg is None:
            return None
        r = self._bg.work()
        if r is not None:
            self.stats["background_seconds"].append(float(r.get("seconds", 0.0)))
        return r

    def close(self) -> None:
        """Stop the background worker (if any)."""
        if self._bg is not None:
            self._bg.close()
            self._bg = None

    def __enter__(self) -> "MPC":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    # -------------------------------------------------------------------- one step
    def step(self, x: Any) -> MPCStep:
        """The input for the measured state ``x`` at step :attr:`t` (module docstring).

        Raises
        ------
        TaskError
            Before :meth:`reset`, past the end of a shrinking episode, or a non-finite state.
        ShapeError
            A state of the wrong shape.
        """
        start = self.clock()
        with self._threads():
            return self._step(x, start)

    def _step(self, x: Any, start: float) -> MPCStep:
        clock = self.clock
        if self._cur is None:
            raise TaskError("MPC: call reset(x0) before step(x)")
        xs = self._state(x)
        t = self._t
        stage = self._stage(t)
        end = start + (1.0 - self.reserve) * self.deadline if self.deadline is not None else np.inf
        cur = self._cur
        phases: dict[str, float] = {}
        qps = 0
        best: tuple[float, str, dict[str, np.ndarray], float, Any] | None = None
        bg_note = ""
        decided: list[tuple[str, float]] = []

        skipped = 0

        def fits() -> bool:
            # the first try of a step only needs time left (the backend gets the rest as its own
            # limit); later tries also need room for the slowest of the recent tries
            nonlocal skipped
            now = clock()
            est = max(self._est) if (self._est and qps) else 0.0
            ok = now < end if qps == 0 else now + est <= end
            skipped += 0 if ok else 1
            return ok

        def attempt(z: np.ndarray, release: tuple[str, ...], label: str) -> tuple[float, dict[str, np.ndarray],
                                                                                   float, Any] | None:
            nonlocal qps
            a0 = clock()
            limit = None if not np.isfinite(end) else max(end - a0, 1e-6)
            r = (stage.qp_elastic if release else stage.qp).solve(xs, z, time_limit=limit)
            qps += 1
            out = None
            if r.v is not None:
                sol = stage.compiled.problem.extract(r.v)
                s_all = np.maximum(sol["slack"], 0.0)[stage.groups] if stage.groups.size else np.zeros(0)
                ver = stage.verifier(sol, x0=xs, b_tight=stage.verifier.b_tight + stage.norm * s_all)
                if ver.ok:
                    s = np.where(stage.soft, 0.0, s_all)     # terminal-set slack is a cost
                    slack = float(s.sum())
                    cost = float(stage.compiled.problem.objective(r.v)) - self._penalty() * slack
                    out = (cost, sol, slack, s)
            dt = clock() - a0
            self._est.append(dt)
            phases[label] = phases.get(label, 0.0) + dt
            return out

        def consider(res: Any, path: str) -> None:
            nonlocal best
            if res is None:
                return
            cost, sol, slack, s = res
            score = cost + self._penalty() * slack
            if best is None or score < best[0] - 1e-12 * max(1.0, abs(best[0])):
                best = (score, path, sol, slack, s)

        # 1-2. the background modes and the shifted modes, hard rows
        bgres = self._bg.poll() if self._bg is not None else None
        candidates = []
        if bgres is not None:
            self.stats["background_results"] += 1
            if self.background_mode == "process":
                self.stats["background_seconds"].append(float(bgres.get("seconds", 0.0)))
            if bgres.get("z") is not None and bgres["t"] <= t:
                candidates.append(("background", _shift(bgres["z"], t - bgres["t"], stage.H)))
        z_shift = _shift(cur.z, t - cur.t, stage.H)
        candidates.append(("qp", z_shift))
        for path, z in candidates:
            if fits():
                consider(attempt(z, (), path), path)
        # 3. neighbours of the shifted modes
        if best is None and self.neighbors:
            for z in mode_neighbors(z_shift):
                if not fits():
                    break
                consider(attempt(z, (), "qp-neighbor"), "qp-neighbor")
        # 4. elastic: the same modes with the slacks released
        if best is None:
            for path, z in candidates:
                if fits():
                    consider(attempt(z, ("slack",), "elastic"), "elastic")
        if best is None and self.neighbors:
            for z in mode_neighbors(z_shift):
                if not fits():
                    break
                consider(attempt(z, ("slack",), "elastic"), "elastic")
        if best is not None and best[1] == "background":
            bg_note = "adopted"
        # 5. answer
        if best is None:
            k = min(t - cur.t, cur.u.shape[0] - 1)
            u = cur.u[k].copy()
            path, verified, slack, relaxed, plan, obj = "shifted", False, 0.0, [], None, float("nan")
        else:
            _, path, sol, slack, s = best
            u = np.asarray(sol["u"][0], float).copy()
            verified = True
            relaxed = []
            if slack > 0 and s is not None:
                relaxed = [_at(r, t) for r in explain(stage.task, stage.compiled.margins, s, SLACK_TOL)]
                slack = float(sum(r.slack for r in relaxed)) if relaxed else 0.0
            plan = {k_: np.asarray(sol[k_]) for k_ in ("x", "u", "lam", "z")}
            obj = float(best[0] - self._penalty() * best[3])
            self._cur = _Current(t, plan["x"], plan["u"], plan["lam"], np.round(plan["z"]))
        if stage.decided is not None:
            decided = self._report_decided(stage, xs, t)
        if path not in ("qp", "background") and self._bg is not None and self._bg.submit(t, xs):
            self.stats["background_submitted"] += 1
            bg_note = bg_note or "submitted"
        self._t = t + 1
        latency = clock() - start
        miss = self.deadline is not None and latency > self.deadline
        return MPCStep(u=u, t=t, path=path, latency=latency, deadline_miss=bool(miss), verified=verified,
                       slack=float(slack), relaxed=relaxed, plan=plan, objective=obj, qps=qps, background=bg_note,
                       phases=phases, skipped=skipped, decided=decided)

    def _report_decided(self, stage: _Stage, xs: np.ndarray, t: int) -> list[tuple[str, float]]:
        """The decided rows whose mean, fixed by the measured state, lies past their tightened bound."""
        a_d, k_d, b_d, n_d = stage.decided
        # no input or force reaches these rows within their step, so the free motion gives their mean
        xk, means = np.asarray(xs, float), np.empty(len(k_d))
        for k in range(1, int(k_d.max()) + 1):
            xk = self.system.A @ xk + self.system.g
            at = k_d == k
            means[at] = a_d[at] @ xk
        over = means - b_d
        return [(f"{n_d[i]} @k={int(k_d[i]) + t}", float(over[i]))
                for i in np.nonzero(over > SLACK_TOL * np.maximum(1.0, np.abs(b_d)))[0]]

    def _penalty(self) -> float:
        from sdlcs.formulations.elastic import PENALTY

        return float(PENALTY if self.penalty is None else self.penalty)


def _one_thread() -> Callable[[], Any]:
    """A context factory that holds BLAS to one thread (one thread per controller).

    Multi-threaded BLAS on the small dense products of a controller only adds contention,
    badly so on a loaded machine (measured: condensing a window 35x slower with two threads
    on a busy 2-core machine).  ``threadpoolctl``'s controller is set up once; entering its
    limit costs microseconds.
    """
    from threadpoolctl import ThreadpoolController

    ctl = ThreadpoolController()
    return lambda: ctl.limit(limits=1, user_api="blas")


def _at(r: Any, t: int) -> Any:
    """A window :class:`~sdlcs.formulations.elastic.Relaxation` with its absolute step t + k."""
    from dataclasses import replace

    step = int(r.step) + int(t)
    return replace(r, step=step, name=f"{r.name.rsplit(' @k=', 1)[0]} @k={step}")
