"""The SCIP restart: a root node that leaves the gap wide open is followed by a solve of the
problem re-compiled with the polished incumbent as start and cutoff (sdlcs.solvers.scip)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.solvers.base import SolverSettings, Termination, get_backend
from sdlcs.solvers.scip import RESTART_GAP

from test_formulation_options import REFERENCE


def _compiled(name, delta, **opts):
    p = sdlcs.get_preset(name)
    task = p.task if delta is None else p.task.with_delta(delta)
    return compile_(p.system, task, "deterministic" if delta is None else "miqpcc", **opts)


def test_weak_root_restarts_from_the_polished_incumbent_and_keeps_the_optimum():
    c = _compiled("dual_manipulators", None)
    assert c.problem.refine is not None
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6))
    assert r.termination is Termination.OPTIMAL, r.message
    info = r.info["restart"]
    assert info["root_gap"] > RESTART_GAP
    assert info["polished_cost"] <= info["root_incumbent"]
    assert r.objective <= info["cutoff"]
    plan_from_result(c, r)                                      # verified against the original model
    ref = REFERENCE[("dual_manipulators", None)]
    assert abs(r.objective - ref) <= 1e-6 * ref
    assert r.bound <= ref * (1 + 1e-9)                          # the refined bound is valid for the original
    assert r.nodes > info["root_nodes"]


def test_no_restart_when_the_root_nearly_closes_the_gap():
    c = _compiled("cartpole", 0.1)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6))
    assert r.termination is Termination.OPTIMAL
    assert "restart" not in r.info
    ref = REFERENCE[("cartpole", 0.1)]
    assert abs(r.objective - ref) <= 1e-6 * ref


@pytest.mark.parametrize("options", [{"sdlcs/restart_gap": None}, {"limits/nodes": 10**6}],
                         ids=["disabled", "user-node-limit"])
def test_restart_can_be_switched_off(options):
    c = _compiled("dual_manipulators", 0.2)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, options=options))
    assert r.termination is Termination.OPTIMAL
    assert "restart" not in r.info
    ref = REFERENCE[("dual_manipulators", 0.2)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def test_paper_formulation_and_started_problems_offer_no_refine():
    assert _compiled("cartpole", 0.1, formulation="paper").problem.refine is None
    c = _compiled("cartpole", 0.1)
    started = _compiled("cartpole", 0.5, start=get_backend("scip").solve(c.problem, SolverSettings()).x)
    assert started.problem.refine is None


def test_refine_is_picklable_and_rebuilds_a_started_problem():
    c = _compiled("cartpole", 0.1)
    prob = pickle.loads(pickle.dumps(c.problem))
    r = get_backend("scip").solve(c.problem, SolverSettings())
    new = prob.refine(r.x)
    assert new is not None and np.all(np.isfinite(new.start))
    assert new.objective(new.start) <= prob.objective(r.x) * (1 + 1e-9)
    assert new.meta["refined"]["cutoff"] >= new.objective(new.start)


def test_strengthened_params_only_on_strengthened_models():
    from sdlcs.solvers.scip import STRENGTHENED_PARAMS

    b = get_backend("scip")
    for formulation, expect in (("default", True), ("paper", False)):
        c = _compiled("cartpole", 0.1, formulation=formulation)
        assert c.problem.meta["strengthened"] is expect
        model, _ = b.build(c.problem, SolverSettings())
        for k, v in STRENGTHENED_PARAMS.items():
            assert (model.getParam(k) == v) is expect, (formulation, k)
    model, _ = b.build(_compiled("cartpole", 0.1).problem,
                       SolverSettings(options={"separating/maxstallroundsroot": 7}))
    assert model.getParam("separating/maxstallroundsroot") == 7          # the user's options win


def test_fixed_mode_qp_prints_no_banner_on_stdout(capfd):
    """HiGHS prints a banner from C++ when created; it must not reach stdout (``--json``)."""
    from sdlcs.solvers.modesearch import FixedModeQP

    capfd.readouterr()
    FixedModeQP(_compiled("cartpole", 0.1).problem)
    out, _ = capfd.readouterr()
    assert "HiGHS" not in out


@pytest.mark.parametrize("bad", ["often", float("nan"), -0.1])
def test_bad_restart_gap_is_a_clear_error(bad):
    from sdlcs.errors import SolverError

    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match="sdlcs/restart_gap"):
        get_backend("scip").solve(c.problem, SolverSettings(options={"sdlcs/restart_gap": bad}))


def test_limited_restart_is_not_passed_off_as_optimal():
    # a node limit, not a clock: the same stop on any machine (SCIP's "limits/totalnodes"
    # leaves the root probe alone and stops the refined search after 5 nodes; without the
    # short search, which the limit would stop first when the root has no incumbent)
    c = _compiled("dual_manipulators", None)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, options={"limits/totalnodes": 5,
                                                                                "sdlcs/search_nodes": 0}))
    assert "restart" in r.info and "totalnodelimit" in r.message   # stopped in the refined search
    assert r.termination is Termination.FEASIBLE and r.gap > 1e-6
    plan = plan_from_result(c, r)                               # what is returned is still feasible
    assert plan.status == "feasible" and plan.gap == r.gap


def test_consistent_method_offers_no_refine_and_ignores_polish():
    p = sdlcs.get_preset("sliding_box")
    task = p.task.with_delta(0.1)
    c = compile_(p.system, task, "miqpcc-consistent")
    assert c.problem.refine is None
    start = get_backend("scip").solve(_compiled("sliding_box", 0.1).problem, SolverSettings()).x
    c2 = compile_(p.system, task, "miqpcc-consistent", start=start)      # a plain-MIQPCC plan
    assert c2.problem.refine is None
    r = get_backend("scip").solve(c2.problem, SolverSettings(mip_gap=1e-6, time_limit=60))
    assert r.termination is Termination.OPTIMAL
    r0 = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, time_limit=60))
    assert abs(r.objective - r0.objective) <= 1e-6 * abs(r0.objective)


def test_refined_search_that_spends_its_lp_budget_starts_again_under_another_seed():
    # a budget of 1 LP iteration per row and column (about 1 000 here) is spent by the first
    # refined search at any seed, so the retries are forced, not left to a tree's tail
    c = _compiled("dual_manipulators", 0.2)
    size = c.problem.n + c.problem.A_in.shape[0] + c.problem.A_eq.shape[0]   # the first model's
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=3,
                                                            options={"sdlcs/refined_lp_budget": 1}))
    assert r.termination is Termination.OPTIMAL, r.message
    info = r.info["restart"]
    assert info["refined_attempts"] >= 2
    # 1 per row and column of the refined model, which has the first model's columns and about its rows
    assert 0.5 * size <= info["refined_lp_budget"] <= 2 * size
    ref = REFERENCE[("dual_manipulators", 0.2)]
    assert abs(r.objective - ref) <= 1e-6 * ref
    assert r.bound <= ref * (1 + 1e-9)                          # every attempt's bound is valid
    assert r.info["lp_iterations"] > info["refined_lp_budget"]  # the attempts' iterations, summed
    plan_from_result(c, r)


def test_refined_lp_budget_zero_is_one_search():
    c = _compiled("dual_manipulators", 0.2)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, options={"sdlcs/refined_lp_budget": 0}))
    assert r.termination is Termination.OPTIMAL
    assert "refined_attempts" not in r.info["restart"] and "lp_budget_hit" not in r.info
    ref = REFERENCE[("dual_manipulators", 0.2)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def test_retries_end_at_a_user_node_limit_with_the_gap_reported():
    # a node limit, not a clock: a search that stops at SCIP's "limits/totalnodes" (3 nodes
    # per search here) did not spend its budget, so the retries end there, with a point and its gap
    c = _compiled("dual_manipulators", None)
    r = get_backend("scip").solve(c.problem, SolverSettings(
        mip_gap=1e-6, options={"sdlcs/refined_lp_budget": 1, "limits/totalnodes": 3, "sdlcs/search_nodes": 0}))
    assert "restart" in r.info and "totalnodelimit" in r.message
    assert r.termination is Termination.FEASIBLE and r.gap > 1e-6
    assert plan_from_result(c, r).status == "feasible"


@pytest.mark.parametrize("bad", [-1, 2.5, "many", True])
def test_bad_refined_lp_budget_is_a_clear_error(bad):
    from sdlcs.errors import SolverError

    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match="sdlcs/refined_lp_budget"):
        get_backend("scip").solve(c.problem, SolverSettings(options={"sdlcs/refined_lp_budget": bad}))


def test_time_limit_reached_between_refined_searches_returns_the_point_with_its_gap(monkeypatch):
    # The clock, not the search, ends this solve: once the first refined search (which spends
    # its budget of 1 LP iteration per row and column, as above) is back, the backend's clock
    # is moved past the time limit.  Only the clock of sdlcs.solvers.scip moves; SCIP's runs.
    from sdlcs.solvers import scip

    class Clock:
        offset = 0.0

        @staticmethod
        def perf_counter():
            return _time.perf_counter() + Clock.offset

    import time as _time

    calls = {"n": 0}
    solve = scip.ScipBackend.solve

    def counted(self, prob, settings):
        calls["n"] += 1
        first = calls["n"] == 2                  # call 1 is the user's; call 2 the first refined search
        r = solve(self, prob, settings)
        if first:
            Clock.offset = 1e6
        return r

    monkeypatch.setattr(scip, "time", Clock)
    monkeypatch.setattr(scip.ScipBackend, "solve", counted)
    c = _compiled("dual_manipulators", 0.2)
    r = scip.ScipBackend().solve(c.problem, SolverSettings(mip_gap=1e-6, seed=3, time_limit=600,
                                                            options={"sdlcs/refined_lp_budget": 1}))
    assert calls["n"] == 2                       # no second refined search was started
    assert "time limit reached between the refined searches" in r.message
    assert r.termination is Termination.FEASIBLE and r.gap > 1e-6
    ref = REFERENCE[("dual_manipulators", 0.2)]
    assert r.bound <= ref * (1 + 1e-9) <= r.objective * (1 + 2e-9)   # a valid bracket, not a proof
    assert plan_from_result(c, r).status == "feasible"
