"""The rollout heuristic (sdlcs.formulations.rollout) and its SCIP plugin."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.control.mpc import contact_task, window_task
from sdlcs.errors import SolverError
from sdlcs.evaluation.step import lcs_step
from sdlcs.formulations.rollout import RolloutGuess, lcp_one, rollout_modes
from sdlcs.solvers.base import SolverSettings, Termination
from sdlcs.solvers.scip import ScipBackend


def _exact_first_window(name: str):
    p = sdlcs.get_preset(name)
    tk = contact_task(p.system, p.task, "exact")
    return p, window_task(p.system, tk, "shrinking", 0, p.task.x0, p.task.N, "allocated", terminal_set=False)


def _replay_error(system, X, U):
    """Largest gap between a plan's states and the exact LCP's one-step answer (an oracle that
    does not use the heuristic's mode reading or its QP)."""
    return max(float(np.abs(lcs_step(system, X[k][None], U[k][None]).x[0] - X[k + 1]).max()) for k in range(len(U)))


def _violation(prob, v):
    r = prob.residuals(v)
    return max(r.values())


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators"])
def test_guess_of_an_exact_window_is_a_feasible_plan_the_lcp_reproduces(name):
    p, w = _exact_first_window(name)
    prob = compile_(p.system, w, "miqpcc").problem
    assert isinstance(prob.guess, RolloutGuess)
    found = 0
    rng = np.random.default_rng(3)
    lay = prob.layout
    for trial in range(4):
        # relaxation points with random inputs inside the input box (and none at all)
        v = None
        if trial:
            v = np.zeros(prob.n)
            lo, hi = prob.lb[lay["u"].slice], prob.ub[lay["u"].slice]
            v[lay["u"].slice] = rng.uniform(np.maximum(lo, -5), np.minimum(hi, 5))
        point, source = prob.guess(prob, v)
        if point is None:
            assert source == "none"
            continue
        assert source in ("relaxation", "zero", "rounded")
        assert _violation(prob, point) <= 1e-6
        z = point[lay["z"].slice]
        assert np.array_equal(z, np.round(z))
        if source == "rounded":          # the relaxation's modes rounded: feasible, not a rollout
            continue
        found += 1
        d = prob.extract(point)
        # eps = 1e-6 and no margin on the pairs: the plan is what the exact LCP does
        assert _replay_error(p.system, d["x"], d["u"]) < 1e-4
    assert found >= 1


def test_rollout_modes_follow_the_compiled_lcp_solver():
    # an independent replay with the evaluation's certified batch solver (lcs_step), with the
    # same shift of the gap: the same forces, states and modes
    p = sdlcs.get_preset("sliding_box")
    s, N = p.system, p.task.N
    rng = np.random.default_rng(0)
    U = rng.uniform(-2, 2, (N, s.nu))
    split = np.full((N, s.nc), 1e-3)
    shift = np.full((N, s.nc), 4e-4)
    z = rollout_modes(s, p.task.x0, U, split, shift, -np.inf, np.inf)
    x = np.asarray(p.task.x0, float)
    contacts = 0
    for k in range(N):
        r = lcs_step(s, x[None], U[k], shift=shift[k])
        y = s.F @ r.lam[0] + s.D @ x + s.E @ U[k] + s.h
        assert np.array_equal(z[k], (y < 1e-3).astype(float))
        contacts += int(np.any(r.lam[0] > 1e-9))
        assert np.all(np.abs(y[r.lam[0] > 1e-9] - 4e-4) < 1e-9)          # a contact's gap is the shift
        x = r.x[0]
    assert contacts > 0 and 0 < z.sum() < z.size                         # the case tests something
    # fixed modes stay fixed
    lo, hi = np.zeros((N, s.nc)), np.ones((N, s.nc))
    hi[0] = 0.0
    assert np.all(rollout_modes(s, p.task.x0, U, split, shift, lo, hi)[0] == 0)


def test_lcp_one_against_the_certified_batch_solver():
    from sdlcs.evaluation.lcp import LCPStatus, certify, solve_lcp
    rng = np.random.default_rng(1)
    for n in (1, 3, 6):
        for _ in range(20):
            G = rng.normal(size=(n, n))
            F = G @ G.T + 0.1 * np.eye(n)                 # positive definite: a P-matrix, one solution
            q = rng.normal(size=n)
            lam = lcp_one(F, q)
            ref = solve_lcp(F, q)
            assert ref.status == LCPStatus.SOLVED
            assert np.allclose(lam, ref.lam, atol=1e-9)
    F = np.array([[0.0, 1.0], [1.0, 0.0]])                # not a P-matrix: several solutions
    q = np.array([-1.0, -1.0])
    lam = lcp_one(F, q)
    assert lam is not None and certify(F, q, lam).passed
    assert lcp_one(np.array([[-1.0]]), np.array([-1.0])) is None      # 0 <= l, -l - 1 >= 0: none


def test_guess_on_a_task_with_complementarity_margins():
    # the relaxed task itself (psi > 0: the contact band is [zeta psi, eps - zeta psi]): a point
    # that the guess returns is feasible for the compiled model
    p = sdlcs.get_preset("sliding_box")
    prob = compile_(p.system, p.task, "miqpcc").problem
    assert np.any(compile_(p.system, p.task, "miqpcc").margins.psi > 0)
    rng = np.random.default_rng(5)
    lay = prob.layout
    found = 0
    for trial in range(6):
        v = np.zeros(prob.n)
        v[lay["u"].slice] = rng.uniform(-3, 3, lay["u"].size)
        point, source = prob.guess(prob, v if trial else None)
        if point is not None:
            found += 1
            assert _violation(prob, point) <= 1e-6
    assert found >= 1


def test_guess_is_picklable_and_paper_has_none():
    p, w = _exact_first_window("dual_manipulators")
    prob = compile_(p.system, w, "miqpcc").problem
    b, _ = prob.guess(prob, None)                                    # builds its QP (a HiGHS object)
    g = pickle.loads(pickle.dumps(prob.guess))
    a, _ = g(prob, None)
    assert a is not None and np.allclose(a, b)
    assert compile_(p.system, p.task, "miqpcc", formulation="paper").problem.guess is None
    assert compile_(p.system, p.task, "miqpcc", rollout=False).problem.guess is None
    assert compile_(p.system, p.task, "deterministic").problem.guess is not None
    with pytest.raises(sdlcs.TaskError, match="rollout"):
        compile_(p.system, p.task, "miqpcc", rollout="yes")


def test_rollout_tries_option():
    p, w = _exact_first_window("cartpole")
    prob = compile_(p.system, w, "miqpcc").problem
    be = ScipBackend()
    model, _ = be.build(prob, SolverSettings(threads=1))
    assert model.getParam("heuristics/sdlcs_rollout/freq") == 1
    model, _ = be.build(prob, SolverSettings(threads=1, options={"sdlcs/rollout_tries": 0}))
    with pytest.raises(KeyError):
        model.getParam("heuristics/sdlcs_rollout/freq")
    for bad in (-1, 1.5, True):
        with pytest.raises(SolverError, match="rollout_tries"):
            be.solve(prob, SolverSettings(threads=1, options={"sdlcs/rollout_tries": bad}))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_duals_exact_window_has_a_root_point_at_every_seed(seed):
    # The shrinking controller's first plan on the dual manipulators (exact contact): before the
    # heuristic, SCIP's own heuristics, racing roots and 15 000 nodes could all miss its narrow
    # feasible set (seed 0 went 60 s without a point in a clean environment, depending on the
    # last bits of the compile).  Now its root has a point whatever the LP path (SCIP's own, or
    # the rollout's, whose zero-input candidate does not depend on the LP), and the solve ends
    # optimal at the optimum that every seed reaches.
    p, w = _exact_first_window("dual_manipulators")
    prob = compile_(p.system, w, "miqpcc").problem
    r = ScipBackend().solve(prob, SolverSettings(mip_gap=1e-6, threads=1, seed=seed, time_limit=60))
    assert r.termination is Termination.OPTIMAL
    assert r.objective == pytest.approx(1746.3593, rel=1e-6)
    root = r.info.get("restart") or r.info.get("probe") or {}
    assert root.get("incumbent_from", "root") == "root"
    heur = (r.info.get("restart") or r.info)["rollout"]
    assert 0 <= heur["calls"] <= 10
    assert heur["found"] in ("", "relaxation", "zero")
    assert heur["calls"] > 0 or heur["found"] == ""


def test_scip_takes_the_heuristics_point_with_its_own_heuristics_off():
    p, w = _exact_first_window("dual_manipulators")
    prob = compile_(p.system, w, "miqpcc").problem
    be = ScipBackend()
    model, _ = be.build(prob, SolverSettings(threads=1))
    own = {k: -1 for k in model.getParams() if k.startswith("heuristics/") and k.endswith("/freq")
           and "sdlcs_rollout" not in k}
    r = be.solve(prob, SolverSettings(threads=1, time_limit=60, options={**own, "limits/nodes": 1}))
    assert r.termination is Termination.FEASIBLE                  # the node limit, with the heuristic's point
    assert r.info["rollout"]["calls"] == 1 and r.info["rollout"]["rejected"] == 0
    assert r.info["rollout"]["found"] in ("relaxation", "zero")
    assert _violation(prob, r.x) <= 1e-6
    off = be.solve(prob, SolverSettings(threads=1, time_limit=60,
                                        options={**own, "limits/nodes": 1, "sdlcs/rollout_tries": 0}))
    assert "rollout" not in off.info


def test_the_polish_of_the_twins_rollout_point_reaches_the_optimum():
    # the dual's twin: the rollout heuristic's zero-input point (cost 1747.18) is polished to a
    # point that no move of a switch inside the horizon improves (1677.65); letting a phase
    # that lasts to the horizon end a step earlier (ends=True, the default) walks on to the
    # optimum that every seed's solve reaches
    from sdlcs.solvers.modesearch import polish_modes
    p = sdlcs.get_preset("dual_manipulators")
    prob = compile_(p.system, p.task, "deterministic").problem
    point, source = prob.guess(prob, None)
    assert source == "zero"
    z0 = point[prob.layout["z"].slice].reshape(p.task.N, p.system.nc)
    _, inner, _ = polish_modes(prob, z0, ends=False)
    v, cost, _ = polish_modes(prob, z0)
    assert cost == pytest.approx(1455.96608, rel=1e-6) and cost < inner - 100
    assert _violation(prob, v) <= 1e-6


def test_the_condensed_polish_walks_the_same_path_as_highs():
    # the default polish (condensed QPs on DAQP, HiGHS deciding what DAQP does not solve)
    # against the sparse model on HiGHS alone, an independent model and solver: from the
    # twin's rollout point both solve the same QPs and end at the same cost
    from sdlcs.solvers.modesearch import CondensedFixedModeQP, FixedModeQP, fixed_mode_qp, polish_modes
    p = sdlcs.get_preset("dual_manipulators")
    prob = compile_(p.system, p.task, "deterministic").problem
    point, _ = prob.guess(prob, None)
    z0 = point[prob.layout["z"].slice].reshape(p.task.N, p.system.nc)
    qp = fixed_mode_qp(prob)
    assert isinstance(qp, CondensedFixedModeQP)
    v, cost, n = polish_modes(prob, z0, qp=qp)
    sparse = fixed_mode_qp(prob, "highs")
    assert isinstance(sparse, FixedModeQP)
    vh, cost_h, n_h = polish_modes(prob, z0, qp=sparse)
    assert n == n_h == qp.counts["qps"] and cost == pytest.approx(cost_h, rel=1e-7)
    assert cost == pytest.approx(1455.96608, rel=1e-6)
    assert _violation(prob, v) <= 1e-6
    # infeasible modes are the QPs handed on (HiGHS decides them), and some were met
    assert 0 < qp.counts["to_highs"] < n


def test_condensed_fixed_mode_qp_hands_unsolved_qps_to_highs(monkeypatch):
    # DAQP can call a feasible QP with a semidefinite Hessian infeasible (seen on the dual at
    # Δ = 0.5); such an answer is never final: HiGHS on the sparse model solves it
    from sdlcs.solvers.condensed import QPSolution
    from sdlcs.solvers.modesearch import FixedModeQP, fixed_mode_qp
    p = sdlcs.get_preset("dual_manipulators")
    prob = compile_(p.system, p.task, "deterministic").problem
    point, _ = prob.guess(prob, None)
    z = point[prob.layout["z"].slice]
    x0 = p.task.x0
    qp = fixed_mode_qp(prob)
    v_daqp, _ = qp.solve(x0, z)
    assert v_daqp is not None and qp.counts["to_highs"] == 0
    monkeypatch.setattr(qp.condensed, "solve", lambda *a, **k: QPSolution(None, "infeasible", 0, 0.0))
    v, _ = qp.solve(x0, z)
    ref, _ = FixedModeQP(prob).solve(x0, z)
    assert v is not None and qp.counts == {"qps": 2, "to_highs": 1, "solved_by_highs": 1}
    assert prob.objective(v) == pytest.approx(prob.objective(ref), rel=1e-9)
    assert prob.objective(v_daqp) == pytest.approx(prob.objective(ref), rel=1e-6)


def test_fixed_mode_qp_names_its_backends():
    from sdlcs.errors import TaskError
    from sdlcs.solvers.modesearch import fixed_mode_qp
    p = sdlcs.get_preset("cartpole")
    prob = compile_(p.system, p.task.with_delta(0.1), "miqpcc").problem
    with pytest.raises(TaskError, match="'highs' or one of"):
        fixed_mode_qp(prob, "gurobi")
    with pytest.raises(TaskError, match="polish_qp must be one of"):
        compile_(p.system, p.task.with_delta(0.1), "miqpcc", polish_qp="osqp-sparse")


def test_the_condensed_polish_gives_scip_the_start_of_the_sparse_one():
    # the polish walks on DAQP, but SCIP starts from HiGHS's point at the polished modes: the
    # condensed QP's optimum has other forces (they cost nothing, so the optimum is not unique),
    # and such a start grew the twin's refined tree from 22 to 140 nodes at seed 0
    p = sdlcs.get_preset("dual_manipulators")
    prob = compile_(p.system, p.task, "deterministic").problem
    point, _ = prob.guess(prob, None)
    a = compile_(p.system, p.task, "deterministic", start=point)
    b = compile_(p.system, p.task, "deterministic", start=point, polish_qp="highs")
    assert a.info["start"]["polish_qp"] == "CondensedFixedModeQP" and b.info["start"]["polish_qp"] == "FixedModeQP"
    assert a.info["start"]["polish_qps"] == b.info["start"]["polish_qps"]
    assert np.allclose(a.problem.start, b.problem.start, rtol=0, atol=1e-9)
    assert np.array_equal(a.problem.b_in, b.problem.b_in)


def test_rounded_relaxation_modes_are_the_last_candidate(monkeypatch):
    # where neither rollout gives a feasible mode sequence (the dual at Δ = 0.2, seed 4), the
    # relaxation's modes rounded: here a relaxation point near the optimum (its modes moved
    # by 0.3 towards the other mode) gives the optimum's modes back, and a feasible point
    import sdlcs.formulations.rollout as ro
    p = sdlcs.get_preset("sliding_box")
    task = p.task.with_delta(0.1)
    plan = sdlcs.solve(p.system, task, settings=SolverSettings(threads=1, time_limit=60))
    prob = compile_(p.system, task, "miqpcc").problem
    lay = prob.layout
    v = np.zeros(prob.n)
    z = np.asarray(plan.z, float).ravel()
    v[lay["z"].slice] = np.where(z > 0.5, 0.7, 0.3)
    v[lay["u"].slice] = np.asarray(plan.u, float).ravel()
    monkeypatch.setattr(ro, "rollout_modes", lambda *a, **k: None)
    point, source = RolloutGuess(p.system, np.zeros((task.N, p.system.nc)), np.zeros((task.N, p.system.nc)))(prob, v)
    assert source == "rounded"
    zr = point[lay["z"].slice]
    lo, hi = prob.lb[lay["z"].slice], prob.ub[lay["z"].slice]
    assert np.array_equal(zr, np.clip(np.round(v[lay["z"].slice]), lo, hi))
    assert _violation(prob, point) <= 1e-6
    assert prob.objective(point) >= plan.objective * (1 - 1e-6)      # a feasible point: no better than the optimum
    assert RolloutGuess(p.system, np.zeros((task.N, p.system.nc)), np.zeros((task.N, p.system.nc)))(prob, None) == (None, "none")


@pytest.mark.parametrize("bad", ["rounded", (), ("zero", "zero"), ("relaxation", "lp")])
def test_rollout_candidates_are_checked_and_reach_the_guess(bad):
    from sdlcs.errors import TaskError
    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    with pytest.raises(TaskError, match="rollout_candidates"):
        compile_(p.system, task, "miqpcc", rollout_candidates=bad)
    prob = compile_(p.system, task, "miqpcc", rollout_candidates=["zero"]).problem
    assert prob.guess.candidates == ("zero",)
    assert pickle.loads(pickle.dumps(prob.guess)).candidates == ("zero",)
