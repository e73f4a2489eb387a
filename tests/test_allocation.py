"""Joint risk allocation inside the MIQP (``allocation="joint"``) and the one-sided closure of
touching contacts, against independent oracles.

- The chords of the Gaussian tail charge at least the true risk Φ(−α) (scipy's tail).
- A joint plan is re-checked from its own trajectory: each state row's risk Φ(−s/κ) from its
  slack s = b − a'x̄ (recomputed here, not by the allocation code) sums to at most the budget
  B = Δ − θ · #{ψ > 0}, and the plan is no dearer than the uniform split (which has the
  smaller budget on these rows).
- The moments of the one-sided response r = max(0, −w)/f against quadrature and a
  fixed-seed sample (Stein's lemma for the covariance).
- End to end (slow): the dual manipulators get a mode-aware plan with the joint allocation.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import beta as beta_dist
from scipy.stats import norm

import sdlcs
from sdlcs.api import solve_compiled
from sdlcs.errors import TaskError, VerificationError
from sdlcs.formulations.allocation import allocation_of, risk_grid
from sdlcs.model.propagation import one_sided_moments
from sdlcs.presets import get_preset


def _row_risks(plan: sdlcs.Plan, task: sdlcs.Task, kappa: np.ndarray) -> np.ndarray:
    """Φ(−(b − a'x̄_k)/κ) of every state inequality of ``task``, from the plan's trajectory alone."""
    ineq = task.inequalities()
    s = ineq.b - np.einsum("lj,lj->l", ineq.a, plan.x[ineq.k])
    with np.errstate(divide="ignore"):
        return np.where(kappa > 0, norm.sf(s / np.where(kappa > 0, kappa, 1.0)), np.where(s >= -1e-9, 0.0, 1.0))


def test_tail_chords_are_conservative():
    a, r = risk_grid(0.243)
    assert np.all(np.diff(a) > 0) and np.isclose(r[0], 0.243)
    slope = np.diff(r) / np.diff(a)
    al = np.linspace(a[0], a[-1], 2001)
    charged = np.max(r[None, :-1] + slope[None, :] * (al[:, None] - a[None, :-1]), axis=1)
    true = norm.sf(al)
    assert np.all(charged >= true * (1 - 1e-12))
    assert np.max(charged / true) < 1.2          # the grid's ratio 1.5 costs at most a few tens of per cent


@pytest.fixture(scope="module")
def dual_joint():
    """The dual manipulators at Δ = 0.3 (paper propagation): the uniform plan, the joint model and its plan."""
    p = get_preset("dual_manipulators")
    task = p.task.with_delta(0.3)
    uni = sdlcs.solve(p.system, task, method="miqpcc")
    c = sdlcs.compile(p.system, task, "miqpcc", allocation="joint")
    plan = solve_compiled(c, None, sdlcs.SolverSettings())
    return p, task, uni, c, plan


def test_joint_allocation_plan_meets_its_budget_and_beats_the_uniform_split(dual_joint):
    p, task, uni, c, plan = dual_joint
    info = plan.info["allocation"]
    B = task.delta - c.margins.theta * np.count_nonzero(c.margins.psi > 0)
    assert np.isclose(info["budget"], B)
    risks = _row_risks(plan, task, c.margins.kappa)
    assert risks.sum() <= B * (1 + 1e-6)
    assert np.isclose(info["state_risk"], risks.sum(), rtol=1e-3, atol=1e-9)
    # the uniform split gives these rows Δ Σ shares < B, so the joint optimum is no dearer
    assert task.delta * task.inequalities().share.sum() < B
    assert plan.objective <= uni.objective * (1 + 1e-6)
    # the plan's task carries its own shares; its margins are met by its trajectory
    assert np.isclose(plan.task.inequalities().share.sum() * task.delta, info["state_risk"], rtol=1e-6)
    chk = allocation_of(c, plan.point)
    assert chk.ok and chk.total <= chk.budget


def test_allocation_rejects_a_point_over_budget_and_bad_options(dual_joint):
    p, task, uni, c, plan = dual_joint
    v = np.array(plan.point, float)
    # move the terminal box position past its upper bound: that row alone then needs risk > 1/2
    xb = c.problem.layout["x"]
    x = v[xb.offset:xb.offset + int(np.prod(xb.shape))].reshape(xb.shape)
    x[-1, 0] = 0.011
    v[xb.offset:xb.offset + x.size] = x.ravel()
    chk = allocation_of(c, v)
    assert not chk.ok and chk.total > 0.5
    with pytest.raises(VerificationError, match="budget"):
        c.plan_margins(v)
    with pytest.raises(TaskError, match="allocation must be one of"):
        sdlcs.compile(p.system, task, "miqpcc", allocation="optimal")
    with pytest.raises(TaskError, match="no joint allocation"):
        allocation_of(sdlcs.compile(p.system, task, "miqpcc"), uni.point)


@pytest.mark.parametrize("m, s, f", [(0.3, 1.0, 2.0), (-0.5, 0.2, 0.5), (0.0, 3.0, 1.0), (1.0, 0.8, 10.0)])
def test_one_sided_moments_against_quadrature_and_stein(m, s, f):
    mean, var, p = one_sided_moments(np.array([m]), np.array([s]), np.array([f]))
    dens = lambda w: norm.pdf(w, m, s)  # noqa: E731
    e1 = integrate.quad(lambda w: (-w / f) * dens(w), -np.inf, 0.0)[0]
    e2 = integrate.quad(lambda w: (w / f) ** 2 * dens(w), -np.inf, 0.0)[0]
    assert np.isclose(mean[0], e1, rtol=1e-7, atol=1e-12)
    assert np.isclose(var[0], e2 - e1 ** 2, rtol=1e-6, atol=1e-12)
    assert np.isclose(p[0], norm.cdf(0.0, m, s))
    # Cov(ζ, r) = −(p/f) Cov(ζ, w) for ζ jointly Gaussian with w: a fixed-seed sample
    rng = np.random.default_rng(17)
    n = 400_000
    zeta = rng.standard_normal(n)
    w = m + s * (0.6 * zeta + 0.8 * rng.standard_normal(n))
    r = np.maximum(0.0, -w) / f
    c_hat = np.cov(zeta, r)[0, 1]
    se = np.std((zeta - zeta.mean()) * (r - r.mean())) / np.sqrt(n)
    assert abs(c_hat - (-(p[0] / f) * 0.6 * s)) < 5 * se + 1e-12


def _clopper_pearson(k: int, n: int, conf: float = 0.99) -> tuple[float, float]:
    a = 1 - conf
    lo = 0.0 if k == 0 else float(beta_dist.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta_dist.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


@pytest.mark.slow
def test_dual_manipulators_get_a_mode_aware_plan_with_the_joint_allocation(tmp_path, capsys):
    """Round 1 found no mode-aware plan at any Δ of Table III.  ``sdlcs solve dual_manipulators
    --propagation mode-aware --allocation joint --closure exact`` gives one at Δ = 0.3, verified
    against its own modes' margins and allocation (re-checked here from its trajectory), and
    both replays meet Δ (exact Clopper-Pearson bounds, fixed seeds)."""
    import json

    from sdlcs.cli import main
    from sdlcs.evaluation.montecarlo import evaluate

    p = get_preset("dual_manipulators")
    delta = 0.3
    out = tmp_path / "plan"
    rc = main(["solve", "dual_manipulators", "--delta", str(delta), "--propagation", "mode-aware",
               "--allocation", "joint", "--closure", "exact", "--json", "--out", str(out)])
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0, rec.get("error")
    assert rec["propagation"] == "mode-aware" and rec["objective"] is not None
    plan = sdlcs.Plan.load(rec["out"])
    assert plan.options["propagation"] == "mode-aware" and plan.options["allocation"] == "joint"
    task = p.task.with_delta(delta)
    own = sdlcs.compile(p.system, task, "miqpcc", propagation="mode-aware", reference=plan, allocation="joint",
                        closure="exact")
    # the saved plan has no solver point: re-check its trajectory against its own modes' spread
    shift = own.margins.shift if own.margins.shift is not None else 0.0
    ineq = task.inequalities()
    s_ = ineq.b - np.einsum("lj,lj->l", ineq.a, plan.x[ineq.k]) - shift
    kap = own.margins.kappa
    risks = np.where(kap > 0, norm.sf(s_ / np.where(kap > 0, kap, 1.0)), np.where(s_ >= -1e-9, 0.0, 1.0))
    assert risks.sum() <= own.info["allocation"]["budget"] * (1 + 1e-3)
    for rep, seed in (("exact", 3), ("eps-consistent", 4)):
        ev = evaluate(plan, 4000, seed=seed, replay=rep)
        lo, _ = _clopper_pearson(int(ev.violations), int(ev.samples))
        assert lo <= delta, f"{rep} violation rate {ev.rate:.3f} is above Δ = {delta} beyond its 99 % interval"


def test_cli_rejects_closure_without_mode_aware_and_joint_with_certify(capsys):
    from sdlcs.cli import main

    assert main(["solve", "cartpole", "--closure", "exact"]) == 2
    assert "--closure is an option of --propagation mode-aware" in capsys.readouterr().err
    assert main(["solve", "cartpole", "--allocation", "joint", "--certify"]) == 2
    assert "not supported with --certify" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["miqpcc", "miqpcc-consistent"])
def test_joint_allocation_on_the_cartpole_both_formulations(method):
    """The consistent formulation's phantom-tightened rows carry the quantile term too."""
    p = get_preset("cartpole")
    task = p.task.with_delta(0.1)
    c = sdlcs.compile(p.system, task, method, allocation="joint")
    plan = solve_compiled(c, None, sdlcs.SolverSettings())
    B = c.info["allocation"]["budget"]
    assert np.isclose(B, task.delta - c.margins.theta * np.count_nonzero(c.margins.psi > 0))
    chk = allocation_of(c, plan.point)
    assert chk.ok and chk.total <= B * (1 + 1e-9)
    if method == "miqpcc":       # no phantom tightening: the trajectory alone gives the risks
        assert _row_risks(plan, task, c.margins.kappa).sum() <= B * (1 + 1e-6)
    else:
        assert len(c.info["allocation"]["rows"]) > len(task.inequalities())


def test_certify_and_iterative_allocation_refuse_the_joint_allocation():
    from sdlcs.control.certify import certify
    from sdlcs.control.riskalloc import iterative_risk_allocation

    p = get_preset("cartpole")
    with pytest.raises(TaskError, match="not supported"):
        certify(p.system, p.task, allocation="joint")
    with pytest.raises(TaskError, match="do not combine"):
        iterative_risk_allocation(p.system, p.task, allocation="joint")


def test_joint_fixed_point_starts_from_a_feasible_point_at_the_reference_modes():
    """Iterate 1 of a joint allocation has no point of its own model to start from (the default plan has no
    allocation columns).  The start built at the default plan's modes must be a feasible point of the model
    (checked row by row, not by the solver); the solves from it, with and without the cutoff it gives, must
    reach the cold solve's optimum."""
    from sdlcs.control.modeaware import _start_at_modes

    p = get_preset("cartpole")
    task = p.task.with_delta(0.5)
    paper = sdlcs.solve(p.system, task)
    c = sdlcs.compile(p.system, task, "miqpcc", propagation="mode-aware", reference=paper, allocation="joint",
                      closure="exact")
    prob = c.problem
    assert paper.point.shape != (prob.n,)
    v = _start_at_modes(c, [paper.z])
    assert v is not None and v.shape == (prob.n,)
    scale = np.maximum(1.0, np.abs(prob.b_in))
    assert np.all(prob.A_in @ v - prob.b_in <= 1e-6 * scale)
    assert np.allclose(prob.A_eq @ v, prob.b_eq, atol=1e-6)
    assert np.all(v >= prob.lb - 1e-9) and np.all(v <= prob.ub + 1e-9)
    assert np.array_equal(v[prob.integer], np.round(v[prob.integer]))
    # modes without a feasible point (every contact held in contact mode throughout) are passed over
    ones = np.ones_like(paper.z)
    assert _start_at_modes(c, [ones]) is None
    w = _start_at_modes(c, [ones, paper.z])
    assert w is not None and np.allclose(w, v)
    best = solve_compiled(c, None, sdlcs.SolverSettings(), start=v)
    cold = solve_compiled(c, None, sdlcs.SolverSettings())
    assert np.isclose(best.objective, cold.objective, rtol=1e-5)
    # the model compiled again with the start's cost as the bound LPs' cutoff keeps the cold optimum
    from sdlcs.control.modeaware import _joint_start

    def again(w: np.ndarray, **kw) -> sdlcs.Compiled:
        return sdlcs.compile(p.system, task, "miqpcc", propagation="mode-aware", reference=paper, allocation="joint",
                             closure="exact", start=w, **kw)

    tight, w = _joint_start(c, [paper.z], None, lambda u: again(u, start_is_joint_plan=True))
    assert tight is not c and "cutoff" in tight.info["start"]
    assert tight.info["start"]["cutoff"] >= prob.objective(v) * (1 - 1e-12)
    assert np.isclose(solve_compiled(tight, None, sdlcs.SolverSettings(), start=w).objective, cold.objective,
                      rtol=1e-5)
    # a start the caller does not vouch for as a joint plan gives no cutoff (a point of the loosest model alone
    # may be cheaper than every joint plan)
    n0 = prob.layout["alpha"].offset
    assert "cutoff" not in again(v[:n0]).info["start"]
