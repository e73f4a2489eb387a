"""The whole wait of a plan, over solver seeds: every preset x Δ of Tables I-III, the
deterministic twins and longer horizons, on every installed MIQP backend.

Usage::

    python benchmarks/solve_times.py [--seeds 0-4] [--groups table,horizon,own]
        [--systems cartpole,sliding_box,dual_manipulators] [--variants ours|core|all|default,paper,...]
        [--solvers scip,gurobi] [--time-limit 60] [--out benchmarks/results/solve_times.json]
    python benchmarks/solve_times.py --docs-only [--out ...]     # tables from an existing JSON
    python benchmarks/solve_times.py --baselines only            # add the IPOPT baselines to it

Branch and bound is sensitive to the solver's seed and to the last bits of its input: the
same model can take 10x more nodes under another seed, so a single-seed figure says little.
Every case therefore runs under each of ``--seeds`` (SCIP: random seed shift, permutation
and LP seeds, :func:`sdlcs.solvers.scip.seed_params`; Gurobi: ``Seed``), one thread, gap
1e-6, and the report gives the median and the worst over seeds.

What is timed is the *whole wait* of ``sdlcs.solve``: compile (margins, bound LPs, cuts,
assembly), the backend's model build, the solve, and the verification of the point
(``plan_from_result``).  The reference is Gurobi's ``optimize()`` on the paper's formulation
(``formulation="paper"``), the median over the same seeds, measured in the same run (its
model build is not counted, which favours Gurobi).  Nodes and LP iterations are recorded
beside the times, so that a tree that grew can be told apart from a slower machine.

Runs are interleaved (for each seed, every case, every variant and backend in turn), so that
load on a shared machine hits them alike; the machine and the load average before and after
are in the JSON.  Each (variant, backend) first solves the first case once, untimed: the
first solve of a process pays one-time imports and caches that no seed causes.
``--docs-only`` rewrites the Markdown next to the JSON and the generated blocks of
``docs/solve_speed.md`` and ``README.md`` from the JSON alone.

Cases
-----
``table``    every preset at the Δ of its table and its deterministic twin (N = 20);
``horizon``  the sliding box at N = 40 (Δ = 0.1), the dual manipulators at N = 30 and 40
             (Δ = 0.3), and the cartpole at N = 40 with dt = 0.033 / 2 (the paper's 0.66 s
             horizon at twice the rate; at dt = 0.033 the N = 40 task is infeasible);
``own``      systems unlike the presets (``benchmarks/systems/two_boxes.toml``: two boxes
             with friction and a bumper, seven contacts, N = 30; ``examples/block_wall.toml``:
             one compliant wall and an input box), with no Gurobi reference needed.

Variants
--------
``paper``      the formulation exactly as the paper writes it (one M, nothing added);
``default``    the compiler's defaults (see ``docs/solve_speed.md``);
``sweep``      the defaults, solving the Δ of a table from the smallest Δ up with each plan
               as the MIP start of the next (feasible, since the feasible set grows with Δ),
               and the deterministic twin last (polished starts and cutoffs);
``sweep-plain`` the same sweep with the start passed as it is (``polish=False, cutoff=False``);
``paper+X``    the paper's formulation with one option X switched on;
``default-X``  the defaults with one option X switched off;
``default-convex`` the defaults with SCIP *not* told that the objective is convex (SCIP only):
               the before of ``sdlcs.solvers.scip.CONVEX_PARAMS``, whose effect the
               branchings table shows (branchings on binaries against spatial branchings on
               the continuous variables of the objective's epigraph rows);
``default-search`` the defaults with the racing roots before the first short search of a
               root that found no feasible point (SCIP only): the before of
               ``sdlcs.solvers.scip.SEARCH_NODES``;
``default-refined`` the defaults with SCIP's aggregation separator in every solve (SCIP
               only): the round-3 behaviour, the before of round 4 (the separator off in
               the restart's refined solve);
``default-aggregation`` the separator in the first solve and off in the refined one (SCIP
               only): the round-4 behaviour, the before of round 5 (off in the first and the
               refined solve of a default model, ``sdlcs.solvers.scip.STRENGTHENED_PARAMS``;
               the racing roots keep it);
``default-rollout`` the defaults without the rollout heuristic (SCIP only,
               ``sdlcs/rollout_tries = 0``): the round-5 behaviour, the before of round 6
               (``sdlcs.formulations.rollout``);
``default-heuristics`` the defaults with SCIP's primal heuristics on in the restart's refined
               solve (SCIP only, ``sdlcs/refined_heuristics = "default"``): the round-6
               behaviour, the before of round 7 (``sdlcs.solvers.scip.REFINED_HEURISTICS``);
``default-polish`` the defaults without the polish of the restart's start (``polish=False``):
               the refined solve starts from the root's incumbent as it is, so its start is
               far from the optimum; with ``default-polish-heuristics`` (the same, heuristics
               on in the refined solve) it tests the round-7 default where the start is poor;
``default-single`` the restart's refined solve as one search without an LP-iteration budget
               (round 10's behaviour, the before of round 11); ``default-budget32`` and
               ``default-budget64`` twice and four times round 11's budget.

Baselines (issue 4): ``--baselines on`` also solves ERM [13] at β ∈ {1e3, 1e4, 1e5} and the
chance complementarity of [14] at Δ_z = 0.5 on IPOPT, per preset, from the deterministic MIQP
plan; ``--baselines only`` re-runs just these and replaces them in an existing ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.errors import NoPlanError, SolverLicenseError, VerificationError
from sdlcs.formulations.miqpcc import DEFAULT_OPTIONS
from sdlcs.io.machine import write_json
from sdlcs.solvers.base import SolverSettings, available_backends, get_backend

ROOT = Path(__file__).resolve().parent.parent
#: the harness's result; only a run that writes it updates the docs' tables
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "solve_times.json"

#: option sets; "formulation" selects the preset, the rest override it
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {"formulation": "paper"},
    "default": {},
    "sweep": {},
    "sweep-plain": {"polish": False, "cutoff": False},
    "paper+tight": {"formulation": "paper", "big_m": "tight", "bounds": "lp", "bound_rounds": 2},
    "paper+fix": {"formulation": "paper", "fix_modes": True, "bounds": "lp", "bound_rounds": 2},
    "paper+hull": {"formulation": "paper", "cuts": "hull"},
    "paper+prio": {"formulation": "paper", "priorities": True},
    "paper+ind": {"formulation": "paper", "indicators": True},
    "default-lp": {"bounds": "interval"},
    "default-round2": {"bound_rounds": 1},
    "default-fix": {"fix_modes": False},
    "default-hull": {"cuts": None},
    "default+prio": {"priorities": True},
    "default+ind": {"indicators": True},
    "default-convex": {},
    "default-search": {},
    "default-refined": {},
    "default-aggregation": {},
    "default-rollout": {},
    "default-heuristics": {},
    "default-polish": {"polish": False},
    "default-polish-heuristics": {"polish": False},
    "default-polish-qp": {"polish_qp": "highs"},
    "default-round7": {"polish_qp": "highs", "rollout_candidates": ("relaxation", "zero")},
    "default-lns": {},
    "default-continue-off": {},
    "default-single": {},
    "default-budget32": {},
    "default-budget64": {},
}
#: variants that differ in the backend's parameters, not the formulation (SCIP only):
#: ``default-convex`` is the defaults without ``sdlcs.solvers.scip.CONVEX_PARAMS`` (SCIP not
#: told that the objective's epigraph rows are convex, RENS at SCIP's default node limit),
#: the run before that fix; ``default-search`` is the defaults without the first short search
#: (``sdlcs.solvers.scip.SEARCH_NODES``), the racing roots first as before round 4;
#: ``default-refined`` the defaults with SCIP's aggregation separator in every solve (its
#: default frequency, 10), as before round 4; ``default-aggregation`` the separator in the
#: first solve and off in the restart's refined solve, as in round 4 (the before of round 5,
#: which turned it off in the first solve too, ``sdlcs.solvers.scip.STRENGTHENED_PARAMS``);
#: ``default-rollout`` the defaults without the rollout heuristic, as in round 5 (the before
#: of round 6, ``sdlcs.formulations.rollout``); ``default-heuristics`` SCIP's primal heuristics
#: on in the refined solve, as in round 6 (the before of round 7,
#: ``sdlcs.solvers.scip.REFINED_HEURISTICS``), also with the polish off.  ``default-polish-qp``
#: (a compiler option) polishes the restart's start on HiGHS's sparse QPs, as in round 7 (the
#: before of round 8's polish, ``sdlcs.solvers.modesearch.POLISH_QP``); ``default-round7`` also
#: leaves out the rollout heuristic's rounded candidate (``sdlcs.formulations.rollout.CANDIDATES``):
#: round 7's code, the before of round 8; ``default-lns`` keeps SCIP's large-neighbourhood
#: heuristics in a search that continues after the root, as before round 9
#: (``sdlcs.solvers.scip.CONTINUE_HEURISTICS``), and ``default-continue-off`` turns every
#: heuristic off there (measured, not the default).  ``default-single`` runs the restart's
#: refined solve as one search without an LP-iteration budget, as before round 11
#: (``sdlcs.solvers.scip.REFINED_LP_BUDGET``); ``default-budget32`` and ``default-budget64``
#: double and quadruple the budget (measured, not the default)
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "default-convex": {"constraints/nonlinear/assumeconvex": False, "heuristics/rens/maxnodes": 5000},
    "default-search": {"sdlcs/search_nodes": 0},
    "default-refined": {"separating/aggregation/freq": 10},
    "default-aggregation": {"separating/aggregation/freq": 10,
                            "sdlcs/refined_params": {"separating/aggregation/freq": -1}},
    "default-rollout": {"sdlcs/rollout_tries": 0},
    "default-heuristics": {"sdlcs/refined_heuristics": "default"},
    "default-polish-heuristics": {"sdlcs/refined_heuristics": "default"},
    "default-lns": {"sdlcs/continue_heuristics": "default"},
    "default-continue-off": {"sdlcs/continue_heuristics": "off"},
    "default-single": {"sdlcs/refined_lp_budget": 0},
    "default-budget32": {"sdlcs/refined_lp_budget": 32},
    "default-budget64": {"sdlcs/refined_lp_budget": 64},
}
CORE = ("paper", "default", "sweep", "sweep-plain")
#: backends that run only the core variants (slow or experimental)
CORE_ONLY_SOLVERS = ("highs",)
#: the reference of every ratio: the paper's formulation on Gurobi
REFERENCE_PAIR = ("paper", "gurobi")
#: the pairs run unless --variants says otherwise: ours, and the reference
DEFAULT_PAIRS = (("default", "scip"), REFERENCE_PAIR)

#: The goals of issue 18 (whole wait of default / scip).
GOAL_MEDIAN_RATIO = 0.5
GOAL_WORST_RATIO = 1.0
GOAL_DUAL_SECONDS = 2.0
GOAL_HORIZON_SECONDS = {("sliding_box", 40): 1.0, ("dual_manipulators", 40): 5.0}
#: relative agreement with the stored reference optima
OBJECTIVE_TOL = 1e-6


@dataclass(frozen=True)
class Case:
    """One planning problem: a preset at Δ (None: the deterministic twin), with overrides."""

    system: str
    delta: float | None
    group: str = "table"
    overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def N(self) -> int:
        return int(self.overrides.get("N", self.problem()[1].N))

    @property
    def name(self) -> str:
        """The preset name, or the stem of a system file."""
        return Path(self.system).stem if self.system.endswith(".toml") else self.system

    @property
    def label(self) -> str:
        d = "det" if self.delta is None else f"Δ={self.delta:g}"
        extra = " ".join(f"{k}={v:g}" for k, v in self.overrides.items())
        return f"{self.name} {d}" + (f" {extra}" if extra else "")

    @property
    def key(self) -> str:
        """A JSON-safe identifier."""
        return self.label.replace(" ", "/")

    def problem(self) -> tuple[Any, Any, str]:
        system = str(ROOT / self.system) if self.system.endswith(".toml") else self.system
        p = sdlcs.get_preset(system, **self.overrides)
        task = p.task if self.delta is None else p.task.with_delta(self.delta)
        return p, task, ("deterministic" if self.delta is None else "miqpcc")


#: The horizon cases (module docstring).
HORIZON_CASES: tuple[Case, ...] = (
    Case("sliding_box", 0.1, "horizon", {"N": 40}),
    Case("dual_manipulators", 0.3, "horizon", {"N": 30}),
    Case("dual_manipulators", 0.3, "horizon", {"N": 40}),
    Case("cartpole", 0.1, "horizon", {"N": 40, "dt": 0.0165}),
)


#: Systems of our own, unlike the presets, on which the defaults are also judged
#: (docs/solve_speed.md): seven contacts in two friction blocks over 30 steps, and one
#: compliant wall with an input box.
OWN_CASES: tuple[Case, ...] = (
    Case("benchmarks/systems/two_boxes.toml", 0.5, "own"),
    Case("benchmarks/systems/two_boxes.toml", 0.1, "own"),
    Case("examples/block_wall.toml", 0.1, "own"),
)


def cases(systems: list[str], groups: list[str]) -> list[Case]:
    """The cases of ``groups`` on ``systems``, each system's table in sweep order (smallest Δ
    first, the deterministic twin last)."""
    out: list[Case] = []
    for name in systems:
        if "table" in groups:
            p = sdlcs.get_preset(name)
            out += [Case(name, d) for d in sorted(p.table_deltas)] + [Case(name, None)]
        if "horizon" in groups:
            out += [c for c in HORIZON_CASES if c.system == name]
    if "own" in groups:
        out += list(OWN_CASES)
    return out


def _load_module(path: Path, name: str) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except Exception:  # noqa: BLE001 - references are optional for the harness
        return None
    return mod


def reference_optima() -> dict[str, float]:
    """The stored reference optima of the tests, by :attr:`Case.key` (the presets' table and
    horizon cases, and Gurobi's optimum of ``examples/block_wall.toml``)."""
    out: dict[str, float] = {}
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        mod = _load_module(ROOT / "tests" / "test_formulation_options.py", "_ref_options")
        if mod is not None:
            for (name, d), v in mod.REFERENCE.items():
                out[Case(name, d).key] = float(v)
        mod = _load_module(ROOT / "tests" / "test_solve_speed.py", "_ref_speed")
        if mod is not None:
            for (name, d, N), v in getattr(mod, "HORIZON_REFERENCE", {}).items():
                c = next((h for h in HORIZON_CASES if h.system == name and h.delta == d and h.N == N), None)
                if c is not None:
                    out[c.key] = float(v)
        mod = _load_module(ROOT / "tests" / "test_scip_convex.py", "_ref_convex")
        if mod is not None:
            out[Case("examples/block_wall.toml", 0.1, "own").key] = float(mod.BLOCK_WALL_OPTIMUM)
    finally:
        sys.path.pop(0)
    return out


def _backend(name: str) -> Any:
    """A registered backend, or the unregistered HiGHS outer-approximation backend."""
    from sdlcs.solvers.base import BACKENDS

    if name == "highs" and name not in BACKENDS:
        from sdlcs.solvers.highs import HighsBackend

        return HighsBackend()
    return get_backend(name, kind="miqp")


#: What a row keeps of the restart's information (``info["restart"]`` of the SCIP backend).
RESTART_PHASES = ("root_time", "root_nodes", "root_gap", "refine_time", "polish_time", "polish_qps",
                  "start_cost", "polished_cost", "refined_attempts")


def run_one(case: Case, variant: str, solver: str, seed: int, time_limit: float, start: Any = None) -> dict[str, Any]:
    """One whole wait: compile, backend build, solve, verification."""
    p, task, method = case.problem()
    kw = dict(VARIANTS[variant])
    if start is not None:
        kw["start"] = start
    t0 = time.perf_counter()
    c = compile_(p.system, task, method, **kw)
    compile_time = time.perf_counter() - t0
    options = {"sdlcs/statistics": True, **SOLVER_OPTIONS.get(variant, {})} if solver == "scip" else {}
    settings = SolverSettings(mip_gap=1e-6, threads=1, time_limit=time_limit, seed=seed, options=options)
    try:
        res = _backend(solver).solve(c.problem, settings)
    except SolverLicenseError:
        return {"status": "licence"}
    t1 = time.perf_counter()
    try:
        plan = plan_from_result(c, res, settings)
        status, x = "ok", plan.point
    except (NoPlanError, VerificationError) as exc:
        status, x = f"no plan: {exc}"[:200], None
    verify_time = time.perf_counter() - t1
    bd = c.info.get("build_breakdown", {})
    return {"status": status, "termination": res.termination.value, "objective": res.objective,
            "bound": res.bound, "gap": res.gap, "nodes": int(res.nodes),
            "lp_iterations": int(res.info.get("lp_iterations", 0)), "restart": "restart" in res.info,
            "incumbent_from": _incumbent_from(res.info),
            # the first model's rollout heuristic (calls, rejected points, the candidate SCIP took)
            "rollout": (res.info.get("restart") or {}).get("rollout") or res.info.get("rollout"),
            # the restart's fixed phases (the first model's root, the re-compile with its polish)
            "restart_phases": {k: v for k, v in (res.info.get("restart") or {}).items()
                               if k in RESTART_PHASES} or None,
            "branchings": res.info.get("branchings"),
            "solver_version": res.solver_version, "compile_time": compile_time,
            "bounds_time": bd.get("bounds", 0.0), "start_time": bd.get("start", 0.0),
            "backend_build_time": res.build_time, "solve_time": res.solve_time, "verify_time": verify_time,
            "wait": compile_time + res.build_time + res.solve_time + verify_time, "x": x}


def _incumbent_from(info: dict[str, Any]) -> str | None:
    """Where SCIP's restart rule found the point it judged the root by: "root", "first nodes"
    (the short search), "race" (a racing root), "search" (the search run on to its first
    incumbent), "none"; None when the rule did not run (another backend, a MIP start)."""
    how = (info.get("restart") or info.get("probe") or {}).get("incumbent_from")
    if how is None:
        return None
    for key, short in (("root of race", "race"), ("first nodes", "first nodes"), ("of the search", "search")):
        if key in how:
            return short
    return how


def incumbents_table(rows: list[dict[str, Any]], variant: str = "default") -> str:
    """Per case, on SCIP with ``variant``: at how many seeds the restart rule's point came from
    the root, the short search's first nodes, a racing root or the search run on, at how many
    the root solved the problem so that the rule did not run, and at how many the rule
    restarted.  Empty if the rows carry no such record (older runs)."""
    rs = [r for r in rows if r["solver"] == "scip" and r["variant"] == variant and "incumbent_from" in r]
    if not rs:
        return ""
    kinds = ("root", "first nodes", "race", "search", "none")
    lines = ["| case | seeds | " + " | ".join(kinds) + " | solved at the root | restarted |",
             "|---|---|" + "---|" * (len(kinds) + 2)]
    for label in dict.fromkeys(r["label"] for r in rs):
        mine = [r for r in rs if r["label"] == label]
        cnt = [sum(r["incumbent_from"] == k for r in mine) for k in kinds]
        lines.append(f"| {label} | {len(mine)} | " + " | ".join(map(str, cnt)) +
                     f" | {sum(r['incumbent_from'] is None for r in mine)} | {sum(bool(r.get('restart')) for r in mine)} |")
    return "\n".join(lines)


def _pairs(variants: list[str], solvers: list[str]) -> list[tuple[str, str]]:
    pairs = [(v, s) for v in variants for s in solvers
             if (v in CORE or s not in CORE_ONLY_SOLVERS) and (v not in SOLVER_OPTIONS or s == "scip")]
    if "gurobi" in solvers and REFERENCE_PAIR not in pairs:
        pairs.append(REFERENCE_PAIR)
    return pairs


def run(case_list: list[Case], seeds: list[int], pairs: list[tuple[str, str]], time_limit: float,
        log=sys.stderr) -> list[dict[str, Any]]:
    """Every (case, variant, solver, seed): one record each (module docstring)."""
    out: list[dict[str, Any]] = []
    refused: set[tuple[str, int, str]] = set()
    # One untimed solve per (variant, solver) first: the first solve of a process also pays
    # one-time imports and caches (0.33 s more than the next on the cartpole), which no
    # solver seed causes and a user pays once, not per plan.
    for v, s in pairs:
        if case_list:
            w = run_one(case_list[0], v, s, seeds[0] if seeds else 0, time_limit)
            print(f"{'(warm-up) ' + case_list[0].label:<38} {v:<12} {s:<7} {w['status']}", file=log, flush=True)
    for seed in seeds:
        prev: dict[tuple[str, str, str], Any] = {}
        for case in case_list:
            for v, s in pairs:
                base = {"case": case.key, "label": case.label, "system": case.name, "delta": case.delta,
                        "N": case.N, "group": case.group, "overrides": case.overrides, "variant": v, "solver": s,
                        "seed": seed}
                if (case.name, case.N, s) in refused:
                    out.append({**base, "status": "licence"})
                    continue
                sweep_key = (case.name, v, s)
                start = prev.get(sweep_key) if v.startswith("sweep") and case.group == "table" else None
                r = run_one(case, v, s, seed, time_limit, start=start)
                if r["status"] == "licence":
                    refused.add((case.name, case.N, s))
                    out.append({**base, "status": "licence"})
                    print(f"{case.label:<38} {v:<12} {s:<7} seed {seed}  licence", file=log, flush=True)
                    continue
                x = r.pop("x")
                if v.startswith("sweep") and x is not None:
                    prev[sweep_key] = x
                out.append({**base, **r})
                print(f"{case.label:<38} {v:<12} {s:<7} seed {seed}  {r['termination']:<9} obj={r['objective']:.10g} "
                      f"wait={r['wait']:.3f}s (compile {r['compile_time']:.3f}, solve {r['solve_time']:.3f}) "
                      f"nodes={r['nodes']} lp_it={r['lp_iterations']}", file=log, flush=True)
    return out


BASELINES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("erm", {"beta": 1e3}), ("erm", {"beta": 1e4}), ("erm", {"beta": 1e5}), ("ccc-nlp", {"delta_z": 0.5}))


def run_baselines(systems: list[str], repeats: int, log=sys.stderr) -> list[dict[str, Any]]:
    """ERM and the NLP chance complementarity on IPOPT (module docstring): one row per case."""
    from sdlcs.api import plan_from_result
    from sdlcs.errors import NoPlanError

    out = []
    for name in systems:
        p = sdlcs.get_preset(name)
        t0 = time.perf_counter()
        init = sdlcs.solve(p.system, p.task, method="deterministic", mip_gap=1e-6)
        init_time = time.perf_counter() - t0
        for method, opts in BASELINES:
            rs = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                c = compile_(p.system, p.task, method, init=init, **opts)
                compile_time = time.perf_counter() - t0
                res = get_backend("ipopt", kind="nlp").solve(c.problem, SolverSettings())
                try:
                    plan = plan_from_result(c, res)
                    info, status = plan.info, "ok"
                except NoPlanError as exc:
                    info, status = dict(res.info), f"no plan: {exc}"[:200]
                rs.append({"status": status, "termination": res.termination.value, "objective": res.objective,
                           "iterations": res.nodes, "converged": bool(info.get("converged", False)),
                           "complementarity_residual": info.get("complementarity_residual"),
                           "homotopy_steps": info.get("homotopy_steps"), "compile_time": compile_time,
                           "build_time": compile_time + res.build_time, "solve_time": res.solve_time,
                           "solver_version": res.solver_version})
            med = lambda k: statistics.median(r[k] for r in rs)  # noqa: E731
            last = rs[-1]
            label = ", ".join(f"{k}={v:g}" for k, v in opts.items())
            row = {**last, "system": name, "delta": None, "method": method, "variant": label, "solver": "ipopt",
                   "init": "deterministic", "init_time": init_time, "build_time": med("build_time"),
                   "solve_time": med("solve_time"), "solve_times": [r["solve_time"] for r in rs], "runs": len(rs)}
            out.append(row)
            print(f"{name:<18} {method:<8} {label:<12} ipopt   {row['termination']:<10} obj={row['objective']:.10g} "
                  f"build={row['build_time']:.3f}s solve={row['solve_time']:.3f}s iters={row['iterations']}",
                  file=log, flush=True)
    return out


def baselines_markdown(rows: list[dict[str, Any]], miqp_rows: list[dict[str, Any]]) -> str:
    """The baselines beside the MIQPCC's default path on the same preset (median over Δ)."""
    if not rows:
        return ""
    lines = ["", "## Baselines on IPOPT (issue 4), beside the MIQPCC", "",
             "ERM [13] and the chance complementarity of [14] are NLPs (no Δ: [14] at Δ_z = 0.5 is "
             "complementarity on the mean), started from the deterministic MIQP plan (*init s*, solved "
             "once per preset, not included in *solve s*). *MIQPCC s* is the median solve time of the "
             "default path (default / scip) over the table's Δ in the same run.", "",
             "| system | method | setting | status | objective | iterations | converged | build s | solve s "
             "| init s | MIQPCC s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mi = [q["solve_time"] for q in miqp_rows if q["system"] == r["system"] and q.get("status") == "ok"
              and q["variant"] == "default" and q["solver"] == "scip" and q["delta"] is not None
              and q.get("group", "table") == "table"]
        ms = f"{statistics.median(mi):.3f}" if mi else "n/a"
        lines.append(f"| {r['system']} | {r['method']} | {r['variant']} | {r['termination']} | {r['objective']:.8g} "
                     f"| {r['iterations']} | {'yes' if r['converged'] else 'NO'} | {r['build_time']:.3f} "
                     f"| {r['solve_time']:.3f} | {r['init_time']:.2f} | {ms} |")
    return "\n".join(lines) + "\n"




def _ok(r: dict[str, Any]) -> bool:
    return r.get("status") == "ok"


def gurobi_reference(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Per case: the median over seeds of Gurobi's solve time on the paper's formulation."""
    by: dict[str, list[float]] = {}
    for r in rows:
        if (r["variant"], r["solver"]) == REFERENCE_PAIR and _ok(r) and r["termination"] == "optimal":
            by.setdefault(r["case"], []).append(r["solve_time"])
    return {k: statistics.median(v) for k, v in by.items()}


def _cell(rows: list[dict[str, Any]], ref: float | None, refobj: float | None) -> dict[str, Any]:
    ok = [r for r in rows if _ok(r)]
    if not ok:
        return {"runs": len(rows), "status": rows[0].get("status", "none") if rows else "none"}
    waits = [r["wait"] for r in ok]
    nodes = [r["nodes"] for r in ok]
    med = lambda k: statistics.median(r[k] for r in ok)  # noqa: E731
    cell: dict[str, Any] = {
        "runs": len(rows), "ok": len(ok), "all_optimal": all(r["termination"] == "optimal" for r in ok),
        "wait_median": statistics.median(waits), "wait_worst": max(waits), "wait_min": min(waits),
        "solve_median": med("solve_time"), "compile_median": med("compile_time"), "bounds_median": med("bounds_time"),
        "backend_build_median": med("backend_build_time"), "verify_median": med("verify_time"),
        "nodes_median": statistics.median(nodes), "nodes_min": min(nodes), "nodes_max": max(nodes),
        "lp_iterations_median": med("lp_iterations"), "restarts": sum(bool(r.get("restart")) for r in ok)}
    if ref:
        ratios = [w / ref for w in waits]
        cell.update(ratio_median=statistics.median(ratios), ratio_worst=max(ratios),
                    solve_ratio_median=statistics.median(r["solve_time"] for r in ok) / ref)
    objs = [r["objective"] for r in ok]
    cell["objective_spread"] = (max(objs) - min(objs)) / max(abs(statistics.median(objs)), 1e-12)
    if refobj is not None:
        cell["reference"] = refobj
        cell["objective_error"] = max(abs(o - refobj) for o in objs) / abs(refobj)
    return cell


def summarize(rows: list[dict[str, Any]], refs: dict[str, float]) -> dict[str, Any]:
    """Per (case, variant, solver) distributions over seeds, and the goals of issue 18."""
    gref = gurobi_reference(rows)
    keys = list(dict.fromkeys((r["case"], r["variant"], r["solver"]) for r in rows))
    cells = []
    for case, v, s in keys:
        rs = [r for r in rows if (r["case"], r["variant"], r["solver"]) == (case, v, s)]
        c = _cell(rs, gref.get(case), refs.get(case))
        first = rs[0]
        cells.append({"case": case, "label": first["label"], "system": first["system"], "delta": first["delta"],
                      "N": first["N"], "group": first["group"], "variant": v, "solver": s,
                      "gurobi_reference": gref.get(case), **c})
    ours = [r for r in rows if (r["variant"], r["solver"]) == DEFAULT_PAIRS[0] and _ok(r)]
    goals = []
    small = [r for r in ours if r["group"] == "table" and r["system"] in ("cartpole", "sliding_box")
             and r["case"] in gref]
    if small:
        ratios = [r["wait"] / gref[r["case"]] for r in small]
        worst = max(small, key=lambda r: r["wait"] / gref[r["case"]])
        goals.append({"goal": "cartpole and sliding box (table cases and twins): median whole-wait ratio",
                      "target": f"<= {GOAL_MEDIAN_RATIO:g}", "measured": f"{statistics.median(ratios):.2f}",
                      "met": statistics.median(ratios) <= GOAL_MEDIAN_RATIO})
        goals.append({"goal": "cartpole and sliding box: worst case and seed",
                      "target": f"<= {GOAL_WORST_RATIO:g}",
                      "measured": f"{max(ratios):.2f} ({worst['label']}, seed {worst['seed']})",
                      "met": max(ratios) <= GOAL_WORST_RATIO})
        for name in ("cartpole", "sliding_box"):
            rr = [r["wait"] / gref[r["case"]] for r in small if r["system"] == name]
            if rr:
                goals.append({"goal": f"{name}: median (worst) ratio", "target": "(per preset)",
                              "measured": f"{statistics.median(rr):.2f} ({max(rr):.2f})", "met": None})
    dual = [r for r in ours if r["group"] == "table" and r["system"] == "dual_manipulators"]
    if dual:
        w = max(dual, key=lambda r: r["wait"])
        goals.append({"goal": "dual manipulators: every case and seed", "target": f"<= {GOAL_DUAL_SECONDS:g} s",
                      "measured": f"{w['wait']:.2f} s ({w['label']}, seed {w['seed']}); median "
                                  f"{statistics.median(r['wait'] for r in dual):.2f} s",
                      "met": w["wait"] <= GOAL_DUAL_SECONDS})
    for (name, N), target in GOAL_HORIZON_SECONDS.items():
        hr = [r for r in ours if r["group"] == "horizon" and r["system"] == name and r["N"] == N]
        if hr:
            w = max(hr, key=lambda r: r["wait"])
            goals.append({"goal": f"{name} at N = {N}: every seed", "target": f"<= {target:g} s",
                          "measured": f"{w['wait']:.2f} s (seed {w['seed']}); median "
                                      f"{statistics.median(r['wait'] for r in hr):.2f} s",
                          "met": w["wait"] <= target})
    # ours and the reference; not the other pairs of a --variants run (the "before" of a fix,
    # or the default formulation on Gurobi, whose points are judged in the per-case tables)
    checked = [r for r in rows if r["case"] in refs and r.get("status") != "licence"
               and (r["variant"], r["solver"]) in DEFAULT_PAIRS]
    if checked:
        good = [r for r in checked if _ok(r)]
        err = max((abs(r["objective"] - refs[r["case"]]) / abs(refs[r["case"]]) for r in good), default=float("nan"))
        bad = [r for r in checked if not _ok(r) or r["termination"] != "optimal"]
        what = f"{err:.1e} over {len(good)} runs"
        if bad:
            what += f"; {len(bad)} runs without a proved optimum (" + ", ".join(
                f"{r['label']} {r['variant']}/{r['solver']} seed {r['seed']}: {r.get('termination', r['status'])}"
                for r in bad[:4]) + ("..." if len(bad) > 4 else "") + ")"
        goals.append({"goal": "objective against the stored references, every run", "target": f"<= {OBJECTIVE_TOL:g}",
                      "measured": what, "met": err <= OBJECTIVE_TOL and not bad})
    own = [r for r in rows if (r["variant"], r["solver"]) == DEFAULT_PAIRS[0] and r["group"] == "own"]
    if own:
        bad = [r for r in own if not _ok(r) or r["termination"] != "optimal"]
        w = max((r for r in own if _ok(r)), key=lambda r: r["wait"], default=None)
        goals.append({"goal": "own systems: every case and seed proved optimal (no time goal)", "target": "optimal",
                      "measured": (f"{len(own) - len(bad)} of {len(own)}" + (f"; worst wait {w['wait']:.2f} s "
                                   f"({w['label']}, seed {w['seed']})" if w else "")),
                      "met": not bad})
    return {"gurobi_reference": gref, "cells": cells, "goals": goals}


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "" if v is None else format(v, spec)


def _met(m: bool | None) -> str:
    return "" if m is None else ("met" if m else "**NOT met**")


def goals_table(summary: dict[str, Any]) -> str:
    lines = ["| goal | target | measured | |", "|---|---|---|---|"]
    lines += [f"| {g['goal']} | {g['target']} | {g['measured']} | {_met(g['met'])} |" for g in summary["goals"]]
    return "\n".join(lines)


def cases_table(summary: dict[str, Any], pair: tuple[str, str] = DEFAULT_PAIRS[0]) -> str:
    """Per case: ours over seeds against Gurobi on the paper's formulation."""
    lines = ["| case | Gurobi (paper) s | Gurobi nodes | wait s, median | worst | ratio, median | worst "
             "| nodes, median (min-max) | compile s | solve s | verify s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    gnodes = {c["case"]: c for c in summary["cells"] if (c["variant"], c["solver"]) == REFERENCE_PAIR}
    for c in summary["cells"]:
        if (c["variant"], c["solver"]) != pair:
            continue
        g = gnodes.get(c["case"], {})
        gs = _fmt(c.get("gurobi_reference")) or g.get("status", "n/a")
        gn = f"{g['nodes_median']:.0f}" if "nodes_median" in g else ""
        if "wait_median" not in c:
            lines.append(f"| {c['label']} | {gs} | {gn} | {c.get('status')} | | | | | | | |")
            continue
        flag = "" if c["all_optimal"] else " (not all optimal)"
        lines.append(f"| {c['label']}{flag} | {gs} | {gn} | {c['wait_median']:.3f} | {c['wait_worst']:.3f} "
                     f"| {_fmt(c.get('ratio_median'), '.2f')} | {_fmt(c.get('ratio_worst'), '.2f')} "
                     f"| {c['nodes_median']:.0f} ({c['nodes_min']}-{c['nodes_max']}) | {c['compile_median']:.3f} "
                     f"| {c['solve_median']:.3f} | {c['verify_median']:.4f} |")
    return "\n".join(lines)


def readme_table(summary: dict[str, Any]) -> str:
    """Per preset and group: the distribution of the whole wait of default / scip.

    Each column is the median over the group's cases of each case's median over seeds, and
    in brackets the worst single run; the goals table pools the runs instead (the median
    over every case and seed), so its median ratio may differ from this one."""
    pair = DEFAULT_PAIRS[0]
    lines = ["| system | cases | Gurobi (paper) s, median of the cases | **default / SCIP** wait s, median of the "
             "cases' medians (worst run) | ratio to Gurobi, median of the cases' medians (worst run) "
             "| nodes, median of the cases' medians (max) |", "|---|---|---|---|---|---|"]
    groups = list(dict.fromkeys((c["system"], c["group"], c["N"]) for c in summary["cells"]))
    for name, group, N in groups:
        cs = [c for c in summary["cells"] if (c["system"], c["group"], c["N"]) == (name, group, N)
              and (c["variant"], c["solver"]) == pair and "wait_median" in c]
        if not cs:
            continue
        rest = [c["label"].split(" ", 1)[1] for c in cs]
        what = ("table Δ + twin" if group == "table" else
                ", ".join(rest) if all("N=" in r for r in rest) else f"N={N}: " + ", ".join(rest))
        gr = [c["gurobi_reference"] for c in cs if c.get("gurobi_reference")]
        ratio = ""
        if all(c.get("ratio_median") is not None for c in cs):
            ratio = (f"{statistics.median(c['ratio_median'] for c in cs):.2f} "
                     f"({max(c['ratio_worst'] for c in cs):.2f})")
        lines.append(f"| {name} | {what} | {_fmt(statistics.median(gr)) if gr else 'licence'} "
                     f"| {statistics.median(c['wait_median'] for c in cs):.3f} ({max(c['wait_worst'] for c in cs):.3f}) "
                     f"| {ratio or 'n/a'} | {statistics.median(c['nodes_median'] for c in cs):.0f} "
                     f"({max(c['nodes_max'] for c in cs)}) |")
    return "\n".join(lines)


#: The harness at the commit before issue 18's changes, for the nodes table of the docs.
BEFORE = ROOT / "benchmarks" / "results" / "solve_times_before.json"


def compare_table(before: list[dict[str, Any]], rows: list[dict[str, Any]]) -> str:
    """Nodes and LP iterations of default / scip per case, before against now (load-independent; the
    machine still moves them)."""
    pair = DEFAULT_PAIRS[0]

    def by_case(rs: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
        out: dict[str, list[dict[str, Any]]] = {}
        for r in rs:
            if (r["variant"], r["solver"]) == pair and r.get("status") != "licence":
                out.setdefault(r["label"], []).append(r)
        return out

    def dist(rs: list[dict[str, Any]], key: str) -> str:
        v = [r[key] for r in rs if key in r]
        return f"{statistics.median(v):.0f} ({max(v)})" if v else "-"

    def proved(rs: list[dict[str, Any]]) -> str:
        return f"{sum(_ok(r) and r['termination'] == 'optimal' for r in rs)}/{len(rs)}"

    b, a = by_case(before), by_case(rows)
    lines = ["| case | nodes before, median (max) | now | LP iterations before | now | proved optimal before | now |",
             "|---|---|---|---|---|---|---|"]
    for label, rs in a.items():
        bs = b.get(label, [])
        lines.append(f"| {label} | {dist(bs, 'nodes')} | {dist(rs, 'nodes')} | {dist(bs, 'lp_iterations')} "
                     f"| {dist(rs, 'lp_iterations')} | {proved(bs) if bs else '-'} | {proved(rs)} |")
    return "\n".join(lines)


def branchings_table(rows: list[dict[str, Any]]) -> str:
    """Per case and SCIP variant: nodes, branchings on binaries (SCIP's ``BranchLP``) and on
    external candidates (``BranchExt``: spatial branching on continuous variables), median
    (max) over seeds, and how many seeds proved the optimum."""
    lines = ["| case | variant | nodes, median (max) | binary branchings | continuous branchings | proved |",
             "|---|---|---|---|---|---|"]
    keys = list(dict.fromkeys((r["label"], r["variant"]) for r in rows
                              if r["solver"] == "scip" and r.get("branchings") is not None))
    for label, v in keys:
        rs = [r for r in rows if (r["label"], r["variant"], r["solver"]) == (label, v, "scip") and r.get("branchings")]

        def dist(vals: list[int]) -> str:
            return f"{statistics.median(vals):.0f} ({max(vals)})"

        lines.append(f"| {label} | {v} | {dist([r['nodes'] for r in rs])} "
                     f"| {dist([r['branchings']['lp'] + r['branchings']['pseudo'] for r in rs])} "
                     f"| {dist([r['branchings']['external'] for r in rs])} "
                     f"| {sum(_ok(r) and r['termination'] == 'optimal' for r in rs)}/{len(rs)} |")
    return "\n".join(lines)



#: The committed runs of rounds 4-10 of issue 18: the page's round-4 to 10 sections (and
#: round 2's branchings, measured again in round 5 with ``default-convex``) are generated
#: from them, so that each section's text and its tables stay one run.
ROUND4 = ROOT / "benchmarks" / "results" / "solve_times_round4.json"
ROUND5 = ROOT / "benchmarks" / "results" / "solve_times_round5.json"
ROUND6 = ROOT / "benchmarks" / "results" / "solve_times_round6.json"
ROUND7 = ROOT / "benchmarks" / "results" / "solve_times_round7.json"
ROUND8 = ROOT / "benchmarks" / "results" / "solve_times_round8.json"
ROUND9 = ROOT / "benchmarks" / "results" / "solve_times_round9.json"
#: Round 11's run of the refined search's LP-iteration budget (the dual manipulators, seeds 0-9,
#: ``--variants default,default-single,default-budget32,default-budget64``).
BUDGET_RUN = ROOT / "benchmarks" / "results" / "solve_times_budget.json"
ROUND10 = ROOT / "benchmarks" / "results" / "solve_times_round10.json"
#: Round 11's committed run (the refined LP budget), the before of round 12's model change.
ROUND11 = ROOT / "benchmarks" / "results" / "solve_times_round11.json"
#: Round 7's run of the restart's refined solve from an unpolished start (the dual manipulators,
#: ``--variants default-polish,default-polish-heuristics``).
POOR_START = ROOT / "benchmarks" / "results" / "solve_times_poor_start.json"

#: Generated blocks of docs/solve_speed.md that compare a "before" variant with an "after"
#: one in the same run (:func:`variants_table`), by block name: (before, after, the run's
#: JSON, None for the run being written).  Round 4's two changes come from its own run.
VARIANT_BLOCKS: dict[str, tuple[str, str, Path | None]] = {
    "search": ("default-search", "default", ROUND4), "refined": ("default-refined", "default", ROUND4),
    "aggregation": ("default-aggregation", "default", ROUND5), "rollout": ("default-rollout", "default", ROUND6),
    "heuristics": ("default-heuristics", "default", ROUND7), "polish-qp": ("default-polish-qp", "default", ROUND8),
    "round8": ("default-round7", "default", ROUND8), "continue": ("default-lns", "default", ROUND9),
    "budget": ("default-single", "default", BUDGET_RUN),
    "poor-start": ("default-polish-heuristics", "default-polish", POOR_START)}
#: Generated blocks that compare the nodes of two runs (:func:`compare_table`): (before, after;
#: None for the run being written): the commit before issue 18 against the committed run, and
#: round 9's run against round 10's, and round 11's against the committed run (rounds 10 and 12
#: changed the model, not the search, so they have no "before" variant; their nodes compare
#: across runs on the same machine and environment).
COMPARE_BLOCKS: dict[str, tuple[Path, Path | None]] = {"before": (BEFORE, None), "round10": (ROUND9, ROUND10),
                                                       "round12": (ROUND11, None)}
# (when round 12's run is archived, pin it here as "round12": (ROUND11, ROUND12), as round 10's was)
#: The run of the ``incumbents`` block (where the restart rule found its point), part of the
#: round-4 section (None: the run being written).
INCUMBENTS_SOURCE: Path | None = ROUND4
#: The run of the ``branchings`` block (round 2's section; it needs the ``default-convex`` variant).
BRANCHINGS_SOURCE: Path | None = ROUND5


def _rows_of(path: Path | None, payload: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of the run in ``path`` (None: ``payload``'s)."""
    return payload["rows"] if path is None else json.loads(path.read_text())["rows"]


def variants_table(summary: dict[str, Any], before: str, after: str = "default") -> str:
    """Per case, the SCIP variant ``before`` against ``after`` in the same run: wait and
    nodes, median (worst) over seeds, and the change of the median and of the worst wait.
    Cases where either variant has no run with a plan are left out; empty if the run lacks
    ``before``."""
    cells = {(c["label"], c["variant"]): c for c in summary["cells"] if c["solver"] == "scip" and c.get("ok")}
    labels = [lab for lab, v in cells if v == after and (lab, before) in cells]
    if not labels:
        return ""
    lines = [f"| case | wait s, {before} → {after}: median | worst | nodes, median (max) | "
             "median, after / before | worst, after / before |", "|---|---|---|---|---|---|"]
    for lab in labels:
        b, a = cells[(lab, before)], cells[(lab, after)]
        lines.append(f"| {lab} | {b['wait_median']:.2f} → {a['wait_median']:.2f} | {b['wait_worst']:.2f} → "
                     f"{a['wait_worst']:.2f} | {b['nodes_median']:.0f} ({b['nodes_max']}) → {a['nodes_median']:.0f} "
                     f"({a['nodes_max']}) | {a['wait_median'] / b['wait_median']:.2f} | "
                     f"{a['wait_worst'] / b['wait_worst']:.2f} |")
    return "\n".join(lines)


def markdown(payload: dict[str, Any]) -> str:
    meta, summary = payload["machine"], payload["summary"]
    load = payload.get("load", {})
    lines = [f"# Solve times over seeds ({meta['date']}, {meta['cpu']}, {meta['cores']} cores, load "
             f"{load.get('before', '?')} before, {load.get('after', '?')} after; seeds {payload['seeds']}, "
             "1 thread, gap 1e-6)", "",
             "*Wait* is the whole wait of a plan: compile (bound LPs, cuts), backend build, solve and verification. "
             "*Ratio* is a wait over the median over seeds of Gurobi's solve time on the paper's formulation in the "
             "same run. Medians and worst cases are over seeds.", "", "## Goals", "", goals_table(summary), "",
             "## Per preset", "", readme_table(summary), "", "## Per case: default / scip", "", cases_table(summary)]
    others = list(dict.fromkeys((c["variant"], c["solver"]) for c in summary["cells"]
                                if (c["variant"], c["solver"]) not in (DEFAULT_PAIRS[0], REFERENCE_PAIR)))
    for pair in others:
        lines += ["", f"## Per case: {pair[0]} / {pair[1]}", "", cases_table(summary, pair)]
    if incumbents_table(payload["rows"]):
        lines += ["", "## Where the restart rule found its point (default / scip)", "",
                  incumbents_table(payload["rows"])]
    if any(r.get("branchings") for r in payload["rows"]):
        lines += ["", "## Branchings of SCIP (independent of the load, not of the machine)", "",
                  branchings_table(payload["rows"])]
    lines += ["", "## Objective per case (relative spread over seeds; error against the stored reference)", "",
              "| case | variant | solver | spread | error |", "|---|---|---|---|---|"]
    for c in summary["cells"]:
        if "objective_spread" in c:
            lines.append(f"| {c['label']} | {c['variant']} | {c['solver']} | {c['objective_spread']:.1e} "
                         f"| {_fmt(c.get('objective_error'), '.1e') or 'no reference'} |")
    return "\n".join(lines) + "\n"


def replace_block(text: str, name: str, body: str) -> str:
    """Replace the generated block ``name`` (between its markers) in ``text``."""
    begin, end = f"<!-- solve_times:{name} -->", f"<!-- /solve_times:{name} -->"
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pat.search(text):
        raise SystemExit(f"the marker {begin} ... {end} is missing")
    return pat.sub(lambda _m: f"{begin}\n{body}\n{end}", text)


def write_docs(payload: dict[str, Any], docs: Path = ROOT / "docs" / "solve_speed.md",
               readme: Path = ROOT / "README.md") -> None:
    """Rewrite the generated tables of docs/solve_speed.md and README.md from ``payload``."""
    summary = payload["summary"]
    load = payload.get("load", {})
    stamp = (f"*Measured {payload['machine']['date']} on {payload['machine']['cpu']} ({payload['machine']['cores']} "
             f"cores, load {load.get('before', '?')} / {load.get('after', '?')}), seeds {payload['seeds']}.*")
    d = docs.read_text(encoding="utf-8")
    d = replace_block(d, "goals", stamp + "\n\n" + goals_table(summary))
    d = replace_block(d, "presets", readme_table(summary))
    d = replace_block(d, "cases", cases_table(summary))
    if "<!-- solve_times:incumbents -->" in d and (INCUMBENTS_SOURCE is None or INCUMBENTS_SOURCE.is_file()):
        table = incumbents_table(_rows_of(INCUMBENTS_SOURCE, payload))
        if table:
            d = replace_block(d, "incumbents", table)
    summaries: dict[Path | None, dict[str, Any]] = {None: summary}
    for block, (before, after, source) in VARIANT_BLOCKS.items():
        if f"<!-- solve_times:{block} -->" not in d or (source is not None and not source.is_file()):
            continue
        if source not in summaries:
            summaries[source] = summarize(_rows_of(source, payload), reference_optima())
        table = variants_table(summaries[source], before, after)
        if table:
            d = replace_block(d, block, table)
    if "<!-- solve_times:branchings -->" in d and (BRANCHINGS_SOURCE is None or BRANCHINGS_SOURCE.is_file()):
        d = replace_block(d, "branchings", branchings_table(_rows_of(BRANCHINGS_SOURCE, payload)))
    for block, (first, then) in COMPARE_BLOCKS.items():
        if first.is_file() and (then is None or then.is_file()) and f"<!-- solve_times:{block} -->" in d:
            d = replace_block(d, block, compare_table(json.loads(first.read_text())["rows"], _rows_of(then, payload)))
    docs.write_text(d, encoding="utf-8")
    r = readme.read_text(encoding="utf-8")
    r = replace_block(r, "readme", stamp + "\n\n" + readme_table(summary) + "\n\n" + goals_table(summary))
    readme.write_text(r, encoding="utf-8")


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="cartpole,sliding_box,dual_manipulators")
    ap.add_argument("--groups", default="table,horizon,own", help="comma-separated: table, horizon, own")
    ap.add_argument("--seeds", default="0-4", help="solver seeds, e.g. 0-4 or 0,3,7")
    ap.add_argument("--solvers", default=",".join(available_backends("miqp")))
    ap.add_argument("--variants", default="ours",
                    help="ours (default / scip and the reference paper / gurobi), core, all, or a comma-separated "
                         "list of " + ", ".join(VARIANTS) + " (each on every --solvers, plus the reference)")
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per solve")
    ap.add_argument("--baselines", choices=("on", "off", "only"), default="off",
                    help="also time ERM and [14] on IPOPT; 'only' replaces them in an existing --out")
    ap.add_argument("--docs-only", action="store_true",
                    help="regenerate the Markdown and the docs/README tables from --out, without solving")
    ap.add_argument("--no-docs", action="store_true",
                    help="do not touch docs/solve_speed.md and README.md (only a run with the default --out does)")
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    args = ap.parse_args(argv)
    out = Path(args.out)
    systems = args.systems.split(",")
    if args.docs_only or args.baselines == "only":
        if not out.is_file():
            ap.error(f"{out} does not exist; run the harness first")
        payload = json.loads(out.read_text())
        if args.baselines == "only":
            payload["baselines"] = run_baselines(systems, 1)
            payload["baselines_date"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            write_json(out, payload)                  # the MIQP rows keep their machine entry
    else:
        solvers = [s for s in args.solvers.split(",") if s]
        if args.variants == "ours":
            pairs = [p for p in DEFAULT_PAIRS if p[1] in solvers]
        else:
            variants = (list(VARIANTS) if args.variants == "all" else list(CORE) if args.variants == "core"
                        else args.variants.split(","))
            bad = [v for v in variants if v not in VARIANTS]
            if bad:
                ap.error(f"unknown variants {bad}; choose from {', '.join(VARIANTS)}")
            pairs = _pairs(variants, solvers)
        seeds = _seeds(args.seeds)
        if len(seeds) < 1:
            ap.error("give at least one seed")
        case_list = cases(systems, [g for g in args.groups.split(",") if g])
        load_before = _load()
        rows = run(case_list, seeds, pairs, args.time_limit)
        payload = {"benchmark": "solve_times", "seeds": seeds, "threads": 1, "mip_gap": 1e-6,
                   "time_limit": args.time_limit, "pairs": pairs, "variants": {v: VARIANTS[v] for v, _ in pairs},
                   "default_options": {k: v for k, v in DEFAULT_OPTIONS.items()},
                   "load": {"before": load_before, "after": _load()}, "rows": rows,
                   "baselines": run_baselines(systems, 1) if args.baselines == "on" else []}
        write_json(out, payload)
        payload = json.loads(out.read_text())
    payload["summary"] = summarize(payload["rows"], reference_optima())
    md = markdown(payload) + baselines_markdown(payload.get("baselines", []), payload["rows"])
    out.with_suffix(".md").write_text(md, encoding="utf-8")
    if not args.no_docs and out.resolve() == DEFAULT_OUT.resolve():
        write_docs(payload)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
