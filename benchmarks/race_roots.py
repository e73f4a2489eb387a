"""How many roots the restart rule needs before one finds a feasible point (``RACE_ROOTS``).

Usage::

    python benchmarks/race_roots.py [--seeds 0-9] [--tries 8] [--out benchmarks/results/race_roots.json]
                                    [--docs docs/solve_speed.md] [--docs-only]

For every case of the dual manipulators in ``benchmarks/solve_times.py`` (the table Δ, the
deterministic twin, N = 30 and 40) and every SCIP seed, the compiled default model is solved
to its root (``limits/nodes = 1``) under the seed, then under the racing seeds
``sdlcs.solvers.scip._race_seed(seed, j)``, j = 1, 2, ..., until a root finds a feasible point
or ``--tries`` roots have failed.  Each root records whether it found a point and its seconds.
The JSON holds the machine and the load; the table between the ``race-roots`` markers of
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
from sdlcs.io.machine import machine_info, write_generated_table, write_json
from sdlcs.solvers import scip as scip_backend

BEGIN, END = "<!-- race-roots:begin -->", "<!-- race-roots:end -->"
CASES = [(d, 20) for d in (0.2, 0.3, 0.4, 0.5, None)] + [(0.3, 30), (0.3, 40)]


def roots(delta: float | None, N: int, seed: int, tries: int) -> list[dict[str, Any]]:
    p = sdlcs.get_preset("dual_manipulators", N=N)
    task = p.task if delta is None else p.task.with_delta(delta)
    prob = sdlcs.compile(p.system, task, "deterministic" if delta is None else "miqpcc").problem
    backend = scip_backend.ScipBackend()
    out = []
    for j in range(tries):
        s = seed if j == 0 else scip_backend._race_seed(seed, j)
        settings = sdlcs.SolverSettings(seed=s, time_limit=60)
        model, _ = backend.build(prob, settings)
        model.setParam("limits/nodes", 1)
        scip_backend._optimize(model, settings)
        out.append({"root": j, "found": model.getNSols() > 0, "seconds": float(model.getSolvingTime())})
        model.freeProb()
        if out[-1]["found"]:
            break
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--tries", type=int, default=8)
    ap.add_argument("--out", default="benchmarks/results/race_roots.json")
    ap.add_argument("--docs", default="docs/solve_speed.md")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    if a.docs_only:
        write_docs(json.loads(Path(a.out).read_text()), Path(a.docs))
        return 0
    lo, _, hi = a.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seeds": seeds,
                            "tries": a.tries, "race_roots_default": scip_backend.RACE_ROOTS, "results": {}}
    for delta, N in CASES:
        key = ("det" if delta is None else f"Δ={delta:g}") + f" N={N}"
        data["results"][key] = []
        for seed in seeds:
            r = roots(delta, N, seed, a.tries)
            data["results"][key].append({"seed": seed, "roots": r})
            print(f"  {key} seed {seed}: " + ("none" if not r[-1]["found"] else f"root {len(r) - 1}"),
                  file=sys.stderr, flush=True)
        data["load_end"] = os.getloadavg()[0]
        write_json(Path(a.out), data)
    write_docs(data, Path(a.docs))
    return 0


def table(data: dict[str, Any]) -> str:
    tries = data["tries"]
    lines = ["| case | seeds | a point at root 0 | 1 | 2 | 3 | 4 | 5 | later | none in "
             f"{tries} | root s, failed (median) | root s, found (median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, rows in data["results"].items():
        at = [len(r["roots"]) - 1 if r["roots"][-1]["found"] else None for r in rows]
        cnt = [sum(1 for x in at if x == j) for j in range(6)]
        later = sum(1 for x in at if x is not None and x >= 6)
        none = sum(1 for x in at if x is None)
        failed = [x["seconds"] for r in rows for x in r["roots"] if not x["found"]]
        found = [x["seconds"] for r in rows for x in r["roots"] if x["found"]]
        med = lambda xs: f"{statistics.median(xs):.2f}" if xs else "—"  # noqa: E731
        lines.append(f"| dual {key} | {len(rows)} | " + " | ".join(map(str, cnt)) + f" | {later} | {none} | "
                     f"{med(failed)} | {med(found)} |")
    return "\n".join(lines)


def write_docs(data: dict[str, Any], path: Path) -> None:
    """Rewrite the table between the markers of ``path``."""
    write_generated_table(path, BEGIN, END, script="benchmarks/race_roots.py",
                          source="benchmarks/results/race_roots.json", data=data, table=table(data),
                          after=f"The root at which a feasible point was first found (0: the seed's own; j: the j-th "
                                f"racing seed); the default tries {data['race_roots_default']} racing roots.")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
