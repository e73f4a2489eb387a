"""Monte Carlo throughput on 1 and 2 local workers and on a 2-worker Dask LocalCluster, in one run.

Usage::

    python benchmarks/scaling.py [--system sliding_box] [--samples 8000000] [--chunk-blocks 64] [--repeats 3]

Reports samples/s per engine (median of ``--repeats``) and the speed-up over one worker,
checks that every engine gave the same numbers, and writes
``benchmarks/results/scaling.json`` with the machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import sdlcs
from sdlcs.io.machine import write_json
from sdlcs.evaluation.montecarlo import evaluate


def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="sliding_box")
    ap.add_argument("--delta", type=float, default=None)
    ap.add_argument("--samples", type=int, default=8_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk-blocks", type=int, default=64)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "scaling.json"))
    args = ap.parse_args(argv)
    p = sdlcs.get_preset(args.system)
    plan = sdlcs.solve(p.system, p.task, delta=args.delta or p.table_deltas[1])
    evaluate(plan, 5000, seed=0)  # compile / load the kernels in this process
    S, cb = args.samples, args.chunk_blocks
    rows = {}
    t1, e1 = timed(lambda: evaluate(plan, S, seed=1, jobs=1, chunk_blocks=cb), args.repeats)
    rows["local, 1 worker"] = t1
    t2, e2 = timed(lambda: evaluate(plan, S, seed=1, jobs=2, chunk_blocks=cb), args.repeats)
    rows["local, 2 workers"] = t2
    same = [np.array_equal(e1.mean, e2.mean) and e1.violations == e2.violations]
    try:
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cl, Client(cl) as client:
            evaluate(plan, 2 * 4096 * cb, seed=0, scheduler=client, chunk_blocks=cb)  # warm the workers
            t3, e3 = timed(lambda: evaluate(plan, S, seed=1, scheduler=client, chunk_blocks=cb), args.repeats)
        rows["Dask LocalCluster, 2 workers"] = t3
        same.append(np.array_equal(e1.mean, e3.mean) and e1.violations == e3.violations)
    except ImportError:
        print("dask is not installed: pip install 'sdlcs[dask]'", file=sys.stderr)
    result = [{"engine": k, "seconds": v, "samples_per_second": S / v, "speedup": t1 / v} for k, v in rows.items()]
    for r in result:
        print(f"{r['engine']:<30} {r['samples_per_second']:>12,.0f} samples/s  speed-up {r['speedup']:.2f}x")
    print("identical results on every engine:", all(same))
    write_json(args.out, {"benchmark": "scaling", "system": args.system, "delta": plan.task.delta, "samples": S,
                          "repeats": args.repeats, "chunk_blocks": cb, "identical": all(same), "rows": result})
    return 0


if __name__ == "__main__":
    sys.exit(main())
