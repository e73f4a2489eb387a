"""Solve speed over seeds (issue 18): SCIP's seeds draw real runs, the restart finds its
incumbent by racing roots when the root has none, every seed keeps the reference optimum,
and the benchmark harness computes its goals and docs tables from its JSON alone.

``HORIZON_REFERENCE`` stores the optima of the longer-horizon cases of
``benchmarks/solve_times.py`` (SCIP on the default formulation over seeds 0-4 at a 1e-6 gap,
the best proved point: cartpole and box agree across seeds to 1e-8, the dual at N = 30 to
1e-15, the dual at N = 40 is proved to 7e-11 by seed 4).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.errors import SolverError
from sdlcs.solvers.base import SolverSettings, Termination, get_backend
from sdlcs.solvers.scip import ScipBackend, seed_params

from test_formulation_options import REFERENCE

#: Optima of the horizon cases, by (preset, Δ, N) (module docstring); the cartpole at N = 40
#: runs with dt = 0.0165.
HORIZON_REFERENCE: dict[tuple[str, float, int], float] = {
    ("cartpole", 0.1, 40): 1.5419368501813384,
    ("sliding_box", 0.1, 40): 25.263249097361626,
    ("dual_manipulators", 0.3, 30): 6164.569134174164,
    ("dual_manipulators", 0.3, 40): 11015.991240932954,
}

ROOT = Path(__file__).resolve().parent.parent


def _compiled(name, delta, **overrides):
    p = sdlcs.get_preset(name, **overrides)
    task = p.task if delta is None else p.task.with_delta(delta)
    return compile_(p.system, task, "deterministic" if delta is None else "miqpcc")


def _harness():
    spec = importlib.util.spec_from_file_location("solve_times_harness", ROOT / "benchmarks" / "solve_times.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod                      # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


# ------------------------------------------------------------------ seeds


def test_seed_zero_is_scips_default_run_and_other_seeds_permute():
    assert seed_params(0) == {"randomization/randomseedshift": 0}
    p = seed_params(3)
    assert p["randomization/permutationseed"] == 3 and p["randomization/lpseed"] == 3
    assert p["randomization/permutevars"] is True and p["randomization/permuteconss"] is True
    model, _ = ScipBackend().build(_compiled("cartpole", 0.1).problem, SolverSettings(seed=3))
    for k, v in p.items():
        assert model.getParam(k) == v, k


@pytest.mark.parametrize("seed", [1, 2])
def test_other_seeds_keep_the_reference_optimum(seed):
    c = _compiled("sliding_box", 0.1)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=seed))
    assert r.termination is Termination.OPTIMAL, r.message
    plan_from_result(c, r)
    ref = REFERENCE[("sliding_box", 0.1)]
    assert abs(r.objective - ref) <= 1e-6 * ref


# ------------------------------------------------------------------ the restart's incumbent


def _heuristics_off_for(monkeypatch, seeds):
    """Make the roots of ``seeds`` find no feasible point (all primal heuristics off)."""
    from pyscipopt import SCIP_PARAMSETTING

    build = ScipBackend.build

    def patched(self, prob, settings):
        model, v = build(self, prob, settings)
        if seeds is None or settings.seed in seeds:
            model.setHeuristics(SCIP_PARAMSETTING.OFF)
        return model, v

    monkeypatch.setattr(ScipBackend, "build", patched)


def test_racing_roots_give_the_restart_its_incumbent(monkeypatch):
    """The seed's own root finds nothing; a racing root's incumbent starts the restart, and
    the optimum is the reference one (real SCIP end to end)."""
    _heuristics_off_for(monkeypatch, {0})
    c = _compiled("dual_manipulators", 0.5)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=0, options={"sdlcs/search_nodes": 0}))
    assert r.termination is Termination.OPTIMAL, r.message
    info = r.info["restart"]
    assert info["incumbent_from"].startswith("root of race seed")
    assert info["root_gap"] > 0.9
    plan_from_result(c, r)
    ref = REFERENCE[("dual_manipulators", 0.5)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def test_without_racing_roots_the_search_runs_on_to_its_first_incumbent(monkeypatch):
    _heuristics_off_for(monkeypatch, None)
    c = _compiled("sliding_box", 0.5)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, options={"sdlcs/race_roots": 0,
                                                                                "sdlcs/search_nodes": 0}))
    assert r.termination is Termination.OPTIMAL, r.message
    assert r.info["probe"]["incumbent_from"] == "first incumbent of the search"
    assert "restart" not in r.info                        # the box's root gap is far below 0.9
    ref = REFERENCE[("sliding_box", 0.5)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def _spy_optimize(monkeypatch):
    """Record, for every SCIP run of a solve: the model, its node and solution limits, and
    the nodes and solutions after it (the real ``_optimize`` runs)."""
    from sdlcs.solvers import scip as scip_backend

    calls = []
    real = scip_backend._optimize

    def spy(model, settings):
        real(model, settings)
        calls.append({"model": id(model), "nodes_limit": model.getParam("limits/nodes"),
                      "sols_limit": model.getParam("limits/solutions"), "nodes": model.getNNodes(),
                      "sols": model.getNSols(), "aggregation": model.getParam("separating/aggregation/freq"),
                      "rens": model.getParam("heuristics/rens/freq"),
                      "shifting": model.getParam("heuristics/shifting/freq"),
                      "rins": model.getParam("heuristics/rins/freq"),
                      "crossover": model.getParam("heuristics/crossover/freq")})

    monkeypatch.setattr(scip_backend, "_optimize", spy)
    return calls


def test_the_search_gets_its_first_nodes_before_any_racing_root(monkeypatch):
    """The seed's own root finds nothing: the same search runs on for SEARCH_NODES nodes
    (stopping at a first incumbent) before any racing root is built.  Without heuristics the
    box's search finds none there (its first incumbent came at node 82 when this was
    written), so a racing root follows; should a SCIP build find one early, no racing root
    may follow.  The optimum is the reference either way."""
    from sdlcs.solvers.scip import SEARCH_NODES

    _heuristics_off_for(monkeypatch, {0})
    calls = _spy_optimize(monkeypatch)
    c = _compiled("sliding_box", 0.5)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=0))
    assert r.termination is Termination.OPTIMAL, r.message
    root, short = calls[0], calls[1]
    assert root["nodes_limit"] == 1 and root["sols"] == 0
    assert short["model"] == root["model"] and short["nodes_limit"] == SEARCH_NODES and short["sols_limit"] == 1
    if short["sols"] == 0:
        assert short["nodes"] == SEARCH_NODES
        assert calls[2]["model"] != root["model"] and calls[2]["nodes_limit"] == 1     # a racing root
        assert r.info["probe"]["incumbent_from"].startswith("root of race seed")
    else:
        assert {k["model"] for k in calls} == {root["model"]}
    ref = REFERENCE[("sliding_box", 0.5)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def test_a_first_incumbent_of_the_short_search_spares_the_racing_roots(monkeypatch):
    """The cartpole's search without heuristics finds an incumbent within its first nodes:
    it is the one the restart rule judges, no other model is built, and the optimum is the
    reference (real SCIP end to end)."""
    _heuristics_off_for(monkeypatch, {0})
    calls = _spy_optimize(monkeypatch)
    c = _compiled("cartpole", 0.1)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=0))
    assert r.termination is Termination.OPTIMAL, r.message
    assert calls[0]["sols"] == 0 and calls[1]["sols"] >= 1 and calls[1]["nodes"] <= calls[1]["nodes_limit"]
    assert r.info["probe"]["incumbent_from"] == "first incumbent within the search's first nodes"
    assert {k["model"] for k in calls} == {calls[0]["model"]}
    ref = REFERENCE[("cartpole", 0.1)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def test_a_user_node_limit_that_stops_the_short_search_is_respected(monkeypatch):
    """A node limit of the user's that ends the short search before any incumbent ends the
    solve there: no racing root is built past it, and no plan is passed off."""
    from sdlcs.errors import NoPlanError

    _heuristics_off_for(monkeypatch, None)
    calls = _spy_optimize(monkeypatch)
    c = _compiled("sliding_box", 0.5)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, options={"limits/totalnodes": 5}))
    assert r.termination is Termination.TIME_LIMIT_NO_INCUMBENT and r.x is None
    assert "totalnodelimit" in r.message and r.nodes <= 5
    assert {k["model"] for k in calls} == {calls[0]["model"]}
    with pytest.raises(NoPlanError):
        plan_from_result(c, r)


def test_no_short_search_means_the_racing_roots_come_first(monkeypatch):
    _heuristics_off_for(monkeypatch, {0})
    calls = _spy_optimize(monkeypatch)
    c = _compiled("cartpole", 0.1)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=0, options={"sdlcs/search_nodes": 0}))
    assert r.termination is Termination.OPTIMAL, r.message
    assert calls[1]["model"] != calls[0]["model"] and calls[1]["nodes_limit"] == 1
    ref = REFERENCE[("cartpole", 0.1)]
    assert abs(r.objective - ref) <= 1e-6 * ref


def _first_and_refined(monkeypatch, options, *keys):
    """The recorded parameters ``keys`` of the first and of the restart's refined SCIP model of
    the dual manipulators at Δ = 0.3 (real SCIP end to end; the optimum checked)."""
    calls = _spy_optimize(monkeypatch)
    c = _compiled("dual_manipulators", 0.3)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, options=options))
    assert r.termination is Termination.OPTIMAL and "restart" in r.info, r.message
    assert calls[-1]["model"] != calls[0]["model"]                    # the refined model
    ref = REFERENCE[("dual_manipulators", 0.3)]
    assert abs(r.objective - ref) <= 1e-6 * ref
    return tuple(calls[0][k] for k in keys), tuple(calls[-1][k] for k in keys)


def _refined_aggregation(monkeypatch, options):
    """The aggregation separator's frequency in the first and in the refined model."""
    (first,), (refined,) = _first_and_refined(monkeypatch, options, "aggregation")
    return first, refined


def test_every_solve_of_a_default_model_runs_without_the_aggregation_separator(monkeypatch):
    from sdlcs.solvers.scip import REFINED_PARAMS, STRENGTHENED_PARAMS

    assert STRENGTHENED_PARAMS["separating/aggregation/freq"] == -1 and REFINED_PARAMS == {}
    assert _refined_aggregation(monkeypatch, {}) == (-1, -1)          # the first and the refined model


def test_the_refined_params_win_over_the_users_other_options(monkeypatch):
    """Round 4's behaviour (the separator in the first solve only) is still one option set
    away, and a user's plain option applies to both solves."""
    round4 = {"separating/aggregation/freq": 10, "sdlcs/refined_params": {"separating/aggregation/freq": -1}}
    assert _refined_aggregation(monkeypatch, round4) == (10, -1)
    assert _refined_aggregation(monkeypatch, {"separating/aggregation/freq": 5}) == (5, 5)


def _refined_heuristics(monkeypatch, options):
    """Two of SCIP's primal heuristics' frequencies (RENS, shifting) in the first and in the
    refined model."""
    return _first_and_refined(monkeypatch, options, "rens", "shifting")


def test_the_refined_solve_runs_without_primal_heuristics_unless_asked(monkeypatch):
    """Round 7: the restart's refined solve has SCIP's heuristics off (its start is the point to
    beat), the first solve keeps them; "default" gives round 6's behaviour back, and a user's
    own heuristic parameter wins over the emphasis in both solves."""
    from sdlcs.solvers.scip import REFINED_HEURISTICS

    assert REFINED_HEURISTICS == "off"
    first, refined = _refined_heuristics(monkeypatch, {})
    assert first[0] >= 0 and first[1] >= 0 and refined == (-1, -1)
    first, refined = _refined_heuristics(monkeypatch, {"sdlcs/refined_heuristics": "default"})
    assert refined == first
    first, refined = _refined_heuristics(monkeypatch, {"heuristics/rens/freq": 7})
    assert first[0] == refined[0] == 7 and refined[1] == -1


@pytest.mark.parametrize("bad", ["none", None, 0, "OFF"])
def test_bad_refined_heuristics_is_a_clear_error(bad):
    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match="sdlcs/refined_heuristics"):
        get_backend("scip").solve(c.problem, SolverSettings(options={"sdlcs/refined_heuristics": bad}))


def test_the_papers_formulation_keeps_the_aggregation_separator():
    from sdlcs.solvers.scip import ScipBackend

    p = sdlcs.get_preset("cartpole")
    for formulation, freq in (("paper", 10), ("default", -1)):
        c = compile_(p.system, p.task.with_delta(0.1), "miqpcc", formulation=formulation)
        model, _ = ScipBackend().build(c.problem, SolverSettings())
        assert model.getParam("separating/aggregation/freq") == freq, formulation
        model.freeProb()


@pytest.mark.parametrize("options,race", [({}, 10), ({"separating/aggregation/freq": -1}, -1)])
def test_the_racing_roots_keep_the_separator_unless_the_user_sets_it(monkeypatch, options, race):
    """The seed's own root finds nothing (its heuristics off): the racing roots are built with
    RACE_PARAMS on top of the defaults, and the user's options win over both."""
    _heuristics_off_for(monkeypatch, {0})
    built = []
    inner = ScipBackend.build

    def spy(self, prob, settings):
        model, v = inner(self, prob, settings)
        built.append(model.getParam("separating/aggregation/freq"))
        return model, v

    monkeypatch.setattr(ScipBackend, "build", spy)
    c = _compiled("cartpole", 0.1)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=0,
                                                            options={"sdlcs/search_nodes": 0, **options}))
    assert r.termination is Termination.OPTIMAL, r.message
    assert built[0] == -1 and len(built) >= 2                  # the seed's own model, then racing roots
    assert all(a == race for a in built[1:])


@pytest.mark.parametrize("bad", [[], "off", {1: 2}, {"separating/aggregaton/freq": -1},
                                 {"separating/aggregation/freq": -5}])
def test_bad_refined_params_is_a_clear_error(bad):
    """Also a name or a value SCIP rejects, before any solve (the refined solve comes only after
    a root, and a cartpole never restarts)."""
    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match="sdlcs/refined_params"):
        get_backend("scip").solve(c.problem, SolverSettings(options={"sdlcs/refined_params": bad}))


@pytest.mark.parametrize("options", [{"separating/aggregation/freq": 5,
                                      "sdlcs/refined_params": {"separating/aggregation/freq": -5}},
                                     {"sdlcs/refined_params": {"limits/time": 5.0}}])
def test_the_refined_params_are_checked_even_beside_a_users_option(options):
    """A bad refined value is refused although the user's own option of that name is good
    (the refined one wins in the refined solve), and limits cannot be set for it alone."""
    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match="sdlcs/refined_params"):
        get_backend("scip").solve(c.problem, SolverSettings(options=options))


@pytest.mark.parametrize("option", ["sdlcs/race_roots", "sdlcs/search_nodes"])
@pytest.mark.parametrize("bad", [-1, "two", True, 1.5])
def test_bad_race_roots_or_search_nodes_is_a_clear_error(option, bad):
    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match=option):
        get_backend("scip").solve(c.problem, SolverSettings(options={option: bad}))


def test_gurobi_ignores_the_scip_only_options():
    pytest.importorskip("gurobipy")
    c = _compiled("cartpole", 0.1)
    r = get_backend("gurobi").solve(c.problem, SolverSettings(options={"sdlcs/race_roots": 0,
                                                                       "sdlcs/search_nodes": 0,
                                                                       "sdlcs/refined_params": {},
                                                                       "sdlcs/refined_heuristics": "off",
                                                                       "sdlcs/restart_gap": None}))
    assert r.termination is Termination.OPTIMAL
    assert r.info["lp_iterations"] >= 0


# ------------------------------------------------------------------ the harness


def _row(case, variant, solver, seed, wait, solve, group="table", system=None, N=20, status="ok",
         termination="optimal", objective=1.0):
    return {"case": case, "label": case.replace("/", " "), "system": system or case.split("/")[0], "delta": 0.1,
            "N": N, "group": group, "overrides": {}, "variant": variant, "solver": solver, "seed": seed,
            "status": status, "termination": termination, "objective": objective, "bound": objective, "gap": 0.0,
            "nodes": 10 * (seed + 1), "lp_iterations": 100, "restart": False, "solver_version": "x",
            "compile_time": 0.01, "bounds_time": 0.005, "start_time": 0.0, "backend_build_time": 0.001,
            "solve_time": solve, "verify_time": 0.001, "wait": wait}


def test_harness_goals_from_rows():
    """Ratios are whole waits over the median of Gurobi's solves; the goals follow by hand."""
    st = _harness()
    rows = []
    for seed, g in enumerate((0.10, 0.20, 0.30)):                 # Gurobi median 0.20
        rows.append(_row("cartpole/Δ=0.1", "paper", "gurobi", seed, g + 0.01, g))
    for seed, w in enumerate((0.05, 0.10, 0.30)):                 # ratios 0.25, 0.5, 1.5
        rows.append(_row("cartpole/Δ=0.1", "default", "scip", seed, w, w / 2))
    for seed, w in enumerate((1.0, 2.5)):
        rows.append(_row("dual_manipulators/Δ=0.3", "default", "scip", seed, w, w, system="dual_manipulators"))
    rows.append(_row("sliding_box/Δ=0.1/N=40", "default", "scip", 0, 0.9, 0.8, group="horizon",
                     system="sliding_box", N=40))
    rows.append(_row("sliding_box/Δ=0.1/N=40", "default", "scip", 1, 60.0, 60.0, group="horizon",
                     system="sliding_box", N=40, termination="time_limit_no_incumbent", status="no plan: x"))
    s = st.summarize(rows, {"cartpole/Δ=0.1": 1.0})
    goals = {g["goal"]: g for g in s["goals"]}
    med = goals["cartpole and sliding box (table cases and twins): median whole-wait ratio"]
    assert med["measured"] == "0.50" and med["met"] is True
    worst = goals["cartpole and sliding box: worst case and seed"]
    assert worst["measured"].startswith("1.50") and worst["met"] is False
    dual = goals["dual manipulators: every case and seed"]
    assert dual["measured"].startswith("2.50 s") and dual["met"] is False
    box = goals["sliding_box at N = 40: every seed"]
    assert box["measured"].startswith("0.90 s") and box["met"] is True       # the failed run has no wait
    obj = goals["objective against the stored references, every run"]
    assert obj["met"] is True and "over 6 runs" in obj["measured"]
    cell = next(c for c in s["cells"] if c["case"] == "cartpole/Δ=0.1" and c["variant"] == "default")
    assert cell["ratio_median"] == pytest.approx(0.5) and cell["ratio_worst"] == pytest.approx(1.5)
    assert (cell["nodes_min"], cell["nodes_max"]) == (10, 30)
    # a wrong objective or a run without a proof fails the objective goal
    rows[3]["objective"] = 1.0 + 2e-6
    assert {g["goal"]: g for g in st.summarize(rows, {"cartpole/Δ=0.1": 1.0})["goals"]}[
        "objective against the stored references, every run"]["met"] is False


def test_harness_docs_blocks_are_regenerated(tmp_path):
    st = _harness()
    rows = [_row("cartpole/Δ=0.1", "paper", "gurobi", 0, 0.11, 0.1), _row("cartpole/Δ=0.1", "default", "scip", 0,
                                                                         0.04, 0.02)]
    payload = {"machine": {"date": "today", "cpu": "cpu", "cores": 2}, "seeds": [0], "load": {"before": "0.1",
                                                                                            "after": "0.2"},
               "rows": rows}
    payload["summary"] = st.summarize(rows, {})
    docs, readme = tmp_path / "d.md", tmp_path / "r.md"
    docs.write_text("a\n<!-- solve_times:goals -->\nold\n<!-- /solve_times:goals -->\n<!-- solve_times:presets -->"
                    "<!-- /solve_times:presets -->\n<!-- solve_times:cases -->x<!-- /solve_times:cases -->\nz\n")
    readme.write_text("<!-- solve_times:readme -->\n<!-- /solve_times:readme -->\n")
    st.write_docs(payload, docs=docs, readme=readme)
    d = docs.read_text()
    assert "old" not in d and d.startswith("a\n") and d.endswith("z\n")
    assert "| cartpole Δ=0.1 | 0.100 |" in d                             # the per-case table
    assert "0.40 (0.40)" in readme.read_text()                           # ratio 0.04 / 0.1
    json.dumps(payload["summary"])                                       # JSON-ready
    with pytest.raises(SystemExit, match="marker"):
        st.replace_block("no markers", "goals", "x")


def test_harness_branchings_table_and_solver_option_variants():
    st = _harness()
    assert ("default-convex", "scip") in st._pairs(["default", "default-convex"], ["scip", "gurobi"])
    assert ("default-convex", "gurobi") not in st._pairs(["default", "default-convex"], ["scip", "gurobi"])
    rows = []
    for seed, (lp, ext) in enumerate(((3, 0), (2, 0), (5, 1))):
        rows.append({**_row("block_wall/Δ=0.1", "default", "scip", seed, 0.1, 0.1, group="own"),
                     "branchings": {"lp": lp, "external": ext, "pseudo": 0}})
    rows.append({**_row("block_wall/Δ=0.1", "default-convex", "scip", 0, 10.0, 10.0, group="own",
                        termination="feasible"), "branchings": {"lp": 3, "external": 16301, "pseudo": 1}})
    table = st.branchings_table(rows)
    assert "| block_wall Δ=0.1 | default | 20 (30) | 3 (5) | 0 (1) | 3/3 |" in table
    assert "| block_wall Δ=0.1 | default-convex | 10 (10) | 4 (4) | 16301 (16301) | 0/1 |" in table
    # the runs that show the "before", and other pairs than ours and the reference, do not
    # count in the objective goal
    rows.append({**_row("block_wall/Δ=0.1", "default", "gurobi", 0, 0.1, 0.1, group="own", status="no plan: x")})
    s = st.summarize(rows, {"block_wall/Δ=0.1": 1.0})
    obj = {g["goal"]: g for g in s["goals"]}["objective against the stored references, every run"]
    assert obj["met"] is True and "over 3 runs" in obj["measured"]


def test_harness_compares_a_before_variant_with_the_defaults(tmp_path, monkeypatch):
    st = _harness()
    # every block from the run being written (the page takes round 4's from its own JSON)
    monkeypatch.setattr(st, "VARIANT_BLOCKS", {b: (before, after, None) for b, (before, after, _)
                                               in st.VARIANT_BLOCKS.items()})
    monkeypatch.setattr(st, "INCUMBENTS_SOURCE", None)
    rows = [_row("dual_manipulators/Δ=0.3", v, "scip", seed, w, w, system="dual_manipulators")
            for v, waits in (("default-refined", (2.0, 4.0)), ("default", (1.0, 3.0))) for seed, w in enumerate(waits)]
    s = st.summarize(rows, {})
    table = st.variants_table(s, "default-refined")
    assert "| dual_manipulators Δ=0.3 | 3.00 → 2.00 | 4.00 → 3.00 | 15 (20) → 15 (20) | 0.67 | 0.75 |" in table
    assert st.variants_table(s, "default-search") == ""                   # not in this run
    assert st.variants_table(s, "default", "default-refined").startswith(
        "| case | wait s, default → default-refined")                    # any pair of the run
    docs = tmp_path / "d.md"
    docs.write_text("".join(f"<!-- solve_times:{b} -->\n<!-- /solve_times:{b} -->\n" for b in
                            ("goals", "presets", "cases", "search", "refined", "aggregation")))
    readme = tmp_path / "r.md"
    readme.write_text("<!-- solve_times:readme -->\n<!-- /solve_times:readme -->\n")
    st.write_docs({"machine": {"date": "d", "cpu": "c", "cores": 2}, "seeds": [0, 1], "rows": rows, "summary": s},
                  docs=docs, readme=readme)
    d = docs.read_text()
    assert d.count("3.00 → 2.00") == 1                                     # the refined block only
    for block in ("search", "aggregation"):                                # neither has both of its variants
        assert f"<!-- solve_times:{block} -->\n<!-- /solve_times:{block} -->" in d
    rows += [{**r, "variant": "default-aggregation", "wait": 2 * r["wait"]} for r in rows if r["variant"] == "default"]
    st.write_docs({"machine": {"date": "d", "cpu": "c", "cores": 2}, "seeds": [0, 1], "rows": rows,
                   "summary": st.summarize(rows, {})}, docs=docs, readme=readme)
    d = docs.read_text()
    aggregation = d[d.index("<!-- solve_times:aggregation -->"):d.index("<!-- /solve_times:aggregation -->")]
    assert "default-aggregation → default" in aggregation
    assert "| dual_manipulators Δ=0.3 | 4.00 → 2.00 | 6.00 → 3.00 |" in aggregation


def test_the_round4_blocks_come_from_the_round4_run(tmp_path, monkeypatch):
    """A block whose source is an earlier run's JSON is built from that run, not from the one
    being written."""
    st = _harness()
    old = [{**_row("sliding_box/Δ=0.5", v, "scip", seed, w, w, system="sliding_box"), "incumbent_from": "root"}
           for v, waits in (("default-search", (4.0, 6.0)), ("default", (2.0, 3.0))) for seed, w in enumerate(waits)]
    old[0]["branchings"] = {"lp": 7, "external": 0, "pseudo": 0}
    src = tmp_path / "round4.json"
    src.write_text(json.dumps({"rows": old}))
    monkeypatch.setattr(st, "VARIANT_BLOCKS", {"search": ("default-search", "default", src)})
    monkeypatch.setattr(st, "INCUMBENTS_SOURCE", src)
    monkeypatch.setattr(st, "BRANCHINGS_SOURCE", src)
    rows = [_row("sliding_box/Δ=0.5", v, "scip", 0, 1.0, 1.0, system="sliding_box") for v in ("default-search", "default")]
    rows = [{**r, "incumbent_from": "race"} for r in rows]
    docs = tmp_path / "d.md"
    docs.write_text("".join(f"<!-- solve_times:{b} -->\n<!-- /solve_times:{b} -->\n" for b in
                            ("goals", "presets", "cases", "search", "incumbents", "branchings")))
    readme = tmp_path / "r.md"
    readme.write_text("<!-- solve_times:readme -->\n<!-- /solve_times:readme -->\n")
    st.write_docs({"machine": {"date": "d", "cpu": "c", "cores": 2}, "seeds": [0], "rows": rows,
                   "summary": st.summarize(rows, {})}, docs=docs, readme=readme)
    search = docs.read_text().split("<!-- solve_times:search -->")[1]
    assert "| sliding_box Δ=0.5 | 5.00 → 2.50 | 6.00 → 3.00 |" in search
    incumbents = docs.read_text().split("<!-- solve_times:incumbents -->")[1]
    assert "| sliding_box Δ=0.5 | 2 | 2 | 0 | 0 |" in incumbents       # the old run's: two seeds, both at the root
    branchings = docs.read_text().split("<!-- solve_times:branchings -->")[1]
    assert "| sliding_box Δ=0.5 | default-search | 10 (10) | 7 (7) | 0 (0) | 1/1 |" in branchings   # the old run's


def test_harness_records_where_the_restart_rule_found_its_point():
    st = _harness()
    assert st._incumbent_from({"probe": {"incumbent_from": "root"}}) == "root"
    assert st._incumbent_from({"probe": {"incumbent_from": "first incumbent within the search's first nodes"}}) \
        == "first nodes"
    assert st._incumbent_from({"restart": {"incumbent_from": "root of race seed 3"}}) == "race"
    assert st._incumbent_from({"probe": {"incumbent_from": "first incumbent of the search"}}) == "search"
    assert st._incumbent_from({}) is None
    rows = [{**_row("sliding_box/Δ=0.5", "default", "scip", seed, 1.0, 1.0, system="sliding_box"),
             "incumbent_from": how, "restart": how == "race"}
            for seed, how in enumerate(("first nodes", "race", "root", None))]
    table = st.incumbents_table(rows)
    assert "| sliding_box Δ=0.5 | 4 | 1 | 1 | 1 | 0 | 0 | 1 | 1 |" in table
    assert st.incumbents_table([_row("x/Δ=0.1", "default", "scip", 0, 1.0, 1.0)]) == ""   # an older run


def test_a_benchmarks_generated_table_goes_between_its_markers_under_its_source_line(tmp_path):
    from sdlcs.errors import OutputError
    from sdlcs.io.machine import write_generated_table

    page = tmp_path / "p.md"
    page.write_text("a\n<!-- t:begin -->\nold\n<!-- t:end -->\nz\n")
    data = {"machine": {"cpu": "cpu", "cores": 2}, "load_start": 0.5, "load_end": 1.25, "seeds": [0, 1, 2, 3]}
    write_generated_table(page, "<!-- t:begin -->", "<!-- t:end -->", script="benchmarks/x.py",
                          source="benchmarks/results/x.json", data=data, table="| t |", detail="one run",
                          after="What it shows.")
    text = page.read_text()
    assert text.startswith("a\n<!-- t:begin -->") and text.endswith("<!-- t:end -->\nz\n") and "old" not in text
    assert ("Generated by `python benchmarks/x.py --docs-only` from benchmarks/results/x.json (machine: cpu, 2 cores; "
            "load 0.50 / 1.25; SCIP seeds 0-3; one run). What it shows.\n\n| t |") in text
    write_generated_table(page, "<!-- t:begin -->", "<!-- t:end -->", script="s", source="j",
                          data={**data, "seeds": [0, 3, 7]}, table="x")
    assert "SCIP seeds 0, 3, 7)." in page.read_text()
    with pytest.raises(OutputError, match="markers"):
        write_generated_table(page, "<!-- u:begin -->", "<!-- u:end -->", script="s", source="j", data=data, table="x")


def test_refined_params_benchmark_table_from_its_json():
    spec = importlib.util.spec_from_file_location("refined_params_bench", ROOT / "benchmarks" / "refined_params.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    runs = lambda ts: [{"seed": i, "solve_time": t, "nodes": 10 + i, "termination": "optimal",  # noqa: E731
                        "objective": 1.0, "restart": True} for i, t in enumerate(ts)]
    data = {"machine": {"cpu": "c", "cores": 2}, "seeds": [0, 1, 2],
            "results": {"Δ=0.3 N=20": {"without": runs((2.0, 3.0, 13.0)), "default": runs((1.0, 2.0, 5.0))}}}
    table = mod.table(data)
    assert "| dual Δ=0.3 N=20 | 3 | 3.00 → 2.00 | 13.00 → 5.00 | 11 (12) → 11 (12) | 3/3 → 3/3 |" in table
    assert "| **all** | 3 |" in table


def test_exact_windows_tables_from_their_json(tmp_path):
    """Both comparisons of benchmarks/exact_windows.py: round 6's JSON (no ``compare`` key, the
    rollout's) keeps its table, and the heuristics comparison counts the solves that restarted
    and writes between its own markers."""
    spec = importlib.util.spec_from_file_location("exact_windows_bench", ROOT / "benchmarks" / "exact_windows.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def runs(ts, restart=False, obj=2.0):
        return [{"seed": i, "wait": t, "nodes": 3 + i, "termination": "optimal", "objective": obj,
                 "restart": restart, "rollout_found": ""} for i, t in enumerate(ts)]

    old = {"machine": {"cpu": "c", "cores": 2}, "seeds": [0, 1], "time_limit": 30,
           "results": {"dual t=0": {"rollout": runs((1.0, 3.0)), "no-rollout": runs((2.0, 4.0))}}}
    t = mod.table(old)
    assert "| dual t=0 | 2 | 2.00 / 3.00 (4 / 4) | 3.00 / 4.00 (4 / 4) | 0 of 2 | yes (2 pairs) |" in t
    assert "| **sum of waits** | | 4.0 s | 6.0 s | | |" in t
    new = {**old, "compare": "heuristics",
           "results": {"dual t=0": {"off": runs((1.0, 3.0), True), "heuristics": runs((2.0, 4.0), True, 2.5)}}}
    t = mod.table(new)
    assert "refined heuristics off: wait s" in t
    assert "| dual t=0 | 2 | 2.00 / 3.00 (4 / 4) | 3.00 / 4.00 (4 / 4) | 2 of 2 | 0 of 2 | NO (2 pairs) |" in t
    doc = tmp_path / "d.md"
    doc.write_text("<!-- exact-windows:begin -->\nold\n<!-- exact-windows:end -->\n"
                   "<!-- exact-windows-heuristics:begin -->\n<!-- exact-windows-heuristics:end -->\n")
    mod.write_docs(new, doc)
    text = doc.read_text()
    assert "old" in text and "exact_windows.py --compare heuristics --docs-only" in text
    assert "benchmarks/results/exact_windows_heuristics.json" in text
    # round 9's comparison: its own variants, heads and markers
    cont = {**old, "compare": "continue",
            "results": {"box t=0": {"no-lns": runs((1.0, 2.0)), "lns": runs((1.5, 2.5))}}}
    t = mod.table(cont)
    assert "continued search without LNS heuristics: wait s" in t
    assert "| box t=0 | 2 | 1.50 / 2.00 (4 / 4) | 2.00 / 2.50 (4 / 4) | 0 of 2 | 0 of 2 | yes (2 pairs) |" in t
    doc.write_text("<!-- exact-windows-continue:begin -->\n<!-- exact-windows-continue:end -->\n")
    mod.write_docs(cont, doc)
    assert "exact_windows.py --compare continue --docs-only" in doc.read_text()


def test_harness_cases_cover_the_issue():
    st = _harness()
    cs = st.cases(["cartpole", "sliding_box", "dual_manipulators"], ["table", "horizon", "own"])
    labels = {c.label for c in cs}
    assert {"sliding_box Δ=0.1 N=40", "dual_manipulators Δ=0.3 N=30", "dual_manipulators Δ=0.3 N=40",
            "cartpole Δ=0.1 N=40 dt=0.0165", "cartpole det", "two_boxes Δ=0.5"} <= labels
    assert len([c for c in cs if c.group == "table"]) == 15
    refs = st.reference_optima()
    for c in cs:
        if c.group != "own" or c.name == "block_wall":
            assert c.key in refs, c.label                                 # every objective is checked


# ------------------------------------------------------------------ horizon cases (slow)


@pytest.mark.slow
@pytest.mark.parametrize("key", list(HORIZON_REFERENCE), ids=[f"{n}-N{N}" for n, _, N in HORIZON_REFERENCE])
def test_horizon_cases_reach_their_reference(key):
    name, delta, N = key
    overrides = {"N": N, **({"dt": 0.0165} if name == "cartpole" else {})}
    c = _compiled(name, delta, **overrides)
    for seed in (0, 1):
        r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, seed=seed, time_limit=300))
        assert r.termination is Termination.OPTIMAL, (seed, r.message)
        plan_from_result(c, r)
        assert abs(r.objective - HORIZON_REFERENCE[key]) <= 1e-6 * HORIZON_REFERENCE[key], (seed, r.objective)


# ------------------------------------------------------------------ negligible terms


def test_dropping_negligible_terms_is_a_relaxation_bounded_by_its_report():
    """Property, derandomized: over points in the bounds (corners and samples), the cleaned
    rows are never tighter than the old ones and never looser by more than the reported
    relaxation; terms on unbounded columns and terms above the tolerance stay."""
    import numpy as np
    import scipy.sparse as sp

    from sdlcs.solvers.miqp import drop_negligible_terms

    rng = np.random.default_rng(20261224)
    m, n = 40, 8
    lb = np.array([0, 0, -1, 0, -np.inf, 0, 2, 0], float)
    ub = np.array([1, 0, 1, 1e-12, 1, 50, 2, 1], float)        # col 1: fixed at 0; col 3: hair-thin
    dense = rng.normal(size=(m, n)) * rng.choice([1.0, 1e-11, 1e-9, 3e-9, 0.0], size=(m, n))
    dense[:, 4] = 1e-12                                           # unbounded below: must stay
    b = rng.normal(size=m)
    A2, b2, info = drop_negligible_terms(sp.csr_matrix(dense), b, lb, ub)
    D2 = A2.toarray()
    assert np.all(D2[:, 4] == dense[:, 4])
    big = np.abs(dense) * np.maximum(np.abs(np.where(np.isfinite(lb), lb, 0)), np.abs(ub)) > 1e-9
    assert np.all(D2[big] == dense[big])
    assert info["dropped"] > 0 and 0 < info["max_relaxation"] <= n * 1e-9
    box_lo, box_hi = np.where(np.isfinite(lb), lb, -3.0), ub
    corners = np.array([[box_lo[j] if (k >> j) & 1 else box_hi[j] for j in range(n)] for k in range(2 ** n)])
    pts = np.vstack([corners, box_lo + rng.random((500, n)) * (box_hi - box_lo)])
    old = pts @ dense.T - b
    new = pts @ D2.T - b2
    assert np.all(new <= old + 1e-12)                           # rounding of the sums only
    assert np.all(old - new <= info["max_relaxation"] + 1e-12)


def test_scip_reads_no_negligible_term_and_the_compiled_model_keeps_them():
    """The SCIP backend drops the negligible terms from the rows it writes (every preset, both
    formulations, checked on the model SCIP read back); the compiled problem keeps them, since
    it is reused with other bounds on x̄_0 and z."""
    import numpy as np
    import scipy.sparse as sp

    from sdlcs.solvers.miqp import NEGLIGIBLE_TERM

    for name in ("cartpole", "sliding_box", "dual_manipulators"):
        p = sdlcs.get_preset(name)
        for formulation in ("default", "paper"):
            prob = compile_(p.system, p.task, formulation=formulation).problem
            span = np.maximum(np.abs(prob.lb), np.abs(prob.ub))
            A = sp.csr_matrix(prob.A_in)
            A.eliminate_zeros()
            small = np.abs(A.data) * span[A.indices] <= NEGLIGIBLE_TERM
            model, _ = ScipBackend().build(prob, SolverSettings())
            assert model.data["negligible_terms"]["dropped"] == int(small.sum()), (name, formulation)
            n_rows = 0
            for cons in model.getConss():
                if cons.getConshdlrName() != "linear" or not cons.name.startswith("in"):
                    continue                                    # the dynamics' equalities are kept as they are
                n_rows += 1
                for var, coef in model.getValsLinear(cons).items():
                    if var.startswith("v"):
                        assert abs(coef) * span[int(var[1:])] > NEGLIGIBLE_TERM, (name, formulation, cons.name, var)
            assert n_rows > 0
            model.freeProb()


def test_a_compiled_model_reused_at_another_initial_state_matches_a_fresh_compile():
    """The closed loop and the risk allocation re-solve one compiled model (the x0-free
    options) at other initial states.  A term on a column of x̄_0 that is 0 at the compile's x0
    must still be there: the reused fixed-mode QP at a moved x0 equals the one compiled there."""
    import numpy as np

    from sdlcs.formulations.miqpcc import x0_free_options
    from sdlcs.solvers.modesearch import FixedModeQP

    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    x0 = np.asarray(task.x0, float)
    assert np.any(x0 == 0.0)                                      # else the test checks nothing
    c = compile_(p.system, task, **x0_free_options())
    plan = sdlcs.solve(p.system, task)
    moved = x0 + 1e-3 * (x0 == 0.0)
    fresh = compile_(p.system, task.replace(x0=moved), **x0_free_options())
    v_reused, _ = FixedModeQP(c.problem).solve(moved, plan.z)
    v_fresh, _ = FixedModeQP(fresh.problem).solve(moved, plan.z)
    assert v_fresh is not None and v_reused is not None
    assert abs(c.problem.objective(v_reused) - fresh.problem.objective(v_fresh)) <= 1e-7 * max(
        1.0, abs(fresh.problem.objective(v_fresh)))


@pytest.mark.slow
def test_dual_at_40_steps_seed_1_is_solved():
    """The case that found the negligible terms: on one machine the restart's refined model
    (its LP bounds tightened by the cutoff, big-M coefficients down to 7e-11) left SoPlex
    with unresolved numerical trouble at the root, and SCIP ran into the 60 s limit with a
    bound of 0 at the root and a gap of 0.63.  Whether it fails without the cleaning depends on
    the machine; that it solves with it must not."""
    p = sdlcs.get_preset("dual_manipulators", N=40)
    plan = sdlcs.solve(p.system, p.task.with_delta(0.3), settings=SolverSettings(seed=1, time_limit=120))
    assert plan.status == "optimal"
    assert "restart" in plan.info and plan.info["negligible_terms"]["dropped"] > 0   # the refined model's
    assert abs(plan.objective - HORIZON_REFERENCE[("dual_manipulators", 0.3, 40)]) <= 1e-6 * plan.objective


def _continued_heuristics(monkeypatch, options):
    """RINS's, crossover's and shifting's frequencies in the root probe and in the continued
    search of the sliding box at Δ = 0.1 (its root has a point and a small gap: no restart),
    real SCIP end to end."""
    calls = _spy_optimize(monkeypatch)
    c = _compiled("sliding_box", 0.1)
    r = get_backend("scip").solve(c.problem, SolverSettings(mip_gap=1e-6, threads=1, options=options))
    assert r.termination is Termination.OPTIMAL and "restart" not in r.info, r.message
    assert len({k["model"] for k in calls}) == 1 and len(calls) >= 2 and calls[0]["sols"] > 0
    ref = REFERENCE[("sliding_box", 0.1)]
    assert abs(r.objective - ref) <= 1e-6 * ref
    keys = ("rins", "crossover", "shifting")
    return tuple(calls[0][k] for k in keys), tuple(calls[-1][k] for k in keys)


def test_the_continued_search_runs_without_lns_heuristics_unless_asked(monkeypatch):
    """Round 9: after a root with a point and no restart, the same search goes on without
    SCIP's large-neighbourhood heuristics (RINS, crossover, ...) and keeps the others
    (shifting); "default" keeps them all, "off" turns every heuristic off, and a user's own
    heuristic parameter wins."""
    from sdlcs.solvers.scip import CONTINUE_HEURISTICS

    assert CONTINUE_HEURISTICS == "no-lns"
    probe, cont = _continued_heuristics(monkeypatch, {})
    assert probe[0] > 0 and probe[1] > 0 and probe[2] >= 0
    assert cont == (-1, -1, probe[2])
    probe, cont = _continued_heuristics(monkeypatch, {"sdlcs/continue_heuristics": "default"})
    assert cont == probe
    probe, cont = _continued_heuristics(monkeypatch, {"sdlcs/continue_heuristics": "off"})
    assert cont[0] == cont[1] == cont[2] == -1
    probe, cont = _continued_heuristics(monkeypatch, {"heuristics/rins/freq": 7})
    assert probe[0] == cont[0] == 7 and cont[1] == -1


@pytest.mark.parametrize("bad", ["none", None, "lns", "OFF"])
def test_bad_continue_heuristics_is_a_clear_error(bad):
    c = _compiled("cartpole", 0.1)
    with pytest.raises(SolverError, match="sdlcs/continue_heuristics"):
        get_backend("scip").solve(c.problem, SolverSettings(options={"sdlcs/continue_heuristics": bad}))
