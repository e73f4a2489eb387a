"""The NLP baselines: ERM [13] and the chance complementarity of [14], on IPOPT.

- the ERM closed form E[min(λ, Y)²] against sampling (three digits) and its σ -> 0 limit;
- the algebra of [14]'s deterministic form, and Δ_z < 0.5 forcing λ = 0 (said, not obscure);
- the σ model of the gaps against sampled parameters;
- end-to-end solves of every preset: ERM at β in {1e3, 1e4, 1e5} and [14] at Δ_z = 0.5,
  each a verified plan or a clearly reported non-convergence;
- cross-checks: ERM with β = 0 is the deterministic MIQP; exact complementarity replays
  exactly; non-converged points never become plans.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from scipy.stats import norm

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.errors import ModelTypeError, NoPlanError, TaskError, VerificationError
from sdlcs.solvers.nlp import expected_min_squared
from sdlcs.solvers.base import BACKENDS, SolverResult, SolverSettings, Termination, get_backend
from sdlcs.verify import verify_point

casadi = pytest.importorskip("casadi", reason="the NLP baselines need CasADi: pip install 'sdlcs[baselines]'")

from sdlcs.formulations.ccc_nlp import EmptyContactModeWarning, ccc_bounds  # noqa: E402

PRESETS = ("cartpole", "sliding_box", "dual_manipulators")


# --------------------------------------------------------------------------- ERM closed form
ERM_CASES = [
    (1.0, 0.5, 0.3),
    (0.2, 0.0, 0.1),      # contact: gap mean 0
    (0.0, 0.01, 0.02),    # no force, small gap: E[min(0, Y)²]
    (2.0, 2.0, 0.5),      # λ = μ
    (0.5, -0.3, 0.4),     # negative mean gap
    (50.0, 1e-3, 1e-3),   # large force, tiny σ
    (0.01, 3.0, 1.0),     # open gap, small force
]


def _stratified_normal(n: int, seed: int) -> np.ndarray:
    """n standard normals by stratified sampling of the uniform (one draw per stratum)."""
    rng = np.random.default_rng(seed)
    u = (np.arange(n) + rng.random(n)) / n
    return norm.ppf(u)


@pytest.mark.parametrize("lam,mu,sigma", ERM_CASES)
def test_erm_closed_form_matches_sampling(lam: float, mu: float, sigma: float) -> None:
    cf = float(expected_min_squared(lam, mu, sigma))
    # stratified sampling: three significant digits (in fact far more)
    y = mu + sigma * _stratified_normal(2_000_000, seed=1)
    strat = float(np.mean(np.minimum(lam, y) ** 2))
    assert strat == pytest.approx(cf, rel=1e-3, abs=1e-12)
    # plain Monte Carlo: within 4 standard errors and three digits where the error allows
    rng = np.random.default_rng(2)
    y = rng.normal(mu, sigma, 4_000_000)
    vals = np.minimum(lam, y) ** 2
    mc, se = float(vals.mean()), float(vals.std() / math.sqrt(vals.size))
    assert abs(mc - cf) <= 4 * se + 1e-15, (mc, cf, se)


def test_erm_closed_form_is_the_issue_formula() -> None:
    rng = np.random.default_rng(3)
    lam, mu, sigma = rng.uniform(0, 2, 50), rng.uniform(-1, 2, 50), rng.uniform(0.01, 1, 50)
    pdf = norm.pdf((lam - mu) / sigma) / sigma
    cdf = norm.cdf((lam - mu) / sigma)
    issue = lam ** 2 - sigma ** 2 * (lam + mu) * pdf + (sigma ** 2 + mu ** 2 - lam ** 2) * cdf
    np.testing.assert_allclose(expected_min_squared(lam, mu, sigma), issue, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("lam,mu", [(1.0, 0.5), (0.5, 1.0), (1.0, 1.0), (0.0, 0.3), (0.3, 0.0), (0.0, 0.0)])
def test_erm_sigma_to_zero_is_min_squared(lam: float, mu: float) -> None:
    target = min(lam, mu) ** 2
    assert float(expected_min_squared(lam, mu, 0.0)) == target
    prev = None
    for s in (1e-2, 1e-4, 1e-6, 1e-9, 1e-12, 1e-200):
        e = float(expected_min_squared(lam, mu, s))
        assert np.isfinite(e)
        assert abs(e - target) <= 3 * s * (s + abs(lam) + abs(mu)) + 1e-300
        if prev is not None:
            assert abs(e - target) <= abs(prev - target) + 1e-15  # converges monotonically here
        prev = e


def test_erm_closed_form_is_vectorized_and_nonnegative() -> None:
    rng = np.random.default_rng(4)
    lam = rng.uniform(0, 5, (7, 3))
    mu = rng.normal(0, 2, (7, 3))
    sig = rng.uniform(0, 1, (7, 3))
    sig[0] = 0.0
    e = expected_min_squared(lam, mu, sig)
    assert e.shape == (7, 3) and np.all(e >= -1e-12)
    np.testing.assert_array_equal(e[0], np.minimum(lam[0], mu[0]) ** 2)


def test_casadi_objective_equals_numpy_objective() -> None:
    """The backend's expression of the ERM terms is the closed form of sdlcs.solvers.nlp."""
    p = sdlcs.get_preset("dual_manipulators")
    c = compile_(p.system, p.task, "erm", beta=1e4, init="rollout", erm_pairs="all", sigma_floor=1e-3)
    prob = c.problem
    model = get_backend("ipopt", kind="nlp").build(prob)
    f = casadi.Function("f", [model["nlp"]["x"]], [model["nlp"]["f"]])
    rng = np.random.default_rng(5)
    for _ in range(3):
        v = prob.start + rng.normal(0, 0.05, prob.n)
        v[prob.lam_index] = np.abs(v[prob.lam_index])
        assert float(f(v)) == pytest.approx(prob.objective(v), rel=1e-10, abs=1e-10)
    assert prob.erm(prob.start) > 0


# ------------------------------------------------------------------------ [14]'s algebra
@pytest.mark.parametrize("beta_z,theta_z", [(0.5, 0.5), (0.3, 0.3), (0.7, 0.7), (0.9, 0.6), (0.1, 0.95)])
def test_ccc_deterministic_form_matches_probabilities(beta_z: float, theta_z: float) -> None:
    """ȳ >= −σΦ⁻¹(β_z) ⟺ Pr(y >= 0) >= 1 − β_z;  ȳ <= σΦ⁻¹(θ_z) ⟺ Pr(y <= 0) >= 1 − θ_z."""
    sigma = 0.2
    lo, hi = ccc_bounds(sigma, beta_z, theta_z)
    t = _stratified_normal(1_000_000, seed=6)
    # at the lower bound, Pr(y < 0) is exactly β_z (sampled)
    assert np.mean(lo + sigma * t < 0) == pytest.approx(beta_z, abs=1e-4)
    # at the contact upper bound, Pr(y <= 0) is exactly 1 − θ_z
    assert np.mean(hi + sigma * t <= 0) == pytest.approx(1 - theta_z, abs=1e-4)
    # the contact band is non-empty iff β_z + θ_z >= 1
    assert (lo <= hi + 1e-15) == (beta_z + theta_z >= 1 - 1e-12)


def test_ccc_at_half_is_plain_complementarity() -> None:
    lo, hi = ccc_bounds(np.array([0.0, 1e-3, 5.0]), 0.5, 0.5)
    np.testing.assert_allclose(lo, 0.0, atol=1e-15)
    np.testing.assert_allclose(hi, 0.0, atol=1e-15)
    p = sdlcs.get_preset("sliding_box")
    c = compile_(p.system, p.task, "ccc-nlp", delta_z=0.5, init="rollout")
    prob = c.problem
    np.testing.assert_allclose(prob.comp_shift, 0.0, atol=1e-15)
    np.testing.assert_allclose(prob.comp_shift_sigma, 0.0, atol=1e-15)
    np.testing.assert_allclose(prob.lb[prob.gap_index], 0.0, atol=1e-15)
    assert prob.comp.all()


def test_ccc_below_half_forces_lambda_zero_and_says_so() -> None:
    p = sdlcs.get_preset("sliding_box")
    with pytest.warns(EmptyContactModeWarning, match="forced to 0"):
        c = compile_(p.system, p.task, "ccc-nlp", delta_z=0.3, init="rollout")
    prob = c.problem
    forced = c.info["forced_zero_pairs"]
    gamma = p.system.contact_names.index("gamma")
    assert len(forced) == p.task.N and all(i == gamma for _, i in forced)
    assert np.all(prob.ub[prob.lam_index[gamma::p.system.nc]] == 0.0)
    # with γ forced to 0 the box cannot stop: the solve fails, and the error names the reason
    r = get_backend("ipopt", kind="nlp").solve(prob, SolverSettings())
    assert not r.has_solution
    with pytest.raises(NoPlanError, match=r"Δ_z = 0.3.*forced to 0.*Remark 1"):
        plan_from_result(c, r)


def test_ccc_above_half_is_a_band() -> None:
    p = sdlcs.get_preset("cartpole")
    with warnings.catch_warnings():
        warnings.simplefilter("error", EmptyContactModeWarning)
        c = compile_(p.system, p.task, "ccc-nlp", delta_z=0.7, init="rollout")
    prob = c.problem
    assert np.all(prob.comp_shift_sigma[prob.sigma.uncertain] == pytest.approx(norm.ppf(0.7)))
    assert np.all(prob.gap_lo_sigma[prob.sigma.uncertain] == pytest.approx(-norm.ppf(0.7)))
    plan = sdlcs.api.solve_compiled(c)
    assert plan.status == "optimal"


@pytest.mark.parametrize("bad", [0.0, 1.0, 1.5, -0.1, (0.5,), (0.2, 0.3, 0.4)])
def test_ccc_rejects_bad_delta_z(bad) -> None:
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError):
        compile_(p.system, p.task, "ccc-nlp", delta_z=bad, init="rollout")
    with pytest.raises(ModelTypeError):
        compile_(p.system, p.task, "ccc-nlp", delta_z="half", init="rollout")


# ------------------------------------------------------------------------------- σ model
@pytest.mark.parametrize("name", PRESETS)
def test_gap_std_matches_sampled_parameters(name: str) -> None:
    """σ of ȳ (parametric + V) against y sampled from the system's own uncertainty model."""
    p = sdlcs.get_preset(name)
    s = p.system
    c = compile_(s, p.task, "erm", init="rollout")
    prob = c.problem
    rng = np.random.default_rng(7)
    lam = rng.uniform(0, 2, s.nc)
    v = prob.start.copy()
    v[prob.lam_index[:s.nc]] = lam   # step k = 0
    sig = prob.sigma.value(v)[:s.nc]
    draws, stds = s.uncertain_entries()
    S = 200_000
    y = np.tile(s.F @ lam + s.h, (S, 1))
    pos = 0
    for d in draws:
        xi = rng.standard_normal(S)
        for e in d:
            if e[0] == "F":
                y[:, e[1]] += stds[pos] * xi * lam[e[2]]
            elif e[0] == "h":
                y[:, e[1]] += stds[pos] * xi
            pos += 1
    if np.any(s.V):
        y += rng.multivariate_normal(np.zeros(s.nc), s.V, S)
    emp = y.std(axis=0)
    floor = prob.sigma.floor
    np.testing.assert_allclose(sig, np.sqrt(emp ** 2 + floor ** 2), rtol=2e-2, atol=2 * floor)
    assert np.array_equal(prob.sigma.uncertain[:s.nc], emp > 1e-9)


def test_gap_std_wc_is_constant() -> None:
    p = sdlcs.get_preset("cartpole")
    c = compile_(p.system, p.task, "erm", sigma="wc", init="rollout")
    sg = c.problem.sigma
    assert sg.S.shape[0] == 0 and not sg.depends_on_v.any()
    _, _, _, lam_wc = p.task.bounds(p.system)
    np.testing.assert_allclose(sg.value(np.zeros(c.problem.n))[:2], np.sqrt((1e-5 * lam_wc) ** 2 + sg.floor ** 2))


# --------------------------------------------------------------------- end-to-end solves
class _DetPlans:
    """The deterministic MIQP plan of each preset (the default initial guess), built on first use.

    Uses the session cache of ``conftest.reference_solve``, so the full suite solves each once.
    """

    def __init__(self, solved) -> None:
        self._solved = solved
        self._plans: dict[str, sdlcs.Plan] = {}

    def __getitem__(self, name: str) -> sdlcs.Plan:
        if name not in self._plans:
            c, r = self._solved(name, None)
            self._plans[name] = plan_from_result(c, r)
        return self._plans[name]


@pytest.fixture(scope="module")
def det_plans(solved):
    return _DetPlans(solved)


# The deterministic MIQP of the dual manipulators takes about a minute with SCIP, so the fast
# suite starts that preset from the nominal rollout; the default initial guess runs under -m slow.
E2E = [pytest.param(name, "erm", {"beta": b}, "deterministic", id=f"{name}-erm-{b:g}")
       for name in ("cartpole", "sliding_box") for b in (1e3, 1e4, 1e5)]
E2E += [pytest.param(name, "ccc-nlp", {"delta_z": 0.5}, "deterministic", id=f"{name}-ccc-0.5")
        for name in ("cartpole", "sliding_box")]
E2E += [pytest.param("dual_manipulators", "erm", {"beta": b}, "rollout", id=f"dual_manipulators-erm-{b:g}-rollout")
        for b in (1e3, 1e4, 1e5)]
E2E += [pytest.param("dual_manipulators", "ccc-nlp", {"delta_z": 0.5}, "rollout", id="dual_manipulators-ccc-0.5-rollout")]
E2E += [pytest.param("dual_manipulators", "erm", {"beta": b}, "deterministic", id=f"dual_manipulators-erm-{b:g}",
                     marks=pytest.mark.slow) for b in (1e3, 1e4, 1e5)]
E2E += [pytest.param("dual_manipulators", "ccc-nlp", {"delta_z": 0.5}, "deterministic",
                     id="dual_manipulators-ccc-0.5", marks=pytest.mark.slow)]


@pytest.mark.parametrize("name,method,opts,init", E2E)
def test_every_preset_solves(name: str, method: str, opts: dict, init: str, det_plans) -> None:
    p = sdlcs.get_preset(name)
    c = compile_(p.system, p.task, method, init=det_plans[name] if init == "deterministic" else init, **opts)
    assert c.kind == "nlp"
    r = get_backend("ipopt", kind="nlp").solve(c.problem, SolverSettings())
    if not r.has_solution:  # a non-convergence must be reported as such, never as a plan
        assert r.termination is not Termination.OPTIMAL
        with pytest.raises(NoPlanError, match="IPOPT"):
            plan_from_result(c, r)
        pytest.fail(f"{name} {method} {opts}: {r.message}")
    plan = plan_from_result(c, r)
    info = plan.info
    assert plan.method == method and plan.solver == "ipopt"
    assert plan.status == "optimal" and info["ipopt_status"] == "Solve_Succeeded" and info["converged"]
    assert info["iterations"] == plan.nodes > 0 and info["homotopy_steps"] == len(info["homotopy"]) >= 2
    assert plan.solve_time > 0 and plan.build_time > 0
    s_final = c.problem.relaxation.s_final
    assert info["complementarity_residual"] <= s_final + c.problem.relaxation.comp_tol
    assert plan.verification["complementarity residual"] == pytest.approx(info["complementarity_residual"])
    assert np.isnan(plan.bound) and not np.isfinite(plan.gap)
    # no covariance, no tightening: the baselines impose the constraints on the mean
    assert not np.any(plan.Sigma_x) and not np.any(plan.tightening)
    assert plan.objective == pytest.approx(info["task_cost"] + info["erm_cost"], rel=1e-9)
    if method == "erm":
        # the ε-form is the deterministic twin's set: the plan is feasible for that MIQP
        beta = opts["beta"]
        assert info["erm_cost"] > 0 and c.problem.erm_weight.max() == beta
        zc = (plan.y <= p.task.eps + 1e-7).astype(float)
        twin = compile_(p.system, p.task, "deterministic")
        ver = verify_point(p.system, p.task, twin.margins, {"x": plan.x, "u": plan.u, "lam": plan.lam, "z": zc},
                           tol=1e-6)
        assert ver.ok, ver.worst
        if init == "deterministic":  # and so it cannot beat that MIQP's global optimum
            assert info["task_cost"] >= det_plans[name].objective * (1 - 1e-6) - 1e-9


def test_erm_with_zero_beta_is_the_deterministic_miqp(det_plans) -> None:
    for name in ("cartpole", "sliding_box"):
        p = sdlcs.get_preset(name)
        det = det_plans[name].objective
        for init in ("rollout", det_plans[name]):
            plan = sdlcs.solve(p.system, p.task, method="erm", beta=0.0, init=init)
            assert plan.objective >= det * (1 - 1e-6)
            if init != "rollout":
                assert plan.objective == pytest.approx(det, rel=1e-5)


def test_exact_complementarity_replays_exactly(det_plans) -> None:
    """[14] at Δ_z = 0.5 is exact complementarity: the nominal exact-LCP rollout is the plan."""
    from sdlcs.evaluation.lcp import solve_lcp

    p = sdlcs.get_preset("cartpole")  # F is a P-matrix: the LCP solution is unique
    s = p.system
    plan = sdlcs.solve(s, p.task, method="ccc-nlp", delta_z=0.5, init=det_plans["cartpole"])
    assert plan.info["polish"]["accepted"]
    x = np.array(p.task.x0, float)
    for k in range(p.task.N):
        res = solve_lcp(s.F, s.D @ x + s.E @ plan.u[k] + s.h)
        assert res.solved
        np.testing.assert_allclose(res.lam, plan.lam[k], atol=1e-6)
        x = s.A @ x + s.B @ plan.u[k] + s.C @ res.lam + s.g
    np.testing.assert_allclose(x, plan.x[-1], atol=1e-6)


def test_default_init_is_the_deterministic_plan_and_is_cached() -> None:
    p = sdlcs.get_preset("cartpole")
    c1 = compile_(p.system, p.task, "erm", beta=1e4)
    c2 = compile_(p.system, p.task, "erm", beta=1e5)
    assert c1.info["init"] == "deterministic" and c2.info["init_cached"]
    det = sdlcs.solve(p.system, p.task, method="deterministic")
    np.testing.assert_allclose(c1.problem.extract(c1.problem.start)["u"], det.u, atol=1e-7)


def test_rollout_init_is_a_nominal_exact_rollout() -> None:
    p = sdlcs.get_preset("sliding_box")
    c = compile_(p.system, p.task, "erm", init="rollout")
    g = c.problem.extract(c.problem.start)
    assert c.info["init"] == "rollout"
    np.testing.assert_array_equal(g["u"], 0.0)
    res = c.problem.residuals(c.problem.start)
    assert res["eq"] < 1e-12   # the rollout satisfies the dynamics and the gap rows


# ---------------------------------------------------------------- failures are reported
@pytest.fixture(scope="module")
def box_compiled():
    p = sdlcs.get_preset("sliding_box")
    return compile_(p.system, p.task, "erm", beta=1e4, init="rollout")


def test_ipopt_drops_the_miqp_search_options(box_compiled) -> None:
    """Options of sdlcs's MIQP search rules (one settings object may serve every method) are
    not IPOPT options: dropped, while IPOPT's own still apply."""
    from sdlcs.solvers.base import SEARCH_OPTIONS

    opts = {"sdlcs/race_roots": 0, "sdlcs/search_nodes": 0, "sdlcs/refined_params": {}, "max_iter": 3}
    assert set(opts) - {"max_iter"} <= set(SEARCH_OPTIONS)
    r = get_backend("ipopt", kind="nlp").solve(box_compiled.problem, SolverSettings(options=opts))
    assert "Maximum_Iterations_Exceeded" in r.message              # max_iter reached IPOPT


def test_non_convergence_is_reported(box_compiled) -> None:
    r = get_backend("ipopt", kind="nlp").solve(box_compiled.problem, SolverSettings(options={"max_iter": 3}))
    assert r.termination is Termination.ERROR and r.x is None
    assert "did not converge" in r.message and "Maximum_Iterations_Exceeded" in r.message
    assert not r.info["converged"] and "last_iterate" in r.info
    with pytest.raises(NoPlanError, match="did not converge") as e:
        plan_from_result(box_compiled, r)
    assert e.value.result is r


def test_time_limit_is_reported(box_compiled) -> None:
    r = get_backend("ipopt", kind="nlp").solve(box_compiled.problem, SolverSettings(time_limit=1e-3))
    assert r.termination is Termination.TIME_LIMIT_NO_INCUMBENT
    with pytest.raises(NoPlanError, match="time limit"):
        plan_from_result(box_compiled, r)


def test_a_relaxed_point_is_not_passed_off_as_a_plan(box_compiled) -> None:
    prob = box_compiled.problem
    r = get_backend("ipopt", kind="nlp").solve(prob, SolverSettings())
    assert r.termination is Termination.OPTIMAL
    # the same problem stopped at s = 1e-2: feasible, but complementarity only to 1e-2
    loose = type(prob)(**{**prob.__dict__, "relaxation": type(prob.relaxation)("scholtes", (1e-2,), polish=False)})
    rl = get_backend("ipopt", kind="nlp").solve(loose, SolverSettings())
    assert rl.info["complementarity_residual"] > 1e-4
    fake = SolverResult(Termination.OPTIMAL, rl.x, rl.objective, float("nan"), float("inf"), rl.nodes, 0.0, 0.0,
                        "ipopt", r.solver_version, info=rl.info)
    with pytest.raises(VerificationError, match="complementarity"):
        plan_from_result(box_compiled, fake)
    ok, viol, worst = prob.check(rl.x)
    assert not ok and "complementarity" in worst and viol["complementarity residual"] > viol["complementarity allowed"]
    # a broken gap row is caught too
    bad = r.x.copy()
    bad[prob.gap_index[0]] += 1e-3
    ok, _, worst = prob.check(bad)
    assert not ok and "linear equalities" in worst


# ------------------------------------------------------------------- API, CLI, plan files
def test_backend_registry() -> None:
    assert BACKENDS["ipopt"] == "sdlcs.solvers.ipopt:IpoptBackend"
    b = get_backend("ipopt", kind="nlp")
    assert b.kinds == ("nlp",) and "IPOPT 3." in b.version() and "open source" in b.license_state()
    assert "sdlcs[baselines]" in b.install_hint
    with pytest.raises(TaskError, match="ipopt"):
        get_backend("scip", kind="nlp")
    with pytest.raises(TaskError):
        get_backend("ipopt", kind="miqp")


def test_options_are_validated() -> None:
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError, match="did you mean 'beta'"):
        compile_(p.system, p.task, "erm", betta=1.0, init="rollout")
    with pytest.raises(TaskError, match="init"):
        compile_(p.system, p.task, "erm", init="warm")
    with pytest.raises(TaskError, match="beta"):
        compile_(p.system, p.task, "erm", beta=-1.0, init="rollout")
    with pytest.raises(TaskError, match="complementarity"):
        compile_(p.system, p.task, "erm", complementarity="loose", init="rollout")
    with pytest.raises(TaskError):
        compile_(p.system, p.task, "ccc-nlp", complementarity="eps", init="rollout")


def test_state_constraint_selection(det_plans) -> None:
    p = sdlcs.get_preset("cartpole")
    n_all = len(p.task.inequalities())
    c = compile_(p.system, p.task, "erm", state_constraints="terminal", init="rollout")
    assert c.problem.A_in.shape[0] == len(c.margins.ineq) == int((p.task.inequalities().k == p.task.N).sum()) < n_all
    c0 = compile_(p.system, p.task, "erm", state_constraints="none", init="rollout")
    assert c0.problem.A_in.shape[0] == 0


def test_plan_roundtrip(tmp_path, det_plans) -> None:
    p = sdlcs.get_preset("sliding_box")
    plan = sdlcs.solve(p.system, p.task, method="ccc-nlp", delta_z=0.5, init=det_plans["sliding_box"])
    path = plan.save(tmp_path / "ccc")
    back = sdlcs.Plan.load(path)
    assert back.method == "ccc-nlp" and back.info["ipopt_status"] == "Solve_Succeeded"
    np.testing.assert_array_equal(back.lam, plan.lam)
    man = json.loads(path.with_suffix(".json").read_text())
    assert man["info"]["homotopy_steps"] == plan.info["homotopy_steps"]


def test_cli_end_to_end(capsys) -> None:
    from sdlcs.cli import main

    assert main(["solve", "cartpole", "--method", "erm", "--beta", "1e4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["method"] == "erm" and out["status"] == "optimal" and out["solver"] == "ipopt"
    assert out["n_binaries"] == 0 and out["solve_time"] > 0
    with pytest.warns(EmptyContactModeWarning):
        rc = main(["solve", "sliding_box", "--method", "ccc-nlp", "--delta-z", "0.3", "--json"])
    assert rc == 1
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "forced to 0" in out["error"]
    assert main(["solve", "sliding_box", "--method", "ccc-nlp", "--delta-z", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["status"] == "optimal"
