"""The restart's refined solve with and without SCIP's aggregation separator (round 4), over many seeds.

Usage::

    python benchmarks/refined_params.py [--seeds 0-9] [--out benchmarks/results/refined_params.json]
                                        [--docs docs/solve_speed.md] [--docs-only]

For every case of the dual manipulators in ``benchmarks/solve_times.py`` (the table Δ, the
deterministic twin, N = 30 and 40; every one restarts) and every SCIP seed, the compiled
default model is solved twice, interleaved, both with the aggregation separator in the first
solve (SCIP's default frequency, 10): ``without``, with it in the refined solve too (the
round-3 behaviour), and ``default``, with it off in the refined solve
(``options["sdlcs/refined_params"]``; the round-4 default, the change this script measured).
Since round 5 the separator is off in the first and the refined solve of a default model
(``sdlcs.solvers.scip.STRENGTHENED_PARAMS``; the racing roots keep it); ``benchmarks/solve_times.py --variants
default,default-aggregation`` measures that.  Each run records the backend's solve time
(root, restart, refined solve), the nodes, the termination and the objective.  The JSON holds
the machine and the load; the table between the ``refined-params`` markers of
docs/solve_speed.md is rewritten from it (``--docs-only``: without computing).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path
from typing import Any

import sdlcs
from sdlcs.solvers.base import get_backend
from sdlcs.io.machine import machine_info, write_generated_table, write_json

BEGIN, END = "<!-- refined-params:begin -->", "<!-- refined-params:end -->"
CASES = [(d, 20) for d in (0.2, 0.3, 0.4, 0.5, None)] + [(0.3, 30), (0.3, 40)]
#: the JSON's keys; ``default`` is round 4's default (the JSON of round 4 holds the options it ran with)
VARIANTS = {"without": {"separating/aggregation/freq": 10},
            "default": {"separating/aggregation/freq": 10, "sdlcs/refined_params": {"separating/aggregation/freq": -1}}}


def run(delta: float | None, N: int, seed: int, options: dict[str, Any]) -> dict[str, Any]:
    p = sdlcs.get_preset("dual_manipulators", N=N)
    task = p.task if delta is None else p.task.with_delta(delta)
    prob = sdlcs.compile(p.system, task, "deterministic" if delta is None else "miqpcc").problem
    settings = sdlcs.SolverSettings(mip_gap=1e-6, threads=1, seed=seed, time_limit=60, options=options)
    r = get_backend("scip").solve(prob, settings)
    return {"seed": seed, "solve_time": r.solve_time, "nodes": int(r.nodes), "termination": r.termination.value,
            "objective": r.objective, "restart": "restart" in r.info}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--out", default="benchmarks/results/refined_params.json")
    ap.add_argument("--docs", default="docs/solve_speed.md")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    if a.docs_only:
        write_docs(json.loads(Path(a.out).read_text()), Path(a.docs))
        return 0
    lo, _, hi = a.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seeds": seeds,
                            "variants": VARIANTS, "results": {}}
    for delta, N in CASES:
        key = ("det" if delta is None else f"Δ={delta:g}") + f" N={N}"
        data["results"][key] = {v: [] for v in VARIANTS}
        for seed in seeds:
            for v, options in VARIANTS.items():
                r = run(delta, N, seed, options)
                data["results"][key][v].append(r)
                print(f"  {key} seed {seed} {v}: {r['solve_time']:.2f} s, {r['nodes']} nodes, {r['termination']}",
                      file=sys.stderr, flush=True)
        data["load_end"] = os.getloadavg()[0]
        write_json(Path(a.out), data)
    write_docs(data, Path(a.docs))
    return 0


def table(data: dict[str, Any]) -> str:
    lines = ["| case | seeds | solve s, without → with: median | worst | nodes, median (max) | proved optimal |",
             "|---|---|---|---|---|---|"]
    allruns: dict[str, list[dict[str, Any]]] = {v: [] for v in VARIANTS}
    for key, by in data["results"].items():
        w, d = by["without"], by["default"]
        for v in VARIANTS:
            allruns[v] += by[v]
        lines.append(_row(f"dual {key}", w, d))
    lines.append(_row("**all**", allruns["without"], allruns["default"]))
    return "\n".join(lines)


def _row(label: str, w: list[dict[str, Any]], d: list[dict[str, Any]]) -> str:
    def t(rs: list[dict[str, Any]], f: Any) -> float:
        return f(r["solve_time"] for r in rs)

    def n(rs: list[dict[str, Any]]) -> str:
        return f"{statistics.median(r['nodes'] for r in rs):.0f} ({max(r['nodes'] for r in rs)})"

    ok = lambda rs: sum(r["termination"] == "optimal" for r in rs)  # noqa: E731
    return (f"| {label} | {len(d)} | {t(w, statistics.median):.2f} → {t(d, statistics.median):.2f} | "
            f"{t(w, max):.2f} → {t(d, max):.2f} | {n(w)} → {n(d)} | {ok(w)}/{len(w)} → {ok(d)}/{len(d)} |")


def write_docs(data: dict[str, Any], path: Path) -> None:
    """Rewrite the table between the markers of ``path``."""
    write_generated_table(path, BEGIN, END, script="benchmarks/refined_params.py",
                          source="benchmarks/results/refined_params.json", data=data, table=table(data),
                          detail="both interleaved in one run",
                          after="The backend's solve time (root, restart and refined solve; not the compile) "
                                "without and with the aggregation separator off in the refined solve (round 4).")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
