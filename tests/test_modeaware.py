"""Mode-aware covariance propagation (docs/modeaware.md) against independent oracles.

- The active set's response K = C_A F_AA⁻¹ against finite differences of the certified LCP
  solver (coupled blocks included).
- The propagated covariance against Monte Carlo rollouts (exact LCP at every step) of a
  plan that stays in its modes, where the propagation must be exact: each sample variance
  must lie in its chi-square interval, n s² / σ² ~ χ²(n − 1), at a Bonferroni-corrected level,
  for a fixed seed.  The same interval must *reject* eq. (13)'s covariance.
- The fixed point with the binaries, end to end with SCIP.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

import sdlcs
from sdlcs.evaluation.lcp import solve_lcp
from sdlcs.evaluation.montecarlo import evaluate
from sdlcs.model.propagation import active_response, effective_columns, propagate_mode_aware


def _chi2_interval(n: int, sigma2: float, alpha: float) -> tuple[float, float]:
    """The (1 − alpha) interval of the unbiased sample variance of n Gaussian samples of variance sigma2."""
    lo, hi = chi2.ppf([alpha / 2, 1 - alpha / 2], n - 1)
    return sigma2 * lo / (n - 1), sigma2 * hi / (n - 1)


def _resting_body(coupling: float = 0.0) -> tuple[sdlcs.SDLCS, sdlcs.Task]:
    """A mass resting on two compliant supports under gravity (both always in contact), with
    additive noise on the state and on the contacts and per-trajectory uncertainty in h.

    x = [height, velocity]; y_i = height + (F λ)_i + h_i; F = [[1/k1, c], [c, 1/k2]] (a
    P-matrix, coupled when c ≠ 0).  The supports carry about m g / 2 each, far above the
    force spread, so no sample ever leaves its modes.
    """
    m, k1, k2, grav, dt = 1.0, 400.0, 250.0, 9.81, 0.02
    F = [[1 / k1, coupling], [coupling, 1 / k2]]
    system = sdlcs.SDLCS.from_continuous(
        Ac=[[0, 1], [0, 0]], Bc=[[0], [1 / m]], Cc=[[0, 0], [1 / m, 1 / m]], gc=[0, -grav],
        D=[[1, 0], [1, 0]], E=[[0], [0]], F=F, h=[0.0, 0.0], dt=dt,
        W=np.diag([1e-8, 4e-6]), V=np.diag([1e-10, 4e-10]), std_h=[6e-5, 4e-5],
        name="resting body", state_names=["height", "velocity"], contact_names=["left", "right"])
    z_eq = -m * grav / (k1 + k2) if coupling == 0.0 else -m * grav / float(np.sum(np.linalg.inv(np.array(F))))
    N = 12
    task = sdlcs.Task(N=N, x0=[z_eq, 0.0], Q=np.zeros((2, 2)), R=[[1.0]], eps=1e-3, M=100, lambda_u=50,
                      u_min=0, u_max=0, psi_model="param", delta=0.2, constraints=[
                          sdlcs.ChanceConstraint([1, 0], lo=-0.1, hi=-0.004, steps=range(N + 1), share=1 / (4 * (N + 1)),
                                                 name="height")])
    return system, task


@pytest.mark.parametrize("coupling", [0.0, 1e-4])
def test_active_response_matches_lcp_finite_differences(coupling):
    """δ(Cλ) = −K D δx for the exact LCP near a point in the interior of its active set."""
    system, task = _resting_body(coupling)
    x = np.asarray(task.x0, float)
    act = np.array([True, True])
    K = active_response(system, act)

    def c_lam(xx: np.ndarray) -> np.ndarray:
        q = system.D @ xx + system.h
        return system.C @ solve_lcp(system.F, q).lam

    dx = np.array([1e-6, 0.0])
    got = (c_lam(x + dx) - c_lam(x - dx)) / 2
    np.testing.assert_allclose(got, -K @ system.D @ dx, rtol=1e-6, atol=1e-15)


def test_effective_columns_of_a_friction_block():
    """The dual manipulators' left-arm force moves the box by the slope of the friction dead zone in the
    planned mode: fully while the box slides (γ, λ+ active: the friction force is fixed at μ m g), not at
    all while it sticks (λ+, λ− active, a singular block answered by least squares)."""
    p = sdlcs.get_preset("dual_manipulators")
    s = p.system
    modes = np.zeros((3, s.nc), bool)
    modes[0, [0, 2, 3]] = True            # sliding
    modes[1, [0, 3, 4]] = True            # sticking
    modes[2, [0]] = True                  # the arm alone
    E = effective_columns(s, modes)
    np.testing.assert_allclose(E[0, :, 0], s.C[:, 0], atol=1e-15)
    np.testing.assert_allclose(E[1, :, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(E[2, :, 0], s.C[:, 0], atol=1e-15)
    # the same slopes from the certified LCP solver, by finite differences in the arm's force
    for k, lam1 in ((0, 8.0), (1, 0.3)):
        def box(l1: float) -> float:
            q = s.F[:, 0] * l1 + s.h
            q[0] = q[1] = 1.0                  # keep the arms' own rows open: λ_1 enters as a given force
            lam = solve_lcp(s.F, q).lam
            return float(s.C[1] @ lam + s.C[1, 0] * l1)
        slope = (box(lam1 + 1e-4) - box(lam1 - 1e-4)) / 2e-4
        assert slope == pytest.approx(E[k, 1, 0], abs=1e-9)


@pytest.fixture(scope="module")
def resting_plan():
    system, task = _resting_body()
    plan = sdlcs.solve(system, task)
    assert np.all(plan.z == 1), "the plan must rest on both supports at every step"
    return system, task, plan


@pytest.mark.parametrize("replay,per_step", [("eps-consistent", False), ("exact", False), ("exact", True)])
def test_mode_aware_covariance_is_exact_on_a_fixed_mode_system(resting_plan, replay, per_step):
    """Sample variances of every state at four steps lie in their chi-square intervals (fixed seed,
    family-wise level 1e-3), and eq. (13)'s covariance is rejected by the same intervals."""
    system, task, plan = resting_plan
    n = 20_000
    ev = evaluate(plan, n, seed=11, replay=replay, per_step_params=per_step)
    assert ev.lcp_unsolved == 0 and ev.rate == 0.0
    spread = propagate_mode_aware(system, task.Sigma0, plan.z, plan.lam, per_step_params=per_step)
    steps = [1, 4, 8, task.N]
    checks = [(k, i) for k in steps for i in range(system.nx)]
    alpha = 1e-3 / len(checks)
    rejected_eq13 = 0
    for k, i in checks:
        lo, hi = _chi2_interval(n, spread.Sigma_x[k, i, i], alpha)
        assert lo <= ev.cov[k, i, i] <= hi, (k, i, ev.cov[k, i, i], spread.Sigma_x[k, i, i])
        lo13, hi13 = _chi2_interval(n, plan.Sigma_x[k, i, i], alpha)
        rejected_eq13 += not (lo13 <= ev.cov[k, i, i] <= hi13)
    assert rejected_eq13 >= len(steps), "eq. (13) should be visibly wrong on a system held by its contacts"


def test_mode_aware_gap_std_is_exact_on_a_fixed_mode_system(resting_plan):
    """ψ of the mode-aware propagation is the std of the gap at the planned forces, y = D x + F λ̄ + h + v:
    checked through its state part, the std of D x_k, by the same chi-square interval."""
    system, task, plan = resting_plan
    n = 20_000
    ev = evaluate(plan, n, seed=12, replay="eps-consistent")
    spread = propagate_mode_aware(system, task.Sigma0, plan.z, plan.lam, psi_model="state")
    for k in (3, task.N - 1):
        d = system.D[0]
        lo, hi = _chi2_interval(n, spread.psi[k, 0] ** 2, 1e-3 / 2)
        assert lo <= d @ ev.cov[k] @ d <= hi


def test_fixed_point_end_to_end_on_the_cartpole():
    """The iteration stops at a plan that meets the margins of its own modes, records its iterations,
    and its Σ_x is the mode-aware one of its own modes."""
    from sdlcs.control.modeaware import mode_aware_of, own_mode_check, solve_mode_aware
    from sdlcs.api import compile as compile_

    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    res = solve_mode_aware(p.system, task, method="miqpcc", max_iter=4)
    plan = res.plan
    assert res.converged and res.iterations[res.chosen].own_ok
    rec = mode_aware_of(plan)
    assert rec["chosen"] == res.chosen and len(rec["iterations"]) == len(res.iterations)
    assert plan.options["propagation"] == "mode-aware"
    own = compile_(p.system, task, "miqpcc", propagation="mode-aware", reference=plan)
    ok, worst, where = own_mode_check(plan, own)
    assert ok, where
    np.testing.assert_allclose(plan.Sigma_x, own.margins.Sigma_x)
    spread = propagate_mode_aware(p.system, task.Sigma0, plan.z, plan.lam, psi_model=task.psi_model)
    np.testing.assert_allclose(plan.Sigma_x, spread.Sigma_x)
    # the paper's plan does not meet its own modes' margins (the wall feeds the cart's noise into the pole)
    assert not res.iterations[0].own_ok


def test_check_only_models_skip_the_bound_lps_and_change_nothing(monkeypatch):
    """The model built only for the last own-mode check has no bound LPs (``bound_rounds=0``),
    and the fixed point is the same as with every model compiled in full (the old behaviour)."""
    import sdlcs.control.modeaware as ma

    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    paper = sdlcs.solve(p.system, task)
    real = ma.compile_problem
    seen: list[int | None] = []

    def record(*args, **kw):
        seen.append(kw.get("bound_rounds"))
        return real(*args, **kw)

    monkeypatch.setattr(ma, "compile_problem", record)
    lazy = ma.solve_mode_aware(p.system, task, method="miqpcc-consistent", initial=paper)
    assert 0 in seen and seen[0] is None       # the models that are solved keep their bound LPs

    def full(*args, **kw):
        kw.pop("bound_rounds", None)
        return real(*args, **kw)

    monkeypatch.setattr(ma, "compile_problem", full)
    eager = ma.solve_mode_aware(p.system, task, method="miqpcc-consistent", initial=paper)
    assert lazy.chosen == eager.chosen and lazy.reason == eager.reason
    assert [(i.objective, i.modes_changed, i.own_ok, i.nodes) for i in lazy.iterations] == \
        [(i.objective, i.modes_changed, i.own_ok, i.nodes) for i in eager.iterations]
    np.testing.assert_array_equal(lazy.plan.z, eager.plan.z)
    np.testing.assert_allclose(lazy.plan.Sigma_x, eager.plan.Sigma_x)


def test_mode_aware_option_errors():
    from sdlcs.errors import TaskError

    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError, match="needs reference="):
        sdlcs.compile(p.system, p.task, "miqpcc", propagation="mode-aware")
    with pytest.raises(TaskError, match="propagation must be one of"):
        sdlcs.compile(p.system, p.task, "miqpcc", propagation="eq13")
    from sdlcs.control.modeaware import solve_mode_aware

    with pytest.raises(TaskError, match="is an option of miqpcc, miqpcc-consistent; got method 'erm'"):
        solve_mode_aware(p.system, p.task, method="erm")
    with pytest.raises(TaskError, match=r"must both be \(N, nc\)"):
        sdlcs.compile(p.system, p.task, "miqpcc", propagation="mode-aware", reference=(np.ones((3, 2)), np.ones((3, 2))))


SOFT_LANDING = Path(__file__).resolve().parents[1] / "examples" / "soft_landing.toml"


def test_cli_mode_aware_solve_and_spread_report(tmp_path, capsys):
    """`solve --propagation mode-aware` records its iterations in the plan file, and `evaluate --spread`
    reports planned against measured std under both replays, with its figure.  On the one-contact
    landing file the planned terminal std of the constrained states is within 20 % of the ε-consistent
    measurement (issue 17's goal), while eq. (13)'s is not."""
    from sdlcs.cli import main
    from sdlcs.plan import Plan

    out = tmp_path / "ma.npz"
    assert main(["solve", str(SOFT_LANDING), "--method", "miqpcc-consistent", "--propagation", "mode-aware",
                 "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["mode_aware"]["converged"]
    plan = Plan.load(out)
    assert plan.info["mode_aware"]["chosen"] == d["mode_aware"]["chosen"]
    assert plan.options["propagation"] == "mode-aware"
    fig = tmp_path / "spread.png"
    assert main(["evaluate", str(out), "--samples", "8192", "--seed", "5", "--spread-plot", str(fig), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["spread"]
    assert fig.stat().st_size > 0
    assert set(rep["measured"]) == {"exact", "eps-consistent"}
    assert [r["state"] for r in rep["terminal"]] == ["height", "velocity"]
    for r in rep["terminal"]:
        assert 0.8 <= r["ratio_eps-consistent"] <= 1.2, r
    # the paper's plan of the same file: eq. (13) misses the spread by far more than 20 %
    paper = tmp_path / "paper.npz"
    assert main(["solve", str(SOFT_LANDING), "--out", str(paper), "--json"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(paper), "--samples", "8192", "--seed", "5", "--spread", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["spread"]
    assert any(not 0.8 <= r["ratio_eps-consistent"] <= 1.2 for r in rep["terminal"])


def test_per_row_certification_scales_only_the_failing_rows():
    """Rule "rows": the rows scaled are exactly those whose tuning violation in candidate 0 exceeds their own
    share (recomputed here from a fresh evaluation on the tuning seed), and every other row keeps the paper's
    margin α κ."""
    from sdlcs.control.certify import certify

    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    seed = 7
    res = certify(p.system, task, rule="rows", samples=2000, tune_samples=2000, max_iter=2, switch=False, seed=seed)
    cert, plan = res.certificate, res.plan
    paper = sdlcs.solve(p.system, task)
    tune_ss = np.random.SeedSequence(seed).spawn(2)[0]
    ev = evaluate(paper, 2000, seed=tune_ss, replay="exact")
    ineq = task.inequalities()
    fail = ev.per_inequality > ineq.share * task.delta
    assert 0 < fail.sum() < len(fail)
    assert cert.tightening["rows_scaled"] == [str(ineq.names[i]) for i in np.flatnonzero(fail)]
    s = cert.tightening["margin_scale"]
    assert s > 1.0
    base = paper.alpha * paper.kappa
    np.testing.assert_allclose(plan.tightening[~fail], base[~fail], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plan.tightening[fail], s * base[fail], rtol=1e-9, atol=1e-12)


def test_consistent_mode_aware_charges_a_forceless_touch_by_its_force():
    """With a mode-aware reference, a bounded contact touched without force is charged its phantom deficit
    through λ (min(λ̄, ȳ/F) <= λ̄) instead of the gap: its tightening columns are λ's, not z's or s's."""
    from sdlcs.formulations.consistent import force_bounded

    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    N, nc = task.N, p.system.nc
    z = np.zeros((N, nc))
    lam = np.zeros((N, nc))
    z[:5, 1] = 1.0                    # wall 2 touched without force at k = 0..4
    z[5:8, 1] = 1.0
    lam[5:8, 1] = 0.02                # and pushed at k = 5..7
    fb = force_bounded(p.system, (z, lam), np.ones(nc, bool), N)
    assert fb[:5, 1].all() and not fb[5:8, 1].any()
    c = sdlcs.compile(p.system, task, "miqpcc-consistent", propagation="mode-aware", reference=(z, lam))
    prob = c.problem
    rows = np.array([nm == "phantom-tightened state chance constraint" for nm in prob.row_names_in])
    A = prob.A_in[rows]
    lay = prob.layout
    col = lambda block, k, i: lay[block].offset + k * nc + i  # noqa: E731
    touched = [col("lam", k, 1) for k in range(5)]
    pushed_z = [col("z", k, 1) for k in range(5, 8)]
    assert abs(A[:, touched]).sum() > 0 and abs(A[:, [col("z", k, 1) for k in range(5)]]).sum() == 0
    assert abs(A[:, [col("s", k, 1) for k in range(5)]]).sum() == 0
    assert abs(A[:, pushed_z]).sum() > 0 and abs(A[:, [col("lam", k, 1) for k in range(5, 8)]]).sum() == 0
