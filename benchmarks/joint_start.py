"""How iterate 1 of a joint mode-aware fixed point is started: cold, from a start, or from a start and its cutoff.

Usage::

    python benchmarks/joint_start.py [--cases dual_manipulators=0.5,0.4,0.3,0.2;sliding_box=0.5,0.1;cartpole=0.5]
                                     [--seeds 0,1,2] [--time-limit 60] [--out benchmarks/results/joint_start.json]
                                     [--docs docs/modeaware.md] [--docs-only]

For every (system, Δ): the default plan, then the model of iterate 1 of
``solve_mode_aware(method="miqpcc", allocation="joint", closure="exact")`` (margins from the
default plan's modes) solved three ways under each SCIP seed:

- ``cold``: as compiled (the fixed point before this start existed);
- ``start``: with the feasible point at the reference's modes as the MIP start
  (``sdlcs.control.modeaware._start_at_modes``);
- ``cut``: that start, and the model compiled again with its cost as the cutoff of the bound LPs
  (``_joint_start``, what ``solve_mode_aware`` does).

Each run records nodes, seconds, status and objective (the three must agree to the gap where
they are optimal).  The JSON holds the machine and the load; the table between the
``joint-start`` markers of docs/modeaware.md is rewritten from it (``--docs-only``: without computing).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import sdlcs
from sdlcs.api import solve_compiled
from sdlcs.control.modeaware import _joint_start, _start_at_modes
from sdlcs.errors import SdlcsError
from sdlcs.io.machine import machine_info, write_generated_table, write_json

MODES = ("cold", "start", "cut")
BEGIN, END = "<!-- joint-start:begin -->", "<!-- joint-start:end -->"


def case(name: str, delta: float, seeds: list[int], time_limit: float) -> dict[str, Any]:
    p = sdlcs.get_preset(name)
    task = p.task.with_delta(delta)
    paper = sdlcs.solve(p.system, task)

    def build(**extra: Any) -> Any:
        return sdlcs.compile(p.system, task, "miqpcc", propagation="mode-aware", reference=paper, allocation="joint",
                             closure="exact", **extra)

    c = build()
    t0 = time.perf_counter()
    start = _start_at_modes(c, [paper.z])
    t_start = time.perf_counter() - t0
    t0 = time.perf_counter()
    cut, _ = _joint_start(c, [paper.z], None, lambda v: build(start=v, start_is_joint_plan=True))
    t_cut = time.perf_counter() - t0
    out: dict[str, Any] = {"default_objective": float(paper.objective), "start_cost":
                           None if start is None else float(c.problem.objective(start)),
                           "start_seconds": t_start, "start_and_recompile_seconds": t_cut,
                           "cutoff_applied": cut is not c, "runs": {m: [] for m in MODES}}
    for seed in seeds:
        for mode in MODES:
            model = {"cold": c, "start": c, "cut": cut}[mode]
            st = None if mode == "cold" else start
            settings = sdlcs.SolverSettings(time_limit=time_limit, seed=seed)
            w = time.perf_counter()
            try:
                plan = solve_compiled(model, None, settings, start=st)
            except SdlcsError as exc:   # no point within the limit: recorded, not a plan
                rec = {"seed": seed, "nodes": -1, "seconds": time.perf_counter() - w, "status": type(exc).__name__,
                       "objective": float("nan"), "gap": float("nan"), "error": str(exc)[:300]}
            else:
                rec = {"seed": seed, "nodes": int(plan.nodes), "seconds": time.perf_counter() - w,
                       "status": plan.status, "objective": float(plan.objective), "gap": float(plan.gap)}
            out["runs"][mode].append(rec)
            print(f"  {name} Δ={delta:g} seed {seed} {mode}: {rec['nodes']} nodes, {rec['seconds']:.2f} s, "
                  f"{rec['status']}", file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="dual_manipulators=0.5,0.4,0.3,0.2;sliding_box=0.5,0.1;cartpole=0.5")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--out", default="benchmarks/results/joint_start.json")
    ap.add_argument("--docs", default="docs/modeaware.md")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    if a.docs_only:
        write_docs(json.loads(Path(a.out).read_text()), Path(a.docs))
        return 0
    seeds = [int(s) for s in a.seeds.split(",")]
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seeds": seeds,
                            "time_limit": a.time_limit, "results": {}}
    for item in a.cases.split(";"):
        name, ds = item.split("=")
        for d in ds.split(","):
            data["results"][f"{name}/{float(d):g}"] = case(name, float(d), seeds, a.time_limit)
            data["load_end"] = os.getloadavg()[0]
            write_json(Path(a.out), data)
    write_docs(data, Path(a.docs))
    return 0


def write_docs(data: dict[str, Any], path: Path) -> None:
    """Rewrite the table between the markers of ``path``."""
    write_generated_table(path, BEGIN, END, script="benchmarks/joint_start.py",
                          source="benchmarks/results/joint_start.json", data=data, table=table(data),
                          detail=f"time limit {data['time_limit']:g} s per run",
                          after="Nodes of iterate 1 of the joint fixed point (exact closure), per seed; a run "
                                "stopped by the limit shows its status.")
    print(f"wrote {path}", file=sys.stderr)


def _limited(x: dict[str, Any]) -> bool:
    """A run that raised because the time limit came before any feasible point."""
    return "time limit" in x.get("error", "")


def _cell(x: dict[str, Any]) -> str:
    if x["nodes"] < 0:
        return "no point within the limit" if _limited(x) else f"{x['status']}: {x.get('error', '')[:60]}"
    return f"{x['nodes']}" + ("" if x["status"] == "optimal" else f" (limit: {x['status']}, gap {x['gap']:.2g})")


def _agree(r: dict[str, Any]) -> str:
    """yes: every optimal run has one objective, no incumbent lies below it and no run ended otherwise than
    optimal, at the limit, or without a point at the limit; "—": no run proved optimality."""
    runs = [x for m in MODES for x in r["runs"][m]]
    opt = [x["objective"] for x in runs if x["status"] == "optimal"]
    if any(x["nodes"] < 0 and not _limited(x) for x in runs):
        return "NO (a run ended without a plan before its limit)"
    if not opt:
        return "—"
    lo, tol = min(opt), 1e-5 * max(1.0, abs(min(opt)))
    if max(opt) - lo > tol:
        return "NO (optimal objectives differ)"
    if any(x["nodes"] >= 0 and x["status"] != "optimal" and x["objective"] < lo - tol for x in runs):
        return "NO (an incumbent lies below the optimum)"
    return "yes"


def table(data: dict[str, Any]) -> str:
    """Markdown: nodes per seed for each way of starting, and whether the runs agree."""
    lines = ["| system, Δ | cold: nodes per seed | start | start + cutoff | start found, cutoff applied "
             "| objectives agree |", "|---|---|---|---|---|---|"]
    for key, r in data["results"].items():
        cells = [", ".join(_cell(x) for x in r["runs"][m]) for m in MODES]
        flags = (f"{'yes' if r.get('start_cost') is not None else 'NO'}, "
                 f"{'yes' if r.get('cutoff_applied') else 'NO (the column is the start alone)'}")
        lines.append(f"| {key.replace('/', ', Δ = ')} | {cells[0]} | {cells[1]} | {cells[2]} | {flags} | {_agree(r)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
