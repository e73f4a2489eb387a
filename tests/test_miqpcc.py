"""End-to-end: the MIQPCC on every preset at every Δ of Tables I-III, on every installed backend."""

import numpy as np
import pytest

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.errors import InfeasibleTaskError, SolverLicenseError, VerificationError
from sdlcs.solvers.base import BACKENDS, SolverResult, SolverSettings, Termination, get_backend, load_backend
from sdlcs.verify import verify_point

CASES = [(name, d) for name in ("cartpole", "sliding_box", "dual_manipulators")
         for d in (*sdlcs.get_preset(name).table_deltas, None)]


def _id(case):
    return f"{case[0]}-{'det' if case[1] is None else case[1]}"


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_scip_proves_optimality(case, solved):
    c, r = solved(*case)
    assert r.termination is Termination.OPTIMAL, r.message
    assert r.gap <= 1e-6, f"gap {r.gap}"
    plan = plan_from_result(c, r)
    assert plan.status == "optimal"
    assert plan.verification["dynamics (14b)"] < 1e-8


OTHER = [b for b in BACKENDS if b != "scip" and "miqp" in load_backend(b).kinds]


@pytest.mark.parametrize("backend", OTHER)
@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_cross_check_other_backends(backend, case, solved):
    b = load_backend(backend)
    if not b.available():
        pytest.skip(f"{backend} is not installed ({b.install_hint})")
    c, ref = solved(*case)
    try:
        r = b.solve(c.problem, SolverSettings(mip_gap=1e-6))
    except SolverLicenseError as exc:
        pytest.skip(f"{backend} licence refuses {case[0]}: {exc}")
    assert r.termination is Termination.OPTIMAL
    assert r.objective == pytest.approx(ref.objective, rel=1e-5)
    plan_from_result(c, r)


def test_cost_rises_as_delta_falls(solved):
    for name in ("cartpole", "sliding_box"):
        p = sdlcs.get_preset(name)
        objs = [solved(name, d)[1].objective for d in p.table_deltas]
        det = solved(name, None)[1].objective
        assert det <= objs[0] + 1e-9
        assert all(a <= b + 1e-7 * abs(b) for a, b in zip(objs, objs[1:])), objs


def test_full_psi_with_lambda_wc_M_is_caught_by_precheck():
    p = sdlcs.get_preset("cartpole", psi_model="full", lambda_wc=100.0)
    with pytest.raises(InfeasibleTaskError) as e:
        compile_(p.system, p.task.with_delta(0.1))
    err = e.value
    msg = str(err)
    assert "k=0" in msg and "ψ=" in msg and "ε=0.002" in msg
    assert err.delta_min is not None and err.delta_min > 0.5
    assert f"{err.delta_min:.4g}" in msg
    # the named Δ is right: every pair has a mode at delta_min (checked with the lemma directly)
    from sdlcs.formulations.common import interval_gap_bounds, prepare
    from sdlcs.model.risk import lemma_iv1

    m = prepare(p.system, p.task.with_delta(0.1))
    _, yhi = interval_gap_bounds(p.system, p.task, m)
    th_c, th_f = lemma_iv1(p.task.eps, m.psi, np.minimum(yhi, p.task.M))
    share = m.theta / 0.1
    need = np.minimum(th_c, th_f) / share
    assert err.delta_min == pytest.approx(need.max())
    assert {(d["k"], d["i"]) for d in err.details} == set(zip(*np.nonzero(need > 0.1)))


def test_precheck_names_feasible_delta_when_in_range():
    # with the state part of ψ, the pair (k=1, wall 2) must be in contact and needs Δ >~ 6e-4
    p = sdlcs.get_preset("cartpole", psi_model="full", lambda_wc=1.0)
    m_task = p.task.replace(delta=1e-4)
    with pytest.raises(InfeasibleTaskError) as e:
        compile_(p.system, m_task)
    assert e.value.delta_min <= 0.5
    assert f"use Δ >= {e.value.delta_min:.4g}" in str(e.value)
    ok = compile_(p.system, m_task.with_delta(min(0.5, e.value.delta_min * 1.01)))
    assert ok.problem.n > 0


def test_verification_rejects_corrupted_solution(solved):
    c, r = solved("cartpole", 0.1)
    bad = r.x.copy()
    bad[c.problem.layout["u"].slice][3] += 1e-3          # breaks dynamics
    with pytest.raises(VerificationError, match="dynamics"):
        plan_from_result(c, SolverResult(**{**r.__dict__, "x": bad}))
    z = c.problem.extract(r.x)
    # flip a no-contact mode to contact while keeping λ = 0: breaks the gap bound (14i)
    k, i = np.argwhere(z["z"] < 0.5)[0]
    bad2 = r.x.copy()
    bad2[c.problem.layout["z"].offset + k * 2 + i] = 1.0
    with pytest.raises(VerificationError, match="14i"):
        plan_from_result(c, SolverResult(**{**r.__dict__, "x": bad2}))
    # violate a tightened state constraint by moving x̄ without fixing the dynamics check order
    sol = c.problem.extract(r.x)
    sol["x"] = sol["x"] + np.array([0.05, 0, 0, 0])
    v = verify_point(c.system, c.task, c.margins, sol)
    assert not v.ok and v.violations["state chance constraints (14e)"] > 1e-3


def test_the_compiled_verification_and_the_loaders_model_checks_agree(solved):
    # two implementations of the model's residuals: the compiled pass of verify_point (what a
    # solve and the MPC use) and the NumPy checks a plan file is held to on load
    # (sdlcs.verify.model_checks, which keeps Plan.load free of a numba compile); each family
    # must give the same scaled violation on the same (corrupted) points
    from sdlcs.verify import model_checks, scaled_violations

    c, r = solved("sliding_box", 0.1)
    sol = c.problem.extract(r.x)
    rng = np.random.default_rng(3)
    m = c.margins
    for trial in range(6):
        s = {k: np.array(v, float) for k, v in sol.items()}
        if trial:
            key = ("x", "u", "lam")[trial % 3]
            s[key] = s[key] + rng.normal(scale=10.0 ** -rng.integers(2, 6), size=s[key].shape)
        if trial == 5:
            s["u"][0, 0] = np.nan
        v = verify_point(c.system, c.task, m, s)
        viol, _, _ = scaled_violations(model_checks(c.system, c.task, s["x"], s["u"], s["lam"], m.u_min, m.u_max,
                                                    m.lambda_u))
        for name, value in viol.items():
            assert v.violations[name] == pytest.approx(value, rel=1e-9, abs=1e-15), (trial, name)
        assert max(viol.values()) > 0 or trial == 0


def test_a_limit_reports_gap_not_plan():
    # a node limit, not a clock (the same stop on any machine): one node leaves the root's incumbent
    p = sdlcs.get_preset("dual_manipulators")
    c = compile_(p.system, p.task.with_delta(0.4))
    r = get_backend("scip").solve(c.problem, SolverSettings(options={"limits/nodes": 1}))
    assert r.termination is Termination.FEASIBLE and r.message == "SCIP status nodelimit"
    assert r.gap > 1e-6
    plan = plan_from_result(c, r)
    assert plan.status == "feasible" and plan.gap == r.gap
    # without an incumbent the same limit is no plan (the time-limit case of docs/errors.md)
    none = SolverResult(Termination.TIME_LIMIT_NO_INCUMBENT, None, float("nan"), r.bound, float("inf"), 1,
                        r.build_time, r.solve_time, r.solver, r.solver_version, message="SCIP status nodelimit")
    with pytest.raises(sdlcs.NoPlanError):
        plan_from_result(c, none)


def test_infeasible_is_reported():
    p = sdlcs.get_preset("cartpole", u_max=0.5)
    c = compile_(p.system, p.task)
    r = get_backend("scip").solve(c.problem, SolverSettings())
    assert r.termination is Termination.INFEASIBLE
    with pytest.raises(sdlcs.NoPlanError, match="infeasible"):
        plan_from_result(c, r)


def test_compile_is_sparse_and_sized():
    p = sdlcs.get_preset("cartpole")
    c = compile_(p.system, p.task)
    prob = c.problem
    N, nx, nu, nc = 20, 4, 1, 2
    assert prob.n == (N + 1) * nx + N * nu + 2 * N * nc
    assert prob.n_integer == N * nc
    assert prob.A_eq.shape == (N * nx, prob.n)
    assert prob.A_in.shape[0] == 3 * N * nc + len(c.margins.ineq)
    assert prob.A_in.nnz < 0.1 * prob.A_in.shape[0] * prob.n



# --- the reference optima against a second solver (HiGHS) ------------------------------------------

@pytest.mark.parametrize("delta", [0.5, pytest.param(0.4, marks=pytest.mark.slow), 0.3,
                                   pytest.param(0.2, marks=pytest.mark.slow), pytest.param(None, marks=pytest.mark.slow)])
def test_dual_reference_optima_are_attained_on_highs(solved, delta):
    """The dual-manipulator optima of tests/test_formulation_options.py come from SCIP, the solver
    under test.  With SCIP's modes fixed, HiGHS's QP solver (another code) must reach the same
    cost: the reference is attained, and no better point with those modes was missed.

    The other side, that no other modes do better, needs a bound from a second solver: HiGHS's
    outer approximation gives none in useful time on this system (60 s: bound 0, incumbent
    3.7e5 against 3755 at Δ = 0.5), Gurobi's pip licence refuses its 366 variables.  It is
    checked on the cartpole by HiGHS below; on the dual it rests on SCIP (every formulation option
    of tests/test_formulation_options.py must reach it)."""
    from sdlcs.solvers.modesearch import solve_fixed_modes
    from test_formulation_options import REFERENCE

    ref = REFERENCE[("dual_manipulators", delta)]
    c, r = solved("dual_manipulators", delta)
    assert abs(r.objective - ref) <= 1e-6 * ref
    z = np.round(r.x[c.problem.integer])
    v, _ = solve_fixed_modes(c.problem, z)
    assert v is not None
    assert abs(c.problem.objective(v) - ref) <= 1e-6 * ref, (c.problem.objective(v), ref)


@pytest.mark.parametrize("delta", [0.5, 0.1, 0.02, None])
def test_cartpole_reference_optima_on_highs_outer_approximation(delta):
    """A second solver proves the cartpole references: HiGHS's outer approximation (its own
    branch and bound for the bound, fixed-mode QPs for the incumbent) ends optimal at the
    same cost."""
    from sdlcs.solvers.highs import HighsBackend
    from test_formulation_options import REFERENCE

    ref = REFERENCE[("cartpole", delta)]
    p = sdlcs.get_preset("cartpole")
    c = compile_(p.system, p.task if delta is None else p.task.with_delta(delta),
                 "deterministic" if delta is None else "miqpcc")
    r = HighsBackend().solve(c.problem, SolverSettings(mip_gap=1e-6))
    assert r.termination is Termination.OPTIMAL, r.message
    plan_from_result(c, r)
    assert abs(r.objective - ref) <= 2e-6 * ref and r.bound <= ref * (1 + 1e-6), (r.objective, r.bound, ref)


@pytest.mark.slow
def test_highs_outer_approximation_honours_its_time_limit_on_the_dual():
    """Its fixed-mode QPs ran without a limit (minutes on the dual manipulators): the limit is
    now passed on, so a time-limited solve comes back, reported as time-limited, with a gap.

    The limit is far inside the solve: HiGHS now proves this case in 4-5 s on a 2-core machine
    (the models of rounds 11 and 12 of issue 18 alike), so the 10 s limit this test had let it
    finish and the test failed; 0.5 s stops it in its second MILP round."""
    from sdlcs.solvers.highs import HighsBackend

    p = sdlcs.get_preset("dual_manipulators")
    c = compile_(p.system, p.task.with_delta(0.5))
    r = HighsBackend().solve(c.problem, SolverSettings(mip_gap=1e-6, time_limit=0.5))
    assert r.termination in (Termination.FEASIBLE, Termination.TIME_LIMIT_NO_INCUMBENT)
    assert "time limit" in r.message and r.gap > 1e-6


def test_a_rounded_point_off_its_rows_is_repaired_at_its_integers(solved):
    """A point whose continuous part misses the rows (as after rounding binaries that a solver
    accepted within its integrality tolerance) is re-solved for its integers: feasible to the
    repair tolerance, and at the optimal modes it is the optimum again."""
    import dataclasses

    from sdlcs.solvers.highs import feasible, fixed_integer_qp

    c, r = solved("sliding_box", 0.01)
    x = r.x.copy()
    cont = ~c.problem.integer
    x[cont] += 1e-4 * np.random.default_rng(0).standard_normal(int(cont.sum()))
    assert not feasible(c.problem, x)
    y = fixed_integer_qp(c.problem, x)
    assert y is not None and feasible(c.problem, y)
    assert np.array_equal(y[c.problem.integer], np.round(x[c.problem.integer]))
    assert abs(c.problem.objective(y) - r.objective) <= 1e-6 * abs(r.objective)
    plan_from_result(c, dataclasses.replace(r, x=y, objective=c.problem.objective(y)))
