"""SCIP parameter settings on the default formulation of every preset x Δ (issue 6, item 3).

Usage::

    python benchmarks/scip_params.py [--systems cartpole,sliding_box,dual_manipulators]
        [--repeats 1] [--time-limit 60] [--settings "defaults,previous defaults"]
        [--out benchmarks/results/scip_params.json]

Each setting is applied on top of the backend's parameters (``sdlcs.solvers.scip``:
``DEFAULT_PARAMS``, and ``STRENGTHENED_PARAMS`` on these default-formulation models) to the
same compiled models (one thread, gap 1e-6); ``--formulation paper`` compiles the paper's
formulation instead.  Solve time, nodes and termination per case, and the median per
preset, go to the JSON with the machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import sdlcs
from sdlcs.io.machine import write_json
from sdlcs.api import compile as compile_
from sdlcs.solvers.base import SolverSettings, get_backend
from sdlcs.solvers.scip import DEFAULT_PARAMS, STRENGTHENED_PARAMS

SETTINGS: dict[str, dict] = {
    "defaults": {},
    "no separation": {"separating/maxroundsroot": 0, "separating/maxrounds": 0},
    "root separation only": {"separating/maxrounds": 0},
    "3 root rounds": {"separating/maxroundsroot": 3, "separating/maxrounds": 0},
    # the two settings changed in the second round (DEFAULT_PARAMS, STRENGTHENED_PARAMS), undone one at a time
    "previous defaults": {"separating/maxstallroundsroot": 10, "heuristics/undercover/freq": 0},
    "undercover on": {"heuristics/undercover/freq": 0},
    "10 stall rounds": {"separating/maxstallroundsroot": 10},
    "3 stall rounds": {"separating/maxstallroundsroot": 3},
    "aggregation 5 root rounds": {"separating/aggregation/maxroundsroot": 5},
    "aggregation 20 root fails": {"separating/aggregation/maxfailsroot": 20},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="cartpole,sliding_box,dual_manipulators")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--settings", default=",".join(SETTINGS), help="comma-separated names of SETTINGS")
    ap.add_argument("--formulation", default="default", help="formulation preset of the compiled models")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "scip_params.json"))
    a = ap.parse_args(argv)
    chosen = [x for x in a.settings.split(",") if x]
    bad = [x for x in chosen if x not in SETTINGS]
    if bad:
        ap.error(f"unknown settings {bad}; choose from {', '.join(SETTINGS)}")
    settings = {k: SETTINGS[k] for k in chosen}
    backend = get_backend("scip")
    rows = []
    for name in a.systems.split(","):
        p = sdlcs.get_preset(name)
        for d in (*p.table_deltas, None):
            c = compile_(p.system, p.task if d is None else p.task.with_delta(d),
                         "deterministic" if d is None else "miqpcc", formulation=a.formulation)
            for label, opts in settings.items():
                runs = [backend.solve(c.problem, SolverSettings(mip_gap=1e-6, threads=1, time_limit=a.time_limit,
                                                                options=opts)) for _ in range(a.repeats)]
                r = runs[-1]
                row = {"system": name, "delta": d, "setting": label, "options": opts,
                       "solve_time": statistics.median(x.solve_time for x in runs), "nodes": r.nodes,
                       "termination": r.termination.value, "gap": r.gap, "objective": r.objective}
                rows.append(row)
                print(f"{name:<18} {'det' if d is None else d!s:<6} {label:<22} {row['termination']:<10} "
                      f"{row['solve_time']:8.3f} s  {row['nodes']} nodes", file=sys.stderr, flush=True)
    summary = {}
    for name in a.systems.split(","):
        for label in settings:
            ts = [r["solve_time"] for r in rows if r["system"] == name and r["setting"] == label]
            summary[f"{name} / {label}"] = {"median_solve_time": statistics.median(ts), "max_solve_time": max(ts),
                                            "all_optimal": all(r["termination"] == "optimal" for r in rows
                                                               if r["system"] == name and r["setting"] == label)}
    write_json(a.out, {"benchmark": "scip_params", "repeats": a.repeats, "time_limit": a.time_limit, "threads": 1,
                       "mip_gap": 1e-6, "settings": settings, "default_params": DEFAULT_PARAMS,
                       "strengthened_params": STRENGTHENED_PARAMS, "formulation": a.formulation, "rows": rows, "summary": summary})
    for k, v in summary.items():
        print(f"{k:<45} median {v['median_solve_time']:.3f} s  max {v['max_solve_time']:.3f} s  "
              f"{'all optimal' if v['all_optimal'] else 'NOT all optimal'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
