"""Certified plans: a plan is returned with a statistical certificate of its violation probability.

The paper's margins (eqs. (9), (13), (14)) rest on a model of the uncertainty that ignores
the contact's response to state errors, the parameter uncertainty in Σ, and the phantom
forces of the ε-relaxation (BENCHMARKS.md, last section).  :func:`certify` therefore
*measures* the plan under the exact LCP replay and tightens it until the measurement
meets the budget.

The rule
--------
1. **Candidate 0** is the plan of ``method`` at Δ.  Every candidate is evaluated on
   ``tune_samples`` rollouts of one *tuning* seed (the same seed for every candidate:
   common random numbers make the comparisons less noisy).  It *passes* when the one-sided
   exact (Clopper-Pearson) upper confidence bound of its violation rate at level
   ``confidence`` is at most Δ.
2. **Two families** (from "miqpcc"): the paper's formulation, and the consistent
   formulation ``miqpcc-consistent`` (:mod:`sdlcs.formulations.consistent`), which does
   not rely on phantom forces.  On the cartpole no amount of margin makes up for phantom
   forces (the exact replay violates with probability 1 at every Δ), so only the second
   family can pass; on the dual manipulators the paper's formulation with wider margins is
   the cheaper one.  ``switch="portfolio"`` (default) searches the paper's family first
   with at most half of the solves, then the consistent family, then the paper's again
   with what is left, and keeps the cheapest candidate that passed.  ``switch=True``
   switches to the consistent family after a failed candidate 0 and stays there;
   ``switch=False`` never switches.
3. **Tighten** (``rule``) within a family, bisected on the measured rate:

   - ``"margin"``: scale every state margin of eq. (14e): the bound
     ``b_l − α_l κ_l`` becomes ``b_l − s α_l κ_l`` with s >= 1 (the task handed to the
     compiler carries one chance constraint per (row, step) with bound
     ``b_l − (s − 1) α_l κ_l``).  s grows by ``grow`` (×1.5) until a candidate passes,
     then s is bisected between the largest failing and the smallest passing value.
   - ``"rows"`` (default): the same knob s, but only on the rows that fail: those whose measured
     violation in the family's first candidate exceeds their own risk share
     (``per_inequality_l > Δ r_l``, :func:`failing_rows`; every row when that candidate
     passes or no single row fails, so an over-conservative plan is loosened as with "margin").  The rows are fixed per family,
     so the knob stays monotone; κ is the family's first plan's (its mode-aware κ with
     ``propagation="mode-aware"``).
   - ``"delta"``: hand the compiler a smaller Δ_c (which raises all margins, the
     complementarity ones included): Δ_c = Δ/2, Δ/4, ... until a pass, then bisected in
     log Δ_c.

   A candidate with no plan (infeasible: the window closed) ends the growth.  With
   ``loosen=True`` (default) the search is two-sided: once a candidate passes, the weakest
   setting (s = 0, i.e. no state margin at all, or Δ_c = 0.5) is tried, and the knob is
   bisected between the nearest failing and passing values, so an
   over-conservative plan is also made cheaper.  Bisection stops when the bracket is
   narrower than ``knob_tol`` (relative).  Each solve counts as one iteration; ``max_iter``
   bounds them.  Of the passing candidates, the cheapest is kept.
   With ``propagation="mode-aware"`` every candidate is solved by
   :func:`sdlcs.control.modeaware.solve_mode_aware` (margins from its own modes).
4. **Certificate** on ``samples`` *fresh* rollouts: the certificate seed is a different
   child of the same :class:`numpy.random.SeedSequence` than the tuning seed
   (``SeedSequence(seed).spawn(2)``), so the samples that tuned the plan never certify it.
   If the certificate fails, that candidate counts as failing, tightening resumes, and a
   new certificate seed (the next child) is used; at most ``max_certificates`` attempts.
   Each attempt is a test at level ``confidence`` on fresh samples; the attempts are
   recorded.

:func:`certify` returns a :class:`CertifiedPlan`: the plan and its :class:`Certificate`.
The plan carries the certificate in ``plan.info["certificate"]`` (:meth:`Certificate.to_dict`)
so that a saved plan keeps it, its task is the original one (so :func:`sdlcs.evaluation.montecarlo.evaluate` checks the untightened
bounds), and its ``tightening`` is the total margin b_l − b_l^{tight} it was planned with.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np
from scipy.stats import beta as beta_dist

from sdlcs.api import solve
from sdlcs.control.modeaware import solve_mode_aware
from sdlcs.errors import InfeasibleTaskError, NoPlanError, TaskError
from sdlcs.formulations.common import prepare
from sdlcs.evaluation.montecarlo import Evaluation, evaluate
from sdlcs.plan import Plan
from sdlcs.solvers.base import SolverSettings
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.transforms import split_task

__all__ = ["Certificate", "CertifiedPlan", "certify", "certificate_of", "upper_bound", "failing_rows", "RULES",
           "CONSISTENT"]

log = logging.getLogger(__name__)

RULES = ("margin", "rows", "delta")
CONSISTENT = "miqpcc-consistent"


def upper_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided exact (Clopper-Pearson) upper confidence bound of a binomial rate.

    ``Pr(p <= bound) >= confidence`` for ``k`` violations in ``n`` samples.
    """
    if n <= 0:
        return 1.0
    if k >= n:
        return 1.0
    return float(beta_dist.ppf(confidence, k + 1, n - k))


def _seed_record(ss: np.random.SeedSequence) -> dict[str, Any]:
    return {"entropy": int(ss.entropy), "spawn_key": [int(v) for v in ss.spawn_key]}


@dataclass(frozen=True)
class Certificate:
    """The certificate of a plan (see the module docstring).

    Attributes
    ----------
    certified : bool
        The final bound is at most Δ.
    delta, confidence : float
    samples : int
        Fresh rollouts of the final certificate.
    seed : dict
        ``entropy`` and ``spawn_key`` of the certificate's SeedSequence.
    violations : int
    rate, bound : float
        Measured violation rate and its one-sided upper bound at ``confidence``.
    replay : str
    method : str
        The formulation of the certified plan.
    tightening : dict
        What was applied: the rule, margin scale s or compiler Δ_c, and whether the
        formulation was switched.
    iterations : int
        Solves made (each with a tuning evaluation).
    attempts : int
        Certificate evaluations made (each on fresh samples).
    tune_samples : int
    tune_seed : dict
    history : list of dict
        One entry per candidate: method, tightening, objective, tuning violations, rate,
        bound, pass.
    uncertified_objective : float
        Cost of candidate 0.
    objective : float
        Cost of the certified plan.
    elapsed : float
    """

    certified: bool
    delta: float
    confidence: float
    samples: int
    seed: dict[str, Any]
    violations: int
    rate: float
    bound: float
    replay: str
    method: str
    tightening: dict[str, Any]
    iterations: int
    attempts: int
    tune_samples: int
    tune_seed: dict[str, Any]
    history: list[dict[str, Any]] = field(default_factory=list)
    uncertified_objective: float = float("nan")
    objective: float = float("nan")
    elapsed: float = 0.0

    @property
    def cost_premium(self) -> float:
        """Relative extra cost of the certified plan over the uncertified one."""
        return self.objective / self.uncertified_objective - 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in ``plan.info["certificate"]``)."""
        return {"certified": self.certified, "delta": self.delta, "confidence": self.confidence,
                "samples": self.samples, "seed": self.seed, "violations": self.violations, "rate": self.rate,
                "bound": self.bound, "replay": self.replay, "method": self.method, "tightening": self.tightening,
                "iterations": self.iterations, "attempts": self.attempts, "tune_samples": self.tune_samples,
                "tune_seed": self.tune_seed, "history": self.history,
                "uncertified_objective": self.uncertified_objective, "objective": self.objective,
                "cost_premium": self.cost_premium, "elapsed": self.elapsed}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Certificate":
        """Inverse of :meth:`to_dict`."""
        kw = {k: d[k] for k in ("certified", "delta", "confidence", "samples", "seed", "violations", "rate", "bound",
                                "replay", "method", "tightening", "iterations", "attempts", "tune_samples",
                                "tune_seed", "history", "uncertified_objective", "objective", "elapsed") if k in d}
        return cls(**kw)

    def lines(self) -> list[str]:
        """Human-readable lines (the CLI prints them)."""
        verdict = "CERTIFIED" if self.certified else "NOT certified"
        tt = self.tightening
        if tt.get("rule") in ("margin", "rows"):
            rows = tt.get("rows_scaled", "all")
            on = "every row" if rows == "all" else f"{len(rows)} failing row(s)"
            how = f"margin scale s = {tt.get('margin_scale', 1.0):.4g} on {on}"
            if tt.get("propagation") == "mode-aware":
                how += ", mode-aware margins"
        else:
            how = f"compiler Δ_c = {tt.get('compiler_delta', self.delta):.4g}"
        sw = " after switching to the consistent formulation" if tt.get("switched") else ""
        return [f"certificate   {verdict}: violation ≤ {self.bound:.4g} with {self.confidence:.0%} confidence "
                f"(budget Δ = {self.delta:g})",
                f"  measured    {self.rate:.4g} ({self.violations}/{self.samples}), {self.replay} replay, fresh seed "
                f"{self.seed['entropy']} spawn key {self.seed['spawn_key']}",
                f"  tightening  {how}{sw}; method {self.method}; {self.iterations} solve(s), {self.attempts} "
                f"certificate attempt(s); tuned on {self.tune_samples} samples "
                f"(spawn key {self.tune_seed['spawn_key']})",
                f"  cost        {self.objective:.6g} vs {self.uncertified_objective:.6g} uncertified "
                f"({100 * self.cost_premium:+.2f} %)"]


@dataclass(frozen=True, eq=False)
class CertifiedPlan:
    """What :func:`certify` returns.

    Attributes
    ----------
    plan : Plan
        The cheapest candidate that passed (or, if none passed, the last one), planned for
        the original task; ``plan.info["certificate"]`` holds :meth:`Certificate.to_dict`, so
        a saved plan keeps it (:func:`certificate_of` reads it back).
    certificate : Certificate
    """

    plan: Plan
    certificate: Certificate

    @property
    def certified(self) -> bool:
        """Whether the certificate's bound is at most Δ."""
        return self.certificate.certified


@dataclass
class _Cand:
    method: str
    scale: float
    cdelta: float
    plan: Plan | None = None
    ev: Evaluation | None = None
    bound: float = 1.0
    passed: bool = False
    error: str = ""


def _tightened_task(system: SDLCS, task: Task, scale: float, rows: np.ndarray | None = None,
                    kappa: np.ndarray | None = None) -> Task:
    """The task whose state bounds are b_l − (s − 1) α_l κ_l on the rows ``rows`` (all by default),
    one chance constraint per row and step; κ is ``kappa`` (the family's first plan's) or eq. (13)'s."""
    if scale == 1.0:
        return task
    m = prepare(system, task)
    ineq = m.ineq
    kap = m.kappa if kappa is None or len(kappa) != len(ineq) else np.asarray(kappa, float)
    sel = np.ones(len(ineq), bool) if rows is None else np.asarray(rows, bool)
    return split_task(task, b=ineq.b - np.where(sel, (scale - 1.0) * m.alpha * kap, 0.0))


def failing_rows(task: Task, ev: Evaluation) -> np.ndarray:
    """Rows whose measured violation exceeds their own risk share: ``per_inequality_l > Δ r_l``.

    Returns
    -------
    ndarray of bool (L,), in the order of ``task.inequalities()``.
    """
    ineq = task.inequalities()
    if len(ineq) != len(ev.per_inequality):  # pragma: no cover - the plans keep the original task
        return np.ones(len(ineq), bool)
    return np.asarray(ev.per_inequality, float) > ineq.share * task.delta


def certify(system: SDLCS, task: Task, *, delta: float | None = None, method: str = "miqpcc",
            samples: int = 100_000, tune_samples: int = 10_000, confidence: float = 0.95,
            seed: int | np.random.SeedSequence = 0, max_iter: int = 12, rule: str = "rows", switch: bool | str = "portfolio",
            grow: float = 1.5, max_scale: float = 16.0, loosen: bool = True, knob_tol: float = 0.05,
            max_certificates: int = 3, replay: str = "exact",
            solver: str | None = None, settings: SolverSettings | None = None, jobs: int = 1,
            initial: Plan | None = None, progress: Callable[[str], None] | None = None,
            propagation: str = "paper", **options: Any) -> CertifiedPlan:
    """Solve, measure under the exact replay, tighten until certified, certify on fresh samples.

    Parameters
    ----------
    system, task
    delta : float, optional
        Overrides ``task.delta``: the budget to certify.
    method : str
        The formulation of candidate 0.
    samples : int
        Fresh rollouts of the final certificate (the acceptance uses 100,000).
    tune_samples : int
        Rollouts per tuning evaluation.
    confidence : float
        Level of the one-sided upper bound.
    seed : int or SeedSequence
        Root seed; the tuning and certificate seeds are its distinct children.
    max_iter : int
        Solves at most (candidate 0 included).
    rule : {"margin", "rows", "delta"}
        The tightening (module docstring).
    switch : "portfolio", bool
        "portfolio" (default, from "miqpcc" only): search both families (the paper's
        formulation with scaled margins, with at most half of the solves, then the
        consistent one, then the paper's again with what is left) and certify the cheapest
        candidate that passed tuning.  True: switch to the consistent formulation after a
        failed candidate 0 and search only that family.  False: stay with ``method``.
    grow, max_scale : float
        Growth factor and cap of the margin scale (rule "margin").
    loosen : bool
        Also search *weaker* settings than the first passing one (s < 1 down to 0, or Δ_c up
        to 0.5), so that the certified plan is the cheapest of the family that passes
        (default True).  Without it the rule only ever tightens.
    knob_tol : float
        Bisection stops when the bracket is narrower than this (relative).
    max_certificates : int
        Certificate attempts at most.
    replay : str
        The replay that certifies ("exact" by default).
    solver, settings
        Backend and settings for every solve.
    jobs : int
        Worker processes for the evaluations (results do not depend on it).
    initial : Plan, optional
        An already solved candidate 0 (of ``method`` at Δ), to save its solve.
    progress : callable(str), optional
        Called with one line per candidate.
    propagation : {"paper", "mode-aware"}
        "mode-aware": every candidate is the fixed point of mode-aware margins
        (:func:`sdlcs.control.modeaware.solve_mode_aware`) for its tightened task.
    **options
        The compiler's options.

    Returns
    -------
    CertifiedPlan
        The cheapest passing candidate (or, if none passed, the last one, marked not
        certified) and its certificate; the plan carries it in ``info["certificate"]``.

    Raises
    ------
    NoPlanError, InfeasibleTaskError
        When candidate 0 itself has no plan.
    """
    if delta is not None:
        task = task.with_delta(delta)
    if rule not in RULES:
        raise TaskError(f"rule must be one of {RULES}, got {rule!r}")
    if options.get("allocation", "uniform") != "uniform" or "closure" in options:
        # the joint allocation sets the rows' shares itself, so the tightening knobs would not act
        raise TaskError("certify: allocation='joint' and closure= are not supported; certify a uniform-share plan")
    if propagation not in ("paper", "mode-aware"):
        raise TaskError(f"propagation must be 'paper' or 'mode-aware', got {propagation!r}")
    if not 0 < confidence < 1:
        raise TaskError(f"confidence must be in (0, 1), got {confidence!r}")
    for nm, v in (("samples", samples), ("tune_samples", tune_samples), ("max_iter", max_iter),
                  ("max_certificates", max_certificates)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise TaskError(f"{nm} must be a positive integer, got {v!r}")
    if not grow > 1 or not max_scale >= 1:
        raise TaskError("grow must exceed 1 and max_scale must be at least 1")
    t_start = time.perf_counter()
    D = task.delta
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    tune_ss, cert_root = root.spawn(2)
    cert_seeds = cert_root.spawn(int(max_certificates))
    settings = settings or SolverSettings()
    say = progress or (lambda line: None)
    history: list[dict[str, Any]] = []
    cands: list[_Cand] = []

    row_mask: dict[str, np.ndarray] = {}    # per family: the rows the knob scales
    kappa_ref: dict[str, np.ndarray] = {}   # per family: the κ the knob scales (its first plan's)

    def plan_for(c: _Cand, tk: Task) -> Plan:
        first_of_run = initial is not None and not cands and c.method == method and c.scale == 1.0 and c.cdelta == D
        if propagation == "mode-aware":
            return solve_mode_aware(system, tk, method=c.method, solver=solver, settings=settings,
                                    initial=initial if first_of_run else None, **options).plan
        if first_of_run:
            return initial
        return solve(system, tk, method=c.method, solver=solver, settings=settings, **options)

    def run(c: _Cand) -> _Cand:
        tk = task if c.cdelta == D else task.with_delta(c.cdelta)
        tk = _tightened_task(system, tk, c.scale, row_mask.get(c.method), kappa_ref.get(c.method))
        try:
            plan = plan_for(c, tk)
        except (NoPlanError, InfeasibleTaskError) as exc:
            c.error = f"{type(exc).__name__}: {exc}"
        else:
            c.plan = replace(plan, task=task, tightening=np.asarray(_total_tightening(task, plan), float))
            c.ev = evaluate(c.plan, int(tune_samples), seed=tune_ss, replay=replay, jobs=jobs)
            c.bound = upper_bound(c.ev.violations, c.ev.samples, confidence)
            c.passed = c.bound <= D
            if c.method not in row_mask and c.scale == 1.0 and c.cdelta == D:
                fail = failing_rows(task, c.ev)
                scale_rows = rule == "rows" and not c.passed and fail.any()
                row_mask[c.method] = fail if scale_rows else np.ones(len(fail), bool)
                kappa_ref[c.method] = np.asarray(plan.kappa, float)
        cands.append(c)
        rec = {"iteration": len(cands) - 1, "method": c.method, "margin_scale": c.scale, "compiler_delta": c.cdelta,
               "objective": None if c.plan is None else float(c.plan.objective), "error": c.error,
               "tune_violations": None if c.ev is None else int(c.ev.violations),
               "tune_rate": None if c.ev is None else float(c.ev.rate), "tune_bound": c.bound, "passed": c.passed,
               "rows_scaled": None if c.method not in row_mask else int(row_mask[c.method].sum())}
        history.append(rec)
        say(f"  candidate {rec['iteration']}: {c.method}, s = {c.scale:.4g}, Δ_c = {c.cdelta:.4g}: "
            + (f"no plan ({c.error[:80]})" if c.plan is None else
               f"cost {c.plan.objective:.6g}, tuning rate {c.ev.rate:.4g}, bound {c.bound:.4g} "
               f"-> {'pass' if c.passed else 'fail'}"))
        log.info("certify %s Δ=%g: %s", system.name, D, history[-1])
        return c

    first = run(_Cand(method, 1.0, D))
    if first.plan is None:
        raise NoPlanError(f"certify: candidate 0 ({method}, Δ={D:g}) has no plan: {first.error}")
    # the tightening knob: s (margin) or log Δ_c (delta); lo = nearest failing, hi = cheapest passing
    if rule in ("margin", "rows"):
        knob0, weakest = 1.0, 0.0
        to_cand = lambda fam, k: _Cand(fam, float(k), D)  # noqa: E731
        stronger = lambda k: k * grow  # noqa: E731
        mid = lambda a, b: 0.5 * (a + b)  # noqa: E731
        limit_ok = lambda k: k <= max_scale + 1e-12  # noqa: E731
    else:
        knob0, weakest = D, 0.5
        to_cand = lambda fam, k: _Cand(fam, 1.0, float(k))  # noqa: E731
        stronger = lambda k: k / 2.0  # noqa: E731
        mid = lambda a, b: math.sqrt(a * b)  # noqa: E731
        limit_ok = lambda k: k >= 1e-8  # noqa: E731

    def knob(c: _Cand) -> float:
        return c.scale if rule != "delta" else c.cdelta

    dead: set[str] = set()

    def advance(fam: str) -> bool:
        """Run the next candidate of family ``fam``; False when the family is settled."""
        if len(cands) >= max_iter:
            return False
        mine = [c for c in cands if c.method == fam]
        if not mine:
            c = run(to_cand(fam, knob0))
            if c.plan is None:
                dead.add(fam)
            return True
        same = [c for c in mine if c.plan is not None]
        passing = [c for c in same if c.passed]
        failing = [c for c in same if not c.passed]
        if passing:
            best = min(passing, key=lambda c: c.plan.objective)
            lo = max((knob(c) for c in failing if _weaker(rule, knob(c), knob(best))), default=None,
                     key=lambda k: k if rule != "delta" else -k)
            if lo is None and loosen and _weaker(rule, weakest, knob(best)) \
                    and not any(knob(c) == weakest for c in mine):
                run(to_cand(fam, weakest))  # is even the weakest setting enough?
                return True
            if lo is not None and _rel_gap(lo, knob(best)) > knob_tol:
                run(to_cand(fam, mid(lo, knob(best))))
                return True
            return False
        if fam in dead:
            return False
        cur = max((knob(c) for c in mine), key=lambda k: k if rule != "delta" else -k)
        nxt = stronger(cur)
        if not limit_ok(nxt):
            return False
        c = run(to_cand(fam, nxt))
        if c.plan is None:
            dead.add(fam)  # the constraints closed: no tighter candidate has a plan either
        return True

    def settle(fam: str, limit: int) -> None:
        while len(cands) < limit and advance(fam):
            pass

    portfolio = switch == "portfolio" and method == "miqpcc"
    if portfolio:
        families = [method, CONSISTENT]
        settle(method, 1 + (int(max_iter) - 1) // 2)
        settle(CONSISTENT, int(max_iter))
        settle(method, int(max_iter))
    elif switch and method == "miqpcc" and not first.passed and len(cands) < max_iter:
        c = run(_Cand(CONSISTENT, 1.0, D))
        families = [CONSISTENT] if c.plan is not None else [method]
        settle(families[0], int(max_iter))
    else:
        families = [method]
        settle(method, int(max_iter))
    switched = families != [method]

    attempts = 0
    cert_ev: Evaluation | None = None
    chosen: _Cand | None = None
    cert_bound = 1.0
    while attempts < max_certificates:
        pool = [c for c in cands if c.method in families and c.plan is not None and c.passed]
        if not pool:
            break
        best = min(pool, key=lambda c: c.plan.objective)
        chosen = best
        ss = cert_seeds[attempts]
        attempts += 1
        cert_ev = evaluate(best.plan, int(samples), seed=ss, replay=replay, jobs=jobs)
        cert_bound = upper_bound(cert_ev.violations, cert_ev.samples, confidence)
        say(f"  certificate {attempts}: rate {cert_ev.rate:.4g} ({cert_ev.violations}/{cert_ev.samples}), "
            f"bound {cert_bound:.4g} -> {'CERTIFIED' if cert_bound <= D else 'fail'}")
        history.append({"certificate_attempt": attempts, "of_iteration": cands.index(best),
                        "violations": int(cert_ev.violations), "samples": int(cert_ev.samples),
                        "rate": float(cert_ev.rate), "bound": cert_bound, "seed": _seed_record(ss)})
        if cert_bound <= D:
            break
        best.passed = False  # failed on fresh samples: search past it
        settle(best.method, int(max_iter))
    if chosen is None:
        # nothing passed: return the last candidate with a plan, marked not certified, after a fresh measurement
        withplan = [c for c in cands if c.plan is not None]
        chosen = withplan[-1]
        if attempts < max_certificates:
            ss = cert_seeds[attempts]
            attempts += 1
            cert_ev = evaluate(chosen.plan, int(samples), seed=ss, replay=replay, jobs=jobs)
            cert_bound = upper_bound(cert_ev.violations, cert_ev.samples, confidence)
            history.append({"certificate_attempt": attempts, "of_iteration": cands.index(chosen),
                            "violations": int(cert_ev.violations), "samples": int(cert_ev.samples),
                            "rate": float(cert_ev.rate), "bound": cert_bound, "seed": _seed_record(ss)})
    assert cert_ev is not None
    last_seed = cert_seeds[attempts - 1]
    cert = Certificate(certified=bool(cert_bound <= D), delta=D, confidence=confidence, samples=int(cert_ev.samples),
                       seed=_seed_record(last_seed), violations=int(cert_ev.violations), rate=float(cert_ev.rate),
                       bound=cert_bound, replay=replay, method=chosen.method,
                       tightening={"rule": rule, "margin_scale": chosen.scale, "compiler_delta": chosen.cdelta,
                                   "switched": bool(switched and chosen.method != method),
                                   "from_method": method, "switch": switch, "propagation": propagation,
                                   "rows_scaled": _row_names(task, row_mask.get(chosen.method))},
                       iterations=len(cands), attempts=attempts, tune_samples=int(tune_samples),
                       tune_seed=_seed_record(tune_ss), history=history,
                       uncertified_objective=float(first.plan.objective), objective=float(chosen.plan.objective),
                       elapsed=time.perf_counter() - t_start)
    plan = chosen.plan
    return CertifiedPlan(plan=replace(plan, info={**plan.info, "certificate": cert.to_dict()}), certificate=cert)


def _row_names(task: Task, mask: np.ndarray | None) -> list[str] | str:
    """The names of the scaled rows ("all" when every row is)."""
    if mask is None or mask.all():
        return "all"
    names = task.inequalities().names
    return [str(names[i]) for i in np.flatnonzero(mask)]


def _weaker(rule: str, a: float, b: float) -> bool:
    """Whether knob value ``a`` is a weaker tightening than ``b``."""
    return a < b if rule != "delta" else a > b


def _rel_gap(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def _total_tightening(task: Task, plan: Plan) -> np.ndarray:
    """b_l of the original task minus the tightened right-hand side the plan was solved with."""
    ineq = task.inequalities()
    planned = plan.task.inequalities()
    b_tight = planned.b - plan.tightening
    if len(b_tight) != len(ineq):  # pragma: no cover - the tightened tasks keep the rows
        return plan.tightening
    return ineq.b - b_tight


def certificate_of(plan: Plan) -> Certificate | None:
    """The certificate stored in ``plan.info`` (None for an uncertified plan)."""
    d = plan.info.get("certificate")
    return None if not d else Certificate.from_dict(d)

