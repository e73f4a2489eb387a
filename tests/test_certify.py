"""Certified plans (sdlcs.control.certify) and the consistent formulation (sdlcs.formulations.consistent)."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from scipy.stats import beta

import sdlcs
from sdlcs.control.certify import Certificate, CertifiedPlan, certificate_of, certify, upper_bound
from sdlcs.cli import main
from sdlcs.errors import TaskError
from sdlcs.formulations.consistent import isolated_contacts, phantom_coefficients, phantom_tightening
from sdlcs.evaluation.lcp import solve_lcp_batch
from sdlcs.evaluation.montecarlo import evaluate
from sdlcs.plan import Plan
from sdlcs.verify import verify_point


@functools.lru_cache(maxsize=None)
def consistent_plan(name: str, delta: float) -> Plan:
    p = sdlcs.get_preset(name)
    return sdlcs.solve(p.system, p.task, delta=delta, method="miqpcc-consistent")


# ----------------------------------------------------------------------------- bounds
def test_upper_bound_is_the_one_sided_clopper_pearson_limit():
    assert upper_bound(0, 1000, 0.95) == pytest.approx(1 - 0.05 ** (1 / 1000), rel=1e-9)
    assert upper_bound(37, 1000, 0.95) == pytest.approx(beta.ppf(0.95, 38, 963))
    assert upper_bound(1000, 1000) == 1.0
    assert upper_bound(10, 1000, 0.99) > upper_bound(10, 1000, 0.95) > 10 / 1000


# ------------------------------------------------------------------ consistent formulation
def test_isolated_contacts_of_the_presets():
    assert isolated_contacts(sdlcs.get_preset("cartpole").system).tolist() == [True, True]
    assert not isolated_contacts(sdlcs.get_preset("sliding_box").system).any()
    assert isolated_contacts(sdlcs.get_preset("dual_manipulators").system).tolist() == [True, True, False, False, False]


def test_phantom_coefficients_are_signed_propagated_sensitivities():
    s = sdlcs.get_preset("cartpole").system
    N = 3
    bounds = np.ones((N, s.nc))
    a = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]])   # x2 <= b and -x2 <= b at k = 3
    c = phantom_coefficients(s, np.array([3, 3]), a, bounds)
    for l in range(2):
        for j in range(3):
            coef = a[l] @ np.linalg.matrix_power(s.A, 2 - j) @ s.C
            assert np.allclose(c[l, j], np.maximum(0.0, -coef))
    # wall 2 pushes the pole angle down (through the pole rate, one step later): a missing
    # force can only raise x2
    assert np.all(c[0, :2, 1] > 0) and np.all(c[:, 2] == 0) and np.all(c[1, :, 1] == 0)


def test_consistent_rejects_bounding_a_coupled_contact():
    p = sdlcs.get_preset("sliding_box")
    with pytest.raises(TaskError, match="off-diagonal"):
        sdlcs.compile(p.system, p.task, "miqpcc-consistent", bound_contacts=[0])
    with pytest.raises(TaskError, match="slack"):
        sdlcs.compile(p.system, p.task, "miqpcc-consistent", slack=-1.0)


def test_consistent_plan_keeps_the_paper_conditions_and_its_own():
    plan = consistent_plan("cartpole", 0.1)
    p = sdlcs.get_preset("cartpole")
    c = sdlcs.compile(p.system, p.task.with_delta(0.1), "miqpcc")
    ver = verify_point(p.system, plan.task, c.margins, {"x": plan.x, "u": plan.u, "lam": plan.lam, "z": plan.z})
    assert ver.ok, ver.worst
    # in contact the gap stays within the slack room ε − ζψ and at least ζψ
    zc = plan.z > 0.5
    assert np.all(plan.y[zc] >= plan.zeta * plan.psi[zc] - 1e-9)


def test_phantom_force_bound_holds_step_by_step():
    """At the plan's own state the exact force of an isolated contact lies in [λ̄ − ȳ/F_ii, λ̄]."""
    for name, delta in (("cartpole", 0.1),):
        plan = consistent_plan(name, delta)
        s = plan.system
        iso = isolated_contacts(s)
        q = plan.x[:-1] @ s.D.T + plan.u @ s.E.T + s.h
        r = solve_lcp_batch(s.F, q, prefer=plan.lam > 1e-9)
        dev = (r.lam - plan.lam)[:, iso]
        gap = np.where(plan.z > 0.5, plan.y, 0.0)[:, iso] / np.diag(s.F)[iso]
        assert np.all(dev <= 1e-6) and np.all(dev >= -gap - 1e-6)


def test_noise_free_exact_replay_stays_within_the_reserved_tightening():
    """Without noise, the exact-LCP rollout of a consistent plan drifts by less than its phantom tightening."""
    plan = consistent_plan("cartpole", 0.1)
    s = plan.system
    x = plan.x[0].copy()
    X = [x.copy()]
    for k in range(plan.N):
        q = s.D @ x + s.E @ plan.u[k] + s.h
        lam = solve_lcp_batch(s.F, q[None, :]).lam[0]
        x = s.A @ x + s.B @ plan.u[k] + s.C @ lam + s.g
        X.append(x.copy())
    X = np.array(X)
    ineq = plan.task.inequalities()
    shift = np.einsum("lj,lj->l", ineq.a, X[ineq.k] - plan.x[ineq.k])
    assert np.all(shift <= phantom_tightening(plan) + 1e-9)
    assert np.all(np.einsum("lj,lj->l", ineq.a, X[ineq.k]) <= ineq.b)


def test_consistent_cartpole_meets_the_budget_under_exact_replay():
    """The paper's plan violates with probability 1 under the exact LCP; the consistent one does not."""
    p = sdlcs.get_preset("cartpole")
    paper = sdlcs.solve(p.system, p.task, delta=0.1)
    assert evaluate(paper, 500, seed=1).rate == 1.0
    ev = evaluate(consistent_plan("cartpole", 0.1), 4000, seed=1)
    assert ev.ci_high <= 0.1


# ------------------------------------------------------------------------- certify
@functools.lru_cache(maxsize=None)
def certified_cartpole() -> CertifiedPlan:
    p = sdlcs.get_preset("cartpole")
    return certify(p.system, p.task, delta=0.1, samples=6000, tune_samples=2000, max_iter=5, seed=11)


def test_certify_end_to_end_on_the_cartpole(tmp_path):
    res = certified_cartpole()
    plan, cert = res.plan, res.certificate
    assert isinstance(cert, Certificate) and res.certified == cert.certified
    assert certificate_of(plan) == cert  # the plan carries it for its manifest
    assert cert.certified and cert.bound <= 0.1 and cert.samples == 6000
    assert cert.tightening["switched"] and plan.method == "miqpcc-consistent"
    assert cert.iterations <= 5 and cert.attempts >= 1
    # fresh samples: the certificate's seed is another child of the root than the tuning seed
    assert cert.seed["entropy"] == cert.tune_seed["entropy"] == 11
    assert cert.seed["spawn_key"] != cert.tune_seed["spawn_key"]
    # the plan is evaluated against the original, untightened task
    assert plan.task.delta == 0.1 and len(plan.task.constraints) == 4
    ev = evaluate(plan, 6000, seed=np.random.SeedSequence(11).spawn(2)[1].spawn(1)[0])
    if cert.attempts == 1:
        assert ev.violations == cert.violations  # the certificate is reproducible from its seed
    # the certificate survives save/load
    back = Plan.load(plan.save(tmp_path / "cert.npz"))
    assert certificate_of(back).to_dict()["bound"] == pytest.approx(cert.bound)
    assert "CERTIFIED" in "\n".join(cert.lines())


def test_certify_history_brackets_the_chosen_scale():
    cert = certified_cartpole().certificate
    cands = [h for h in cert.history if "iteration" in h]
    assert cands[0]["method"] == "miqpcc" and not cands[0]["passed"]
    chosen = cert.tightening["margin_scale"]
    passing = [h["margin_scale"] for h in cands if h["passed"] and h["method"] == cert.method]
    assert chosen in passing
    assert cert.objective == pytest.approx(min(h["objective"] for h in cands if h["passed"]))


def test_lowering_delta_alone_cannot_certify_the_cartpole():
    p = sdlcs.get_preset("cartpole")
    cert = certify(p.system, p.task, delta=0.1, samples=1000, tune_samples=500, max_iter=3, rule="delta",
                   switch=False, seed=3).certificate
    assert not cert.certified and cert.rate == 1.0
    assert all(h.get("tune_rate", 1.0) == 1.0 for h in cert.history if "iteration" in h)


def test_portfolio_searches_both_families_and_keeps_the_cheapest():
    p = sdlcs.get_preset("cartpole")
    res = certify(p.system, p.task, delta=0.1, samples=2000, tune_samples=1000, max_iter=6, switch="portfolio",
                  seed=4)
    plan, cert = res.plan, res.certificate
    cands = [h for h in cert.history if "iteration" in h]
    assert {h["method"] for h in cands} == {"miqpcc", "miqpcc-consistent"}
    assert sum(h["method"] == "miqpcc" for h in cands) <= 3          # at most half of the solves
    assert cert.certified and plan.method == "miqpcc-consistent" and cert.tightening["switched"]
    assert cert.objective == pytest.approx(min(h["objective"] for h in cands if h["passed"]))


def test_certify_validates_its_arguments():
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError):
        certify(p.system, p.task, rule="magic")
    with pytest.raises(TaskError):
        certify(p.system, p.task, samples=0)
    with pytest.raises(TaskError):
        certify(p.system, p.task, confidence=1.0)


def test_cli_solve_certify_prints_and_stores_the_certificate(tmp_path, capsys):
    out = tmp_path / "plan.npz"
    code = main(["solve", "cartpole", "--delta", "0.1", "--certify", "--samples", "2000", "--tune-samples", "1000",
                 "--max-iter", "3", "--json", "--out", str(out)])
    res = json.loads(capsys.readouterr().out)
    cert = res["certificate"]
    for k in ("samples", "seed", "rate", "bound", "confidence", "tightening", "iterations"):
        assert k in cert
    # the verdict and the exit code follow from the counts by the exact binomial bound (an
    # oracle apart from certify's own code: scipy's beta quantile, recomputed here)
    from scipy.stats import beta

    assert cert["samples"] == 2000 and cert["rate"] == cert["violations"] / 2000
    bound = 1.0 if cert["violations"] >= 2000 else beta.ppf(cert["confidence"], cert["violations"] + 1,
                                                            2000 - cert["violations"])
    assert cert["bound"] == pytest.approx(bound, rel=1e-12)
    assert cert["certified"] == (bound <= 0.1) and code == (0 if bound <= 0.1 else 1)
    assert Plan.load(out).info["certificate"]["bound"] == pytest.approx(cert["bound"])
    again = main(["solve", "cartpole", "--delta", "0.1", "--certify", "--samples", "2000", "--tune-samples", "1000",
                  "--max-iter", "3"])
    text = capsys.readouterr().out
    assert again == code  # the same seed: the same certificate, the same exit code
    assert "certificate" in text and "tightening" in text and "cost" in text


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sliding_box", "dual_manipulators"])
def test_certify_other_presets(name):
    p = sdlcs.get_preset(name)
    d = p.table_deltas[1]
    cert = certify(p.system, p.task, delta=d, samples=20000, tune_samples=5000, max_iter=6, seed=5).certificate
    assert cert.certified and cert.bound <= d
