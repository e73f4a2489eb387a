"""Monte Carlo evaluation: determinism, the ε-consistent replay, exact statistics."""

import json

import numpy as np
import pytest
from scipy.stats import beta, binom, norm

import sdlcs
from sdlcs import SDLCS, ChanceConstraint, Task
from sdlcs.api import plan_from_result
from sdlcs.cli import main
from sdlcs.evaluation.montecarlo import BLOCK, Evaluation, clopper_pearson, evaluate


@pytest.fixture(scope="module")
def plans(solved):
    out = {}
    for name, d in (("cartpole", 0.1), ("sliding_box", 0.01), ("dual_manipulators", 0.3)):
        c, r = solved(name, d)
        out[name] = plan_from_result(c, r)
    return out


def quiet(system: SDLCS) -> SDLCS:
    return system.replace(W=None, V=None, std_C=None, std_F=None, std_h=None, shared=())


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators"])
def test_eps_consistent_replay_reproduces_plan_without_noise(plans, name):
    plan = plans[name]
    ev = evaluate(plan, 3, seed=1, replay="eps-consistent", system=quiet(plan.system), keep_trajectories=True)
    assert ev.lcp_unsolved == 0
    np.testing.assert_allclose(ev.trajectories, np.broadcast_to(plan.x, ev.trajectories.shape), atol=1e-9, rtol=0)


def test_exact_replay_differs_from_plan_on_cartpole(plans):
    plan = plans["cartpole"]
    ev = evaluate(plan, 1, seed=0, replay="exact", system=quiet(plan.system), keep_trajectories=True)
    # phantom ε-forces: exact contact does not reproduce the plan, and the terminal bounds fail
    assert np.abs(ev.trajectories[0] - plan.x).max() > 1e-3
    assert ev.violations == 1


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators"])
def test_same_seed_same_numbers_for_any_chunking_and_workers(plans, name):
    plan = plans[name]
    n = BLOCK * 2 + 123
    a = evaluate(plan, n, seed=7, chunk_blocks=1, jobs=1, keep_trajectories=True)
    b = evaluate(plan, n, seed=7, chunk_blocks=2, jobs=2, keep_trajectories=True)
    c = evaluate(plan, n, seed=7, chunk_blocks=5, jobs=1, keep_trajectories=True)
    for other in (b, c):
        np.testing.assert_array_equal(a.trajectories, other.trajectories)
        np.testing.assert_array_equal(a.mean, other.mean)
        np.testing.assert_array_equal(a.cov, other.cov)
        np.testing.assert_array_equal(a.per_inequality, other.per_inequality)
        assert a.violations == other.violations and a.lcp_choices == other.lcp_choices
    d = evaluate(plan, n, seed=8, chunk_blocks=1)
    assert not np.array_equal(a.mean, d.mean)


def test_clopper_pearson_matches_beta_quantiles():
    for k, n in ((0, 100), (3, 100), (50, 100), (100, 100), (17, 1000)):
        lo, hi = clopper_pearson(k, n, 0.95)
        exp_lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
        exp_hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
        assert lo == pytest.approx(exp_lo, abs=1e-10) and hi == pytest.approx(exp_hi, abs=1e-10)


def random_walk_plan(delta=0.2, sigma=0.01, N=10):
    """One state, a contact that is never active, one terminal chance constraint."""
    s = SDLCS(A=[[1.0]], B=[[1.0]], C=[[0.0]], g=[0.0], D=[[0.0]], E=[[0.0]], F=[[1.0]], h=[1.0],
              W=[[sigma ** 2]], name="walk")
    t = Task(N=N, x0=[0.0], Q=[[0.0]], R=[[1.0]], delta=delta, eps=0.01, M=10.0, lambda_u=1.0,
             constraints=[ChanceConstraint([1.0], lo=0.05, steps=[N], share=1.0, name="x")], psi_model="state")
    return sdlcs.solve(s, t)


def test_violation_rate_matches_exact_probability():
    plan = random_walk_plan()
    # the tightened constraint is active, so the true violation probability is exactly known
    sd = np.sqrt(plan.Sigma_x[-1, 0, 0])
    p_true = norm.cdf((0.05 - plan.x[-1, 0]) / sd)
    assert p_true == pytest.approx(0.2, rel=1e-5)  # one-sided, share 1: the risk is Δ itself
    n = 20000
    ev = evaluate(plan, n, seed=123)
    lo, hi = binom.ppf(1e-6, n, p_true), binom.ppf(1 - 1e-6, n, p_true)
    assert lo <= ev.violations <= hi, (ev.violations, lo, hi)
    assert ev.ci_low <= p_true <= ev.ci_high
    # empirical covariance of x_N against eq. (13b)
    assert ev.cov[-1, 0, 0] == pytest.approx(plan.Sigma_x[-1, 0, 0], rel=0.05)


def test_unsolvable_lcp_is_reported_and_counted_as_violation():
    plan = random_walk_plan()
    bad = plan.system.replace(F=[[-1.0]], h=[-1.0])  # 0 <= λ ⊥ -λ - 1 >= 0 has no solution
    ev = evaluate(plan, 50, seed=0, system=bad)
    assert ev.lcp_unsolved == 50 and ev.violations == 50


def test_sliding_box_reports_lcp_choices(plans):
    ev = evaluate(plans["sliding_box"], 500, seed=0)
    assert ev.lcp_choices > 0          # F is not a P-matrix: sticking friction has several vertex solutions
    assert ev.lcp_ambiguous == 0       # ... that all give the same friction force C λ
    assert ev.certificate["comp_max"] < 1e-9


def test_save_load_roundtrip(tmp_path, plans):
    ev = evaluate(plans["cartpole"], 100, seed=3, replay="eps-consistent", keep_trajectories=True)
    path = ev.save(tmp_path / "ev.npz")
    ev2 = Evaluation.load(path)
    assert ev2.summary() == ev.summary()
    np.testing.assert_array_equal(ev2.trajectories, ev.trajectories)


def test_cli_evaluate_json(tmp_path, plans, capsys):
    path = plans["cartpole"].save(tmp_path / "plan.npz")
    assert main(["evaluate", str(path), "--samples", "300", "--seed", "4", "--replay", "eps-consistent", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("violation_rate", "ci_low", "ci_high", "samples", "seed", "replay", "samples_per_second", "lcp_unsolved"):
        assert k in out
    assert out["samples"] == 300 and out["replay"] == "eps-consistent" and out["seed"] == 4
    assert main(["evaluate", str(tmp_path / "nope.npz")]) == 2


# ----------------------------------------------------------------------------- the LCS step
