"""Does ``--jobs 2`` pay off, and is it never much slower?  Monte Carlo time with 1 and 2 local workers.

Usage::

    python benchmarks/scaling.py [--system dual_manipulators] [--sizes 20000,100000,400000,1600000] [--repeats 5]
                                 [--min-seconds 1.0] [--dask]
    python benchmarks/scaling.py --docs-only     # rewrite the Markdown table from the JSON

Two conditions, each measured in this run: ``quiet`` (nothing else started by the script)
and ``busy`` (one other process spins on a core for the whole measurement, as a
``pip install`` or a second user would).  For each size it times ``evaluate(plan, S,
seed=1, jobs=J)`` for J = 1 and 2, alternating, ``--repeats`` times, and reports the
median and the worst ratio t(1 job) / t(2 jobs) (above 1: 2 jobs are faster).  A size
whose run is shorter than ``--min-seconds`` is timed as that many runs back to back
(the count is fixed per size by an untimed run first, the same for both job counts), and
the time per run is reported: one run of 0.2 s on a shared machine is mostly scheduler
jitter, and a single descheduling then decides the "worst" ratio.  The plan
is solved once; the kernels are loaded in this process first.  Every run is checked to
give the same numbers for both job counts (violations, mean, covariance, bit for bit).

The goals of issue #15: with 2 jobs at least 1.5x faster than 1 job from 4e5 dual samples
up on a quiet machine, and never more than 1.2x slower (ratio at least 1/1.2 = 0.83) at any
size with one other busy process.  A shared machine adds noise: the load average is
recorded beside every row, and only ratios measured in the same run are compared.
Output: ``benchmarks/results/scaling.json`` (with the machine) and ``scaling.md``.
With ``--dask`` a 2-worker Dask LocalCluster is timed too (quiet condition only).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
GOAL_SPEEDUP, GOAL_SLOWDOWN, GOAL_FROM = 1.5, 1.2, 400_000


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def _same(a, b) -> bool:
    return (a.violations == b.violations and np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov))


def measure(system: str, sizes: list[int], repeats: int, dask: bool, min_seconds: float = 1.0) -> dict:
    import sdlcs
    from sdlcs.evaluation.montecarlo import evaluate

    p = sdlcs.get_preset(system)
    delta = p.table_deltas[-1] if system == "dual_manipulators" else p.table_deltas[1]
    plan = sdlcs.solve(p.system, p.task, delta=delta)
    evaluate(plan, 5000, seed=0)  # load (or compile) the kernels here first
    rows = []
    for condition in ("quiet", "busy"):
        hog = None
        if condition == "busy":
            hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(0.5)
        try:
            for S in sizes:
                t = {1: [], 2: []}
                same, loads = True, []
                t0 = time.perf_counter()
                evaluate(plan, S, seed=1, jobs=1)  # untimed: how many runs make one timing
                calls = max(1, math.ceil(min_seconds / (time.perf_counter() - t0)))
                for _ in range(repeats):
                    out = {}
                    for j in (1, 2):
                        loads.append(_load())
                        t0 = time.perf_counter()
                        for _ in range(calls):
                            out[j] = evaluate(plan, S, seed=1, jobs=j)
                        t[j].append((time.perf_counter() - t0) / calls)
                    same &= _same(out[1], out[2])
                ratios = [a / b for a, b in zip(t[1], t[2])]
                row = {"condition": condition, "samples": S, "seconds_1_job": t[1], "seconds_2_jobs": t[2],
                       "runs_per_timing": calls, "speedup_median": statistics.median(ratios), "speedup_worst": min(ratios),
                       "identical": same, "load_average": [min(loads), max(loads)]}
                rows.append(row)
                print(f"{condition:<5} {S:>9} samples: 1 job {statistics.median(t[1]):7.2f} s, 2 jobs "
                      f"{statistics.median(t[2]):7.2f} s, speed-up median {row['speedup_median']:.2f}x, worst "
                      f"{row['speedup_worst']:.2f}x (load {min(loads):.1f}-{max(loads):.1f})", flush=True)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    dask_row = None
    if dask:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            print("dask is not installed: pip install 'sdlcs[dask]'", file=sys.stderr)
        else:
            S = sizes[-1]
            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=40) as cl, Client(cl) as client:
                evaluate(plan, 2 * 4096 * 4, seed=0, scheduler=client)  # warm the workers
                t0 = time.perf_counter()
                e = evaluate(plan, S, seed=1, scheduler=client)
                dask_row = {"samples": S, "seconds": time.perf_counter() - t0,
                            "identical": _same(e, evaluate(plan, S, seed=1, jobs=1))}
    quiet = [r for r in rows if r["condition"] == "quiet" and r["samples"] >= GOAL_FROM]
    busy = [r for r in rows if r["condition"] == "busy"]
    goals = {"quiet_speedup_at_least_1.5_from_4e5": bool(quiet) and all(r["speedup_median"] >= GOAL_SPEEDUP
                                                                          for r in quiet),
             "busy_never_more_than_1.2x_slower": all(r["speedup_worst"] >= 1 / GOAL_SLOWDOWN for r in busy)}
    return {"benchmark": "scaling", "system": system, "delta": delta, "repeats": repeats,
            "min_seconds": min_seconds, "rows": rows,
            "dask": dask_row, "goals": goals, "identical": all(r["identical"] for r in rows)}


def markdown(doc: dict) -> str:
    m = doc.get("machine", {})
    lines = [f"`--jobs 2` against `--jobs 1`, {doc['system']} plan (Δ = {doc['delta']:g}), {m.get('cpu', '?')}, "
             f"{m.get('cores', '?')} cores, {doc['repeats']} timings per cell (`python benchmarks/scaling.py`); a timing "
             f"of a size that runs under {doc.get('min_seconds', 0):g} s is several runs back to back (*runs*), per run. "
             "Speed-up = time with 1 job / time with 2 jobs; *busy*: one other process spins on a core.", "",
             "| condition | samples | runs | 1 job s | 2 jobs s | speed-up, median | worst | load |",
             "|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['condition']} | {r['samples']:,} | {r.get('runs_per_timing', 1)} | "
                     f"{statistics.median(r['seconds_1_job']):.2f} | "
                     f"{statistics.median(r['seconds_2_jobs']):.2f} | {r['speedup_median']:.2f} | "
                     f"{r['speedup_worst']:.2f} | {r['load_average'][0]:.1f}-{r['load_average'][1]:.1f} |")
    g = doc["goals"]
    lines += ["", f"Goals: quiet speed-up >= 1.5 from 4e5 samples: "
              f"{'met' if g['quiet_speedup_at_least_1.5_from_4e5'] else 'NOT met'}; busy, never more than 1.2x "
              f"slower: {'met' if g['busy_never_more_than_1.2x_slower'] else 'NOT met'}; identical results for "
              f"both job counts: {'yes' if doc['identical'] else 'NO'}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="dual_manipulators")
    ap.add_argument("--sizes", default="20000,100000,400000,1600000")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--min-seconds", type=float, default=1.0,
                    help="time a shorter run as that many runs back to back (per run)")
    ap.add_argument("--dask", action="store_true", help="time a 2-worker Dask LocalCluster too")
    ap.add_argument("--out", default=str(RESULTS / "scaling.json"))
    ap.add_argument("--docs-only", action="store_true", help="only rewrite the .md from the JSON")
    args = ap.parse_args(argv)
    from sdlcs.io.machine import write_results

    doc = None if args.docs_only else measure(args.system, [int(float(s)) for s in args.sizes.split(",")],
                                              args.repeats, args.dask, args.min_seconds)
    print(write_results(args.out, doc, markdown))
    return 0


if __name__ == "__main__":
    sys.exit(main())
