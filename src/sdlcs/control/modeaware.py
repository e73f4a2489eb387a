"""The fixed point of mode-aware margins and the binaries (docs/modeaware.md).

With ``propagation="mode-aware"`` the compilers size the margins from a *given* mode
sequence; the plan's own modes come out of the solve.  :func:`solve_mode_aware` closes the
loop:

1. **Iterate 0** is the plan of ``method`` with the paper's propagation (eq. 13), or the
   ``initial`` plan given (of another method, it gives the first modes only).
2. **Iterate i >= 1** solves the model whose margins are propagated through the modes and
   forces of iterate i − 1, warm started from that iterate's point
   (:func:`sdlcs.api.solve_compiled` with ``start=``).  A joint allocation's iterate starts
   instead from the feasible point of its own model at those modes; with ``method="miqpcc"``
   it is also compiled again with that point's cost as the cutoff of its bound LPs
   (:func:`_joint_start`).
3. **Own-mode check.** Every iterate is checked against the model built from *its own* modes
   and forces (the model of the next iterate): eq. (14) with those margins by
   :func:`sdlcs.verify.verify_point`, and the method's own rows (the consistent variant's
   consistency and phantom-tightened rows) by their residuals, both to ``VERIFY_TOL``.
4. **Stop** when an iterate has the modes its margins were computed from and passes its
   own-mode check (a fixed point); or when its own modes give the very model it was solved
   on (:func:`same_model`: modes changed without changing a margin, so it is optimal for its
   own margins); or when an iterate that passed its own-mode check is
   not beaten by the solve on its own modes' margins (it is optimal for them: a fixed
   point up to plans of equal cost, whose modes may differ); or when its mode sequence repeats an earlier, different
   one (a cycle), or after ``max_iter`` solves, or when a solve has no plan.
5. **Return** the fixed point; otherwise the cheapest iterate that passed its own-mode
   check (iterate 0 included).  If none passed, :class:`~sdlcs.errors.NoPlanError`: no plan
   is returned that does not meet the margins of its own modes.

The returned plan carries the spread of its own modes (``Sigma_x``, ``psi``, ``kappa``,
``tightening``) and the iterations in ``plan.info["mode_aware"]`` (:meth:`ModeAwareResult.to_dict`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, replace
from typing import Any, Callable

import numpy as np

from sdlcs.api import compile as compile_problem
from sdlcs.api import solve, solve_compiled
from sdlcs.errors import InfeasibleTaskError, NoPlanError, SdlcsError, TaskError, VerificationError
from sdlcs.formulations.allocation import ALLOCATION_ROWS, JointAllocation
from sdlcs.formulations.base import Compiled
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.plan import Plan
from sdlcs.solvers.base import SolverSettings
from sdlcs.verify import VERIFY_TOL, verify_point

__all__ = ["ModeAwareIterate", "ModeAwareResult", "solve_mode_aware", "own_mode_check", "mode_aware_of", "same_model",
           "MODE_AWARE_METHODS"]

log = logging.getLogger(__name__)

#: The compilers that take ``propagation="mode-aware"``.
MODE_AWARE_METHODS = ("miqpcc", "miqpcc-consistent")

#: Row families of eq. (14) and of the valid strengthening, checked by :func:`sdlcs.verify.verify_point`
#: or implied by it; every other named row of a compiled model is the method's own and is checked by residual.
_EQ14_PREFIXES = ("14", "hull cut")


@dataclass(frozen=True)
class ModeAwareIterate:
    """One solve of the fixed-point iteration.

    Attributes
    ----------
    iteration : int
        0 for the plan with the paper's propagation.
    propagation : str
        "paper" (iterate 0) or "mode-aware".
    objective, gap : float
    status : str
    nodes : int
    build_time, solve_time : float
    modes_changed : int
        Modes (k, i) that differ from those its margins were computed from (iterate 0: from
        nothing, so 0).
    own_ok : bool
        Whether it meets the margins computed from its own modes and forces.
    own_violation : float
        The largest scaled violation of that check.
    own_worst : str
        Where it is worst.
    error : str
        Why a solve gave no plan.
    """

    iteration: int
    propagation: str
    objective: float = float("nan")
    gap: float = float("nan")
    status: str = ""
    nodes: int = 0
    build_time: float = 0.0
    solve_time: float = 0.0
    modes_changed: int = 0
    own_ok: bool = False
    own_violation: float = float("nan")
    own_worst: str = ""
    error: str = ""


@dataclass(frozen=True, eq=False)
class ModeAwareResult:
    """What :func:`solve_mode_aware` returns.

    Attributes
    ----------
    plan : Plan
        The fixed point, or the cheapest iterate that meets the margins of its own modes.
    iterations : tuple of ModeAwareIterate
    chosen : int
        The iteration of ``plan``.
    converged, cycled : bool
        Whether a fixed point was reached; whether a mode sequence repeated an earlier one.
    reason : str
        Why the iteration stopped.
    elapsed : float
        Seconds, all solves and checks included.
    """

    plan: Plan
    iterations: tuple[ModeAwareIterate, ...]
    chosen: int
    converged: bool
    cycled: bool
    reason: str
    elapsed: float

    @property
    def solve_time(self) -> float:
        """Build and solve seconds summed over the iterations."""
        return float(sum(it.build_time + it.solve_time for it in self.iterations))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in ``plan.info["mode_aware"]``)."""
        return {"chosen": self.chosen, "converged": self.converged, "cycled": self.cycled, "reason": self.reason,
                "elapsed": self.elapsed, "iterations": [asdict(it) for it in self.iterations]}

    def lines(self) -> list[str]:
        """Human-readable lines (the CLI prints them)."""
        out = [f"mode-aware    {'fixed point' if self.converged else 'no fixed point'} after "
               f"{len(self.iterations) - 1} mode-aware solve(s): {self.reason}; plan = iterate {self.chosen}"]
        for it in self.iterations:
            if it.error:
                out.append(f"  iterate {it.iteration} ({it.propagation}): no plan ({it.error[:90]})")
                continue
            out.append(f"  iterate {it.iteration} ({it.propagation}): cost {it.objective:.6g}, {it.modes_changed} "
                       f"mode(s) changed, own modes' margins {'met' if it.own_ok else 'NOT met'} "
                       f"({it.own_violation:.2g}), {it.build_time + it.solve_time:.2f} s")
        return out


def own_mode_check(plan: Plan, own: Compiled, tol: float = VERIFY_TOL) -> tuple[bool, float, str]:
    """Does ``plan`` meet the model ``own`` built from its own modes and forces?

    Eq. (14) with ``own``'s margins is checked by :func:`sdlcs.verify.verify_point` (system
    matrices, not compiled rows); the method's own rows of ``own`` (those not of eq. 14 or
    the strengthening) by their residuals at ``plan.point``, scaled like the verification.

    Returns
    -------
    ok, worst violation, where
    """
    sol = {"x": plan.x, "u": plan.u, "lam": plan.lam, "z": plan.z}
    prob = own.problem
    task, margins = own.task, own.margins
    if isinstance(own.finish, JointAllocation):
        # a joint risk allocation: the rows' risks the plan needs under these margins must fit the budget
        if plan.point is None or plan.point.shape != (prob.n,):
            return False, float("inf"), "the plan has no solver point of this model to check its allocation"
        try:
            task, margins = own.plan_margins(plan.point)
        except VerificationError as exc:
            return False, float("inf"), str(exc)
    ver = verify_point(own.system, task, margins, sol, tol=tol, check_modes=True)
    worst_v = max(ver.violations.values(), default=0.0)
    worst = ver.worst
    names = getattr(prob, "row_names_in", None) or ()
    extra = np.array([not str(nm).startswith(_EQ14_PREFIXES) and str(nm) not in ALLOCATION_ROWS for nm in names], bool)
    if "allocation" in own.info:     # rows that carry a quantile term: checked through the allocation above
        extra[np.asarray(own.info["allocation"]["rows"], int)] = False
    if extra.any():
        if plan.point is None or plan.point.shape != (prob.n,):
            return False, float("inf"), "the plan has no solver point of this model to check its method's rows"
        r = prob.A_in[extra] @ plan.point - prob.b_in[extra]
        s = np.maximum(r, 0.0) / np.maximum(1.0, np.abs(prob.b_in[extra]))
        if s.size and float(s.max()) > worst_v:
            j = int(np.argmax(s))
            worst_v = float(s.max())
            worst = f"{np.asarray(names, dtype=object)[extra][j]} (row {int(np.flatnonzero(extra)[j])}): {worst_v:.3g}"
    return bool(worst_v <= tol), float(worst_v), worst


def _record(i: int, prop: str, plan: Plan, changed: int, check: tuple[bool, float, str]) -> ModeAwareIterate:
    return ModeAwareIterate(iteration=i, propagation=prop, objective=float(plan.objective), gap=float(plan.gap),
                            status=plan.status, nodes=int(plan.nodes), build_time=float(plan.build_time),
                            solve_time=float(plan.solve_time), modes_changed=int(changed), own_ok=check[0],
                            own_violation=check[1], own_worst=check[2])


def same_model(a: Any, b: Any, rtol: float = 1e-12) -> bool:
    """Whether two compiled MIQPs are the same problem (same rows, right-hand sides, bounds, cost)."""
    if a.n != b.n or a.A_in.shape != b.A_in.shape or a.A_eq.shape != b.A_eq.shape:
        return False

    def close(x: Any, y: Any) -> bool:
        x, y = np.asarray(x, float), np.asarray(y, float)
        fin = np.isfinite(x) & np.isfinite(y)
        if not np.array_equal(np.isfinite(x), np.isfinite(y)) or not np.array_equal(x[~fin], y[~fin]):
            return False
        return bool(np.all(np.abs(x[fin] - y[fin]) <= rtol * np.maximum(1.0, np.abs(x[fin]))))

    def close_sparse(x: Any, y: Any) -> bool:
        d = (x - y).tocoo()
        return d.nnz == 0 or bool(np.all(np.abs(d.data) <= rtol * max(1.0, float(abs(x).max()))))

    return (close_sparse(a.A_in, b.A_in) and close_sparse(a.A_eq, b.A_eq) and close_sparse(a.P, b.P)
            and close(a.b_in, b.b_in) and close(a.b_eq, b.b_eq) and close(a.lb, b.lb) and close(a.ub, b.ub)
            and close(a.q, b.q))


def _tie_tol(objective: float, settings: SolverSettings) -> float:
    """Costs within ten times the solve's relative gap count as equal."""
    return 10.0 * max(float(settings.mip_gap), 1e-9) * max(1.0, abs(float(objective)))


def _key(z: np.ndarray) -> bytes:
    return np.packbits(np.asarray(z) > 0.5).tobytes()


def _start_at_modes(compiled: Compiled, modes: list[np.ndarray]) -> np.ndarray | None:
    """A feasible point of ``compiled`` near the fixed point sought, or None.

    The fixed-mode QP of ``compiled`` at the first of ``modes`` (the reference's, then earlier
    iterates') that has a feasible point, improved by moving mode switches
    (:func:`sdlcs.solvers.modesearch.polish_modes`).  The reference's own modes can be
    infeasible for the margins they give (an iterate that fails its own-mode check): then an
    earlier iterate's modes serve.
    """
    from sdlcs.solvers.modesearch import FixedModeQP, polish_modes

    prob = compiled.problem
    t0 = time.perf_counter()
    tried: set[bytes] = set()
    try:
        qp = FixedModeQP(prob)
        for i, z in enumerate(modes):
            if z is None or np.size(z) != prob.n_integer or _key(z) in tried:
                continue
            tried.add(_key(z))
            v, cost, n_qp = polish_modes(prob, np.asarray(z, float).reshape(prob.layout["z"].shape), qp=qp)
            if v is not None:
                log.info("mode-aware: start from mode candidate %d, cost %.6g after %d fixed-mode QPs (%.2f s)", i,
                         cost, n_qp, time.perf_counter() - t0)
                return v
    except Exception as exc:  # noqa: BLE001 - a start is optional: the solve runs cold without it
        log.info("mode-aware: no start from the modes (%s)", exc)
        return None
    log.info("mode-aware: no mode candidate has a feasible point (%.2f s)", time.perf_counter() - t0)
    return None


def _joint_start(compiled: Compiled, modes: list[np.ndarray], start: np.ndarray | None,
                 recompile: Callable[[np.ndarray], Compiled]) -> tuple[Compiled, np.ndarray | None]:
    """The model to solve and its start, for an iterate of a joint allocation.

    A joint model is built on the loosest margins (every row with the whole budget), so its
    bound LPs are weak, and cold its tree is large (18,525 nodes on the dual manipulators at
    Δ = 0.5).  Here the start is a feasible point near the reference's modes
    (:func:`_start_at_modes`), and the model is compiled again with that point's cost as the
    objective cutoff of its bound LPs.  The joint plans are plans of the loosest model, so
    bounds valid for its plans cheaper than the cutoff hold for every joint plan that could
    beat the start: the optimum is unchanged.  Without a feasible point at any of ``modes``, the
    model and start are returned as they are.
    """
    v = _start_at_modes(compiled, modes)
    if v is None:
        return compiled, start
    if compiled.method != "miqpcc":   # the consistent variant checks a start against fewer rows: no cutoff there
        return compiled, v
    try:   # the part of the start before the allocation's columns is a point of the loosest model
        tight = recompile(v[:compiled.problem.layout["alpha"].offset])
    except SdlcsError as exc:   # the start is optional help: without it the model is solved as compiled
        log.info("mode-aware: no cutoff from the start (%s)", exc)
        return compiled, v
    st = tight.info.get("start")
    if tight.problem.n != compiled.problem.n or not (isinstance(st, dict) and "cutoff" in st):
        return compiled, v
    log.info("mode-aware: joint iterate compiled again with the start's cost %.6g as the bound LPs' cutoff",
             compiled.problem.objective(v))
    return tight, v


def solve_mode_aware(system: SDLCS, task: Task, *, delta: float | None = None, method: str = "miqpcc",
                     solver: str | None = None, settings: SolverSettings | None = None, max_iter: int = 6,
                     initial: Plan | None = None, progress: Callable[[str], None] | None = None,
                     **options: Any) -> ModeAwareResult:
    """Plan with mode-aware margins: iterate solve → modes → propagate → margins → re-solve (module docstring).

    Parameters
    ----------
    system, task
    delta : float, optional
        Overrides ``task.delta``.
    method : {"miqpcc", "miqpcc-consistent"}
        A compiler that takes ``propagation=`` (the MIQPCC of eq. 14 or its consistent variant).
    solver, settings
        Backend and settings of every solve.
    max_iter : int
        Mode-aware solves at most (iterate 0 not counted).
    initial : Plan, optional
        Iterate 0, already solved with the paper's propagation for the same task: of ``method``,
        or of another MIQP method (the default plan, say), whose modes and forces then serve
        as the first reference only (it is not a candidate).
    progress : callable(str), optional
        Called with one line per iterate.
    **options
        The compiler's options (``propagation`` and ``reference`` are set here).

    Returns
    -------
    ModeAwareResult

    Raises
    ------
    NoPlanError, InfeasibleTaskError
        Iterate 0 has no plan, or no iterate meets the margins of its own modes.
    """
    if delta is not None:
        task = task.with_delta(delta)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise TaskError(f"max_iter must be a positive integer, got {max_iter!r}")
    if method not in MODE_AWARE_METHODS:
        raise TaskError(f'propagation="mode-aware" is an option of {", ".join(MODE_AWARE_METHODS)}; got method '
                        f"{method!r} (use --method miqpcc or miqpcc-consistent)")
    options = {k: v for k, v in options.items() if k not in ("propagation", "reference")}
    t0 = time.perf_counter()
    say = progress or (lambda line: None)
    settings = settings or SolverSettings()

    def own_model(p: Plan, check_only: bool = False) -> Compiled:
        # a model built only for the own-mode check needs its margins and rows, not its big-M
        # bounds: the bound LPs (most of a compile) are left out; the margins are the same
        extra = {"bound_rounds": 0} if check_only else {}
        return compile_problem(system, task, method, propagation="mode-aware", reference=p, **{**options, **extra})

    # iterate 0 has the paper's propagation: the closure is an option of the mode-aware margins only
    paper_options = {k: v for k, v in options.items() if k != "closure"}
    plan0 = initial if initial is not None else solve(system, task, method=method, solver=solver, settings=settings,
                                                      **paper_options)
    plans: list[Plan] = [plan0]
    owns: list[Compiled | None] = []
    recs: list[ModeAwareIterate] = []
    ref = plan0
    compiled = own_model(plan0)
    if plan0.method == method:
        chk = own_mode_check(plan0, compiled)
    else:  # another method's plan (e.g. the default plan for the consistent variant): its modes only
        chk = (False, float("nan"), f"a {plan0.method} plan: used for its modes only")
    owns.append(compiled)
    recs.append(_record(0, "paper", plan0, 0, chk))
    say(f"  iterate 0 (paper, {plan0.method}): cost {plan0.objective:.6g}, own modes' margins "
        f"{'met' if chk[0] else 'not met'}")
    seen = {_key(plan0.z): 0}
    converged = cycled = False
    fixed = -1
    reason = f"max_iter = {max_iter} mode-aware solves made"
    for it in range(1, int(max_iter) + 1):
        start = ref.point if ref.point is not None and ref.point.shape == (compiled.problem.n,) else None
        model = compiled
        if isinstance(compiled.finish, JointAllocation):
            # the reference's modes first, then the earlier iterates' (newest first)
            cands = [ref.z] + [q.z for q in reversed(plans) if q is not ref]
            model, start = _joint_start(compiled, cands, start, lambda v: compile_problem(
                system, task, method, propagation="mode-aware", reference=ref,
                **{**options, "start": v, "start_is_joint_plan": True}))
        try:
            p = solve_compiled(model, solver, settings, start=start)
        except (NoPlanError, InfeasibleTaskError) as exc:
            recs.append(ModeAwareIterate(iteration=it, propagation="mode-aware", error=f"{type(exc).__name__}: {exc}"))
            reason = f"iterate {it} has no plan"
            say(f"  iterate {it} (mode-aware): no plan")
            break
        changed = int(np.sum((p.z > 0.5) != (ref.z > 0.5)))
        # ref meets its own modes' margins and this re-solve on them found nothing cheaper: the
        # iteration ends here whatever p's check says (below), so p's model is built for the check only
        tie = bool(recs[it - 1].own_ok and p.objective >= ref.objective - _tie_tol(ref.objective, settings))
        try:
            nxt: Compiled | None = own_model(p, check_only=tie)
        except InfeasibleTaskError as exc:  # its own modes' margins close a mode window: it cannot meet them
            nxt, chk = None, (False, float("inf"), f"precheck of its own modes' margins: {exc}")
        else:
            chk = own_mode_check(p, nxt)
        plans.append(p)
        owns.append(nxt)
        recs.append(_record(it, "mode-aware", p, changed, chk))
        say(f"  iterate {it} (mode-aware): cost {p.objective:.6g}, {changed} mode(s) changed, own modes' margins "
            f"{'met' if chk[0] else 'not met'} ({chk[1]:.2g})")
        if changed == 0 and chk[0]:
            converged, reason = True, f"iterate {it} keeps the modes its margins were computed from and meets them"
            break
        if chk[0] and nxt is not None and same_model(nxt.problem, (own_model(ref, check_only=True) if tie
                                                                   else compiled).problem):
            # its own modes give the very model it was solved on: it is optimal for its own margins
            converged, reason = True, (f"iterate {it} meets the margins of its own modes, which give the model it "
                                       f"was solved on ({changed} mode(s) changed without changing a margin)")
            break
        if tie:
            # ref meets its own modes' margins and no cheaper plan exists for them: ref is the fixed point
            # (the modes changed only among plans of equal cost)
            converged, fixed = True, it - 1
            reason = (f"iterate {it - 1} meets the margins of its own modes and is optimal for them (iterate {it} "
                      "found no cheaper plan)")
            break
        k = _key(p.z)
        if changed and k in seen:
            cycled, reason = True, f"iterate {it} repeats the modes of iterate {seen[k]}"
            break
        seen[k] = it
        if nxt is None:
            reason = f"the margins of iterate {it}'s own modes leave some pair no mode"
            break
        ref, compiled = p, nxt
    ok = [i for i, r in enumerate(recs) if r.own_ok and i < len(plans)]
    if not ok:
        worst = "; ".join(f"iterate {r.iteration}: {r.error or r.own_worst}" for r in recs)
        raise NoPlanError(f"mode-aware ({method}, Δ={task.delta:g}): no iterate meets the margins of its own modes "
                          f"({reason}). {worst}")
    chosen = (fixed if fixed >= 0 else len(plans) - 1) if converged else min(ok, key=lambda i: plans[i].objective)
    best, own = plans[chosen], owns[chosen]
    assert own is not None
    own_task, m = own.plan_margins(best.point) if isinstance(own.finish, JointAllocation) else (best.task, own.margins)
    res = ModeAwareResult(plan=best, iterations=tuple(recs), chosen=chosen, converged=converged, cycled=cycled,
                          reason=reason, elapsed=time.perf_counter() - t0)
    plan = replace(best, task=own_task, Sigma_x=m.Sigma_x, psi=m.psi, kappa=m.kappa, alpha=m.alpha,
                   tightening=m.tightening,
                   options={**best.options, "propagation": "mode-aware", "reference": "own modes"},
                   info={**best.info, "mode_aware": res.to_dict()})
    log.info("mode-aware %s Δ=%g: %s; iterate %d of %d", method, task.delta, reason, chosen, len(recs) - 1)
    return replace(res, plan=plan)


def mode_aware_of(plan: Plan) -> dict[str, Any] | None:
    """The iterations stored in ``plan.info`` by :func:`solve_mode_aware` (None for other plans)."""
    return plan.info.get("mode_aware") or None
