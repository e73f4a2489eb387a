"""The shrinking-horizon controller's exact-contact windows, with and without the rollout heuristic
(or, with ``--compare heuristics``, with and without SCIP's heuristics in the refined solve).

Usage::

    python benchmarks/exact_windows.py [--seeds 0-4] [--time-limit 30]
        [--out benchmarks/results/exact_windows.json] [--docs docs/solve_speed.md]
    python benchmarks/exact_windows.py --docs-only
    python benchmarks/exact_windows.py --compare heuristics     # round 7 of issue 18
        [--out benchmarks/results/exact_windows_heuristics.json]
    python benchmarks/exact_windows.py --compare budget         # round 11 of issue 18

The controller of ``mode="shrinking"`` plans with the exact contact (``contact="exact"``,
:func:`sdlcs.control.mpc.contact_task`: ε = 1e-6, no complementarity margin), so a window's
mode sequence must be one the LCP produces.  Its feasible set is narrow, and SCIP can miss it
altogether (docs/solve_speed.md, "Known weaknesses" before round 6).  This benchmark solves
such windows as the controller compiles them (:func:`sdlcs.control.mpc.window_task`, budget
"allocated", default formulation), for every preset and both systems of our own:

- the first window, from the task's x0 (the controller's first plan);
- the window at step N // 2 from the state that the first plan's inputs reach in a noisy
  rollout of the SDLCS (additive noise W and V, two draws from
  ``numpy.random.default_rng(draw)``, draw = 0, 1): the states a closed loop meets.

Each window is solved under every SCIP seed of ``--seeds`` (one thread, gap 1e-6) twice,
interleaved: with the defaults (``rollout``) and with the rollout heuristic off
(``sdlcs/rollout_tries = 0``, the behaviour before round 6 of issue 18).  Recorded: the
whole wait (compile and solve), SCIP's nodes, the termination, whether the restart rule
acted and where its point came from, the heuristic's calls and the objective.  The JSON holds
the machine and the load; the table between the ``exact-windows`` markers of
docs/solve_speed.md is rewritten from it (``--docs-only``: without computing).

``--compare heuristics`` pairs the defaults (``off``: SCIP's primal heuristics off in the
restart's refined solve, round 7) with ``heuristics`` (``sdlcs/refined_heuristics =
"default"``, as before round 7); its JSON and its table (the ``exact-windows-heuristics``
markers) are separate.  Only a solve that restarts can differ.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import sdlcs
from sdlcs.control.mpc import contact_task, window_task
from sdlcs.evaluation.step import lcs_step
from sdlcs.io.machine import machine_info, write_generated_table, write_json
from sdlcs.solvers.base import SolverSettings
from sdlcs.solvers.scip import ScipBackend

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- exact-windows:begin -->", "<!-- exact-windows:end -->"
SYSTEMS = ("cartpole", "sliding_box", "dual_manipulators", "examples/soft_landing.toml",
           "benchmarks/systems/two_boxes.toml", "examples/block_wall.toml")
VARIANTS = {"rollout": {}, "no-rollout": {"sdlcs/rollout_tries": 0}}
#: The compared pairs (``--compare``): (after, before) variant names and their SCIP options,
#: the table's column heads, its markers and the default JSON.
def _comparison(key: str, variants: dict[str, dict[str, Any]], heads: tuple[str, str], after: str) -> dict[str, Any]:
    """A comparison after round 6's: its markers and JSON are named after ``key``."""
    return {"variants": variants, "heads": heads,
            "markers": (f"<!-- exact-windows-{key}:begin -->", f"<!-- exact-windows-{key}:end -->"),
            "out": f"benchmarks/results/exact_windows_{key}.json", "after": after}


_NOT_OPTIMAL = "a solve that is not optimal is counted at the time limit it reached."
COMPARISONS: dict[str, dict[str, Any]] = {
    "rollout": {"variants": VARIANTS, "heads": ("rollout", "off"), "markers": (BEGIN, END),
                "out": "benchmarks/results/exact_windows.json",
                "after": "Each window under every seed, with the rollout heuristic (the default) and "
                         "without it; " + _NOT_OPTIMAL},
    "heuristics": _comparison(
        "heuristics", {"off": {}, "heuristics": {"sdlcs/refined_heuristics": "default"}},
        ("refined heuristics off", "on"),
        "Each window under every seed, with SCIP's primal heuristics off in the restart's refined solve (the "
        "default since round 7) and on (before); only a solve that restarts can differ; " + _NOT_OPTIMAL),
    "continue": _comparison(
        "continue", {"no-lns": {}, "lns": {"sdlcs/continue_heuristics": "default"}},
        ("continued search without LNS heuristics", "with"),
        "Each window under every seed, with SCIP's large-neighbourhood heuristics off in a search that "
        "continues after a root with a point (the default since round 9) and on (before); only a solve that "
        "continues with a point can differ; " + _NOT_OPTIMAL),
    "budget": _comparison(
        "budget", {"budget": {}, "single": {"sdlcs/refined_lp_budget": 0}},
        ("refined search with an LP budget", "one search"),
        "Each window under every seed, with the restart's refined search under an LP-iteration budget and "
        "searched again under another seed when it spends it (the default since round 11) and as one search "
        "(before); only a solve that restarts can differ; " + _NOT_OPTIMAL),
}
DRAWS = (0, 1)


def _name(system: str) -> str:
    return Path(system).stem if system.endswith(".toml") else system


def _noisy_state(system: Any, x0: np.ndarray, U: np.ndarray, t: int, draw: int) -> np.ndarray:
    """The state after ``t`` steps of the SDLCS under the inputs ``U`` with additive noise."""
    rng = np.random.default_rng(draw)
    W = np.zeros((system.nx, system.nx)) if system.W is None else np.asarray(system.W, float)
    V = np.zeros((system.nc, system.nc)) if system.V is None else np.asarray(system.V, float)
    x = np.asarray(x0, float)[None]
    for k in range(t):
        w = rng.multivariate_normal(np.zeros(system.nx), W)[None]
        v = rng.multivariate_normal(np.zeros(system.nc), V)[None]
        x = lcs_step(system, x, U[k], w=w, v=v).x
    return x[0]


def windows(system_name: str) -> list[tuple[str, Any, Any]]:
    """``(label, system, window task)`` of the windows of one system (module docstring)."""
    name = str(ROOT / system_name) if system_name.endswith(".toml") else system_name
    p = sdlcs.get_preset(name)
    tk = contact_task(p.system, p.task, "exact")
    first = window_task(p.system, tk, "shrinking", 0, p.task.x0, p.task.N, "allocated", terminal_set=False)
    out = [("t=0", p.system, first)]
    plan = sdlcs.solve(p.system, first, settings=SolverSettings(time_limit=120))
    t = p.task.N // 2
    for draw in DRAWS:
        x = _noisy_state(p.system, p.task.x0, np.asarray(plan.u), t, draw)
        out.append((f"t={t} draw {draw}", p.system,
                    window_task(p.system, tk, "shrinking", t, x, p.task.N, "allocated", terminal_set=False)))
    return out


def solve_once(system: Any, task: Any, seed: int, options: dict[str, Any], time_limit: float) -> dict[str, Any]:
    t0 = time.perf_counter()
    c = sdlcs.compile(system, task, "miqpcc")
    r = ScipBackend().solve(c.problem, SolverSettings(mip_gap=1e-6, threads=1, seed=seed, time_limit=time_limit,
                                                      options=options))
    wait = time.perf_counter() - t0
    src = (r.info.get("restart") or r.info.get("probe") or {}).get("incumbent_from", "root")
    roll = (r.info.get("restart") or {}).get("rollout") or r.info.get("rollout") or {}
    return {"seed": seed, "wait": wait, "nodes": int(r.nodes), "termination": r.termination.value,
            "restart": "restart" in r.info,
            "objective": float(r.objective), "gap": float(r.gap), "incumbent_from": src,
            "rollout_calls": int(roll.get("calls", 0)), "rollout_rejected": int(roll.get("rejected", 0)),
            "rollout_found": roll.get("found", "")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--compare", choices=sorted(COMPARISONS), default="rollout")
    ap.add_argument("--out", default=None, help="the JSON (default: the comparison's own)")
    ap.add_argument("--docs", default="docs/solve_speed.md")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    comp = COMPARISONS[a.compare]
    a.out = a.out or comp["out"]
    if a.docs_only:
        write_docs(json.loads(Path(a.out).read_text(encoding="utf-8")), Path(a.docs), Path(a.out))
        return 0
    variants = comp["variants"]
    lo, _, hi = a.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seeds": seeds,
                            "time_limit": a.time_limit, "compare": a.compare, "variants": variants, "results": {}}
    # one untimed solve first: the process's one-time imports and compiled-code caches
    p = sdlcs.get_preset("cartpole")
    solve_once(p.system, p.task, 0, {}, a.time_limit)
    for system_name in SYSTEMS:
        for label, system, task in windows(system_name):
            key = f"{_name(system_name)} {label}"
            rows: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
            for seed in seeds:
                for v, opts in variants.items():
                    r = solve_once(system, task, seed, opts, a.time_limit)
                    rows[v].append(r)
                    print(f"  {key} seed {seed} {v}: {r['termination']} {r['wait']:.2f} s {r['nodes']} nodes "
                          f"({r['incumbent_from']})", file=sys.stderr, flush=True)
            data["results"][key] = rows
            data["load_end"] = os.getloadavg()[0]
            write_json(Path(a.out), data)
    write_docs(data, Path(a.docs), Path(a.out))
    return 0


def _cell(rows: list[dict[str, Any]]) -> str:
    waits = [r["wait"] for r in rows]
    nodes = [r["nodes"] for r in rows]
    bad = sum(1 for r in rows if r["termination"] != "optimal")
    txt = f"{statistics.median(waits):.2f} / {max(waits):.2f} ({statistics.median(nodes):.0f} / {max(nodes)})"
    return txt + (f", **{bad} not optimal**" if bad else "")


def _comparison(data: dict[str, Any]) -> dict[str, Any]:
    """The comparison a JSON holds (round 6's JSON predates ``compare``: the rollout's)."""
    return COMPARISONS[data.get("compare", "rollout")]


def table(data: dict[str, Any]) -> str:
    comp = _comparison(data)
    first, second = comp["variants"]
    head_a, head_b = comp["heads"]
    restarts = "compare" in data and data["compare"] != "rollout"
    lines = [f"| window | seeds | {head_a}: wait s median / worst (nodes) | {head_b}: wait s median / worst (nodes) | "
             + ("restarted | " if restarts else "") + "points from the heuristic | same optimum |",
             "|---|---|---|---|" + ("---|" if restarts else "") + "---|---|"]
    tot = {v: 0.0 for v in comp["variants"]}
    for key, rows in data["results"].items():
        on, off = rows[first], rows[second]
        for v in comp["variants"]:
            tot[v] += sum(r["wait"] for r in rows[v])
        found = sum(1 for r in on if r["rollout_found"])
        both = [(x["objective"], y["objective"]) for x, y in zip(on, off)
                if x["termination"] == "optimal" and y["termination"] == "optimal"]
        same = all(abs(x - y) <= 1e-6 * max(1.0, abs(y)) for x, y in both)
        verdict = "n/a" if not both else "yes" if same else "NO"
        rs = f"{sum(1 for r in on if r.get('restart'))} of {len(on)} | " if restarts else ""
        lines.append(f"| {key} | {len(on)} | {_cell(on)} | {_cell(off)} | {rs}{found} of {len(on)} | "
                     f"{verdict} ({len(both)} pairs) |")
    lines.append(f"| **sum of waits** | | {tot[first]:.1f} s | {tot[second]:.1f} s | " + ("| " if restarts else "") + "| |")
    return "\n".join(lines)


def write_docs(data: dict[str, Any], path: Path, source: Path | None = None) -> None:
    """Rewrite the table between the comparison's markers of ``path``."""
    comp = _comparison(data)
    src = Path(source or comp["out"])
    try:
        src = src.resolve().relative_to(ROOT)
    except ValueError:
        pass
    script = "benchmarks/exact_windows.py" + ("" if "compare" not in data or data["compare"] == "rollout"
                                              else f" --compare {data['compare']}")
    write_generated_table(path, *comp["markers"], script=script, source=str(src), data=data, table=table(data),
                          detail=f"time limit {data['time_limit']:g} s", after=comp["after"])
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
