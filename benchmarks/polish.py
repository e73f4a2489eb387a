"""The restart rule's polish of mode switches: scanned in plain order, or near the last move first.

Usage::

    python benchmarks/polish.py [--cases dual_manipulators=0.2,0.3,0.4,0.5;dual_manipulators@N=30=0.3;dual_manipulators@N=40=0.3]
                                [--seeds 0-4] [--out benchmarks/results/polish.json]
                                [--docs docs/solve_speed.md] [--docs-only]

When the root gap is large, the default SCIP path restarts from the root's incumbent: the
model is compiled again with that point polished (``sdlcs.solvers.modesearch.polish_modes``,
first-improvement moves of its mode switches, one fixed-mode QP on HiGHS per neighbour) and
its cost as the cutoff of the bound LPs (docs/solve_speed.md).  The polish scans each
neighbourhood either in the order of ``mode_neighbors`` (``plain``, before) or with the flip
that carries the last move on first and the undo left out (``near``, the default).

For every case and SCIP seed, both variants run the whole solve (``sdlcs.solve``), interleaved,
with the polish of the restart forced to one order; each run records the wait, the nodes, the
polish's QPs and seconds, the polished cost and the objective.  The two polishes start from the
same root incumbent (the root does not depend on the polish), so their QP counts and costs
compare one to one.  The JSON holds the machine and the load; the table between the ``polish``
markers of docs/solve_speed.md is rewritten from it (``--docs-only``: without computing).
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

import sdlcs
import sdlcs.formulations.miqpcc as miqpcc
from sdlcs.errors import SdlcsError
from sdlcs.io.machine import machine_info, write_generated_table, write_json
from sdlcs.solvers.modesearch import polish_modes

VARIANTS = ("plain", "near")
BEGIN, END = "<!-- polish:begin -->", "<!-- polish:end -->"
DEFAULT_CASES = "dual_manipulators=0.2,0.3,0.4,0.5;dual_manipulators@N=30=0.3;dual_manipulators@N=40=0.3"


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def _cases(text: str) -> list[tuple[str, dict[str, Any], float]]:
    out = []
    for item in text.split(";"):
        head, ds = item.rsplit("=", 1)
        name, *over = head.split("@")
        kw = {k: int(v) for k, v in (o.split("=") for o in over)}
        out += [(name, kw, float(d)) for d in ds.split(",")]
    return out


def run(name: str, overrides: dict[str, Any], delta: float, seed: int, variant: str) -> dict[str, Any]:
    """One whole solve with the restart's polish forced to ``variant``."""
    p = sdlcs.get_preset(name, **overrides)
    seen: list[dict[str, Any]] = []

    def forced(ref: Any, z: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        out = polish_modes(ref, z, **kw, near_first=variant == "near")
        seen.append({"qps": out[2], "seconds": time.perf_counter() - t0, "cost": out[1]})
        return out

    miqpcc.polish_modes = forced
    t0 = time.perf_counter()
    try:
        plan = sdlcs.solve(p.system, p.task.with_delta(delta), settings=sdlcs.SolverSettings(seed=seed, time_limit=60))
    except SdlcsError as exc:   # no point within the limit: recorded, not a plan
        return {"seed": seed, "variant": variant, "wait": time.perf_counter() - t0, "nodes": -1,
                "status": type(exc).__name__, "objective": float("nan"), "polish": seen, "error": str(exc)[:300]}
    finally:
        miqpcc.polish_modes = polish_modes
    return {"seed": seed, "variant": variant, "wait": time.perf_counter() - t0, "nodes": int(plan.nodes),
            "status": plan.status, "objective": float(plan.objective), "polish": seen}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=DEFAULT_CASES)
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--out", default="benchmarks/results/polish.json")
    ap.add_argument("--docs", default="docs/solve_speed.md")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    if a.docs_only:
        write_docs(json.loads(Path(a.out).read_text()), Path(a.docs))
        return 0
    seeds = _seeds(a.seeds)
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seeds": seeds,
                            "results": {}}
    for name, over, d in _cases(a.cases):
        run(name, over, d, seeds[0], "near")                  # untimed: the process's one-time imports
        key = f"{name} Δ={d:g}" + "".join(f" {k}={v}" for k, v in over.items())
        rows = []
        for seed in seeds:
            for variant in VARIANTS:
                r = run(name, over, d, seed, variant)
                rows.append(r)
                pq = sum(x["qps"] for x in r["polish"])
                print(f"  {key} seed {seed} {variant}: wait {r['wait']:.2f} s, {r['nodes']} nodes, polish {pq} QPs",
                      file=sys.stderr, flush=True)
        data["results"][key] = rows
        data["load_end"] = os.getloadavg()[0]
        write_json(Path(a.out), data)
    write_docs(data, Path(a.docs))
    return 0


def _med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def table(data: dict[str, Any]) -> str:
    lines = ["| case | restarts | polish QPs, plain → near (median; range) | polish s, plain → near (median) "
             "| same polished cost | wait s, plain → near (median; worst) | nodes, plain → near (median) "
             "| runs not optimal, plain → near |",
             "|---|---|---|---|---|---|---|---|"]
    for key, rows in data["results"].items():
        by = {v: [r for r in rows if r["variant"] == v] for v in VARIANTS}
        pol = {v: [x for r in by[v] for x in r["polish"]] for v in VARIANTS}
        n_restart = sum(1 for r in by["near"] if r["polish"])
        same = sum(1 for a, b in zip(pol["plain"], pol["near"])
                   if abs(a["cost"] - b["cost"]) <= 1e-9 * max(1.0, abs(a["cost"])))
        q = {v: [x["qps"] for x in pol[v]] for v in VARIANTS}
        s = {v: [x["seconds"] for x in pol[v]] for v in VARIANTS}
        w = {v: [r["wait"] for r in by[v]] for v in VARIANTS}
        n = {v: [r["nodes"] for r in by[v] if r["nodes"] >= 0] for v in VARIANTS}
        bad = {v: sum(1 for r in by[v] if r["status"] != "optimal") for v in VARIANTS}
        rng = lambda xs: f"{min(xs)}-{max(xs)}" if xs else "—"  # noqa: E731
        lines.append(
            f"| {key} | {n_restart}/{len(by['near'])} | {_med(q['plain']):.0f} ({rng(q['plain'])}) → "
            f"{_med(q['near']):.0f} ({rng(q['near'])}) | {_med(s['plain']):.2f} → {_med(s['near']):.2f} | "
            f"{same}/{min(len(pol['plain']), len(pol['near']))} | {_med(w['plain']):.2f} ({max(w['plain']):.2f}) → "
            f"{_med(w['near']):.2f} ({max(w['near']):.2f}) | {_med(n['plain']):.0f} → {_med(n['near']):.0f} | "
            f"{bad['plain']} → {bad['near']} |")
    return "\n".join(lines)


def write_docs(data: dict[str, Any], path: Path) -> None:
    """Rewrite the table between the markers of ``path``."""
    write_generated_table(path, BEGIN, END, script="benchmarks/polish.py", source="benchmarks/results/polish.json",
                          data=data, table=table(data), detail="both variants interleaved in one run")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
