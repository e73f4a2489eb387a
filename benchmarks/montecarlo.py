"""Throughput and memory of the Monte Carlo evaluator (:func:`sdlcs.evaluation.montecarlo.evaluate`), one core.

Run ``python benchmarks/montecarlo.py [--samples S] [--dual-samples S] [--repeat R]``.  For each
preset it solves the plan at the tabulated Δ (cartpole 0.1, sliding box 0.01, dual
manipulators 0.3), warms the kernel up, then times ``evaluate(plan, S, seed=0)`` in this
process (``jobs=1``) for both replays, R times, and reports the median samples/s (one
sample = one whole N = 20 step rollout: random numbers, LCP at every step, statistics).
In the same run it times the general path (``sdlcs.evaluation.step.lcs_step`` over a block:
one ``solve_lcp_batch`` per step, NumPy dynamics and statistics:
``_block_stats(..., engine="reference")``) on fewer samples and reports the ratio.  Peak memory at 10^6 samples is measured in a fresh subprocess per
preset (``ru_maxrss`` before and after, and the ``tracemalloc`` peak of a second run).
Output: one JSON document, also written to ``benchmarks/results/montecarlo.json`` with the
machine description and the load average (the machine may be shared: compare within one
run).

``--memprobe PLAN.npz`` is the subprocess entry point.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # single core

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import sdlcs  # noqa: E402
from sdlcs.io.machine import write_json  # noqa: E402
from sdlcs.evaluation.montecarlo import BLOCK, REPLAYS, RolloutModel, _block_stats, evaluate  # noqa: E402
from sdlcs.plan import Plan  # noqa: E402

PRESETS = {"cartpole": 0.1, "sliding_box": 0.01, "dual_manipulators": 0.3}
TARGETS = {"cartpole": 1_000_000, "sliding_box": 300_000, "dual_manipulators": 100_000}
OUT = Path(__file__).resolve().parent / "results" / "montecarlo.json"


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(fn: Any) -> tuple[float, float, Any]:
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def memprobe(path: str, samples: int, replay: str) -> dict[str, Any]:
    """Peak memory of evaluate(plan, samples) in this (fresh) process."""
    plan = Plan.load(path)
    evaluate(plan, 2 * BLOCK, seed=1, replay=replay)  # load / compile the kernels, touch the allocator
    base = _maxrss_mib()
    _, _, ev = _timed(lambda: evaluate(plan, samples, seed=0, replay=replay))
    peak = _maxrss_mib()
    tracemalloc.start()
    evaluate(plan, samples, seed=0, replay=replay)
    _, traced = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"samples": samples, "replay": replay, "maxrss_before_mib": round(base, 1),
            "maxrss_after_mib": round(peak, 1), "maxrss_increase_mib": round(peak - base, 1),
            "tracemalloc_peak_mib": round(traced / 1024 ** 2, 2), "violation_rate": ev.rate}


def reference_rate(plan: Plan, replay: str, samples: int) -> tuple[float, float]:
    """Samples/s (wall, cpu) of the general path over whole blocks, statistics included."""
    model = RolloutModel.from_plan(plan, replay)
    _block_stats(model, 0, 0, 64, False, engine="reference")
    nb = -(-samples // BLOCK)

    def run() -> None:
        for b in range(nb):
            _block_stats(model, 0, b, min(BLOCK, samples - b * BLOCK), False, engine="reference")

    w, c, _ = _timed(run)
    return samples / w, samples / c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000, help="samples per timing (cartpole, box)")
    ap.add_argument("--dual-samples", type=int, default=300_000, help="samples per timing (dual manipulators)")
    ap.add_argument("--ref-samples", type=int, default=3 * BLOCK, help="samples of the general path")
    ap.add_argument("--repeat", type=int, default=3, help="timings per case (the median is reported)")
    ap.add_argument("--memory-samples", type=int, default=1_000_000)
    ap.add_argument("--no-memory", action="store_true", help="skip the memory subprocesses")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--memprobe", metavar="PLAN.npz", help=argparse.SUPPRESS)
    ap.add_argument("--replay", default="exact", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memprobe:
        print(json.dumps(memprobe(args.memprobe, args.memory_samples, args.replay)))
        return

    load0 = os.getloadavg()
    results: list[dict[str, Any]] = []
    memory: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, delta in PRESETS.items():
            p = sdlcs.get_preset(name)
            plan = sdlcs.solve(p.system, p.task, delta=delta)
            S = args.dual_samples if name == "dual_manipulators" else args.samples
            for replay in REPLAYS:
                evaluate(plan, 2 * BLOCK, seed=1, replay=replay)  # warm-up: kernels loaded / compiled
                runs = [_timed(lambda plan=plan, S=S, replay=replay: evaluate(plan, S, seed=0, replay=replay))
                        for _ in range(args.repeat)]
                ev = runs[-1][2]
                wall = float(np.median([S / r[0] for r in runs]))
                cpu = float(np.median([S / r[1] for r in runs]))
                ref_wall, ref_cpu = reference_rate(plan, replay, args.ref_samples)
                entry = {"preset": name, "delta": delta, "replay": replay, "samples": S, "repeat": args.repeat,
                         "samples_per_s": round(wall), "samples_per_s_runs": [round(S / r[0]) for r in runs],
                         "samples_per_s_cpu_time": round(cpu),
                         "reference_samples": args.ref_samples, "reference_samples_per_s": round(ref_wall),
                         "reference_samples_per_s_cpu_time": round(ref_cpu),
                         "speedup_vs_reference": round(wall / ref_wall, 1),
                         "target_samples_per_s": TARGETS[name], "target_met": wall >= TARGETS[name],
                         "violation_rate": ev.rate, "lcp_unsolved": ev.lcp_unsolved, "lcp_choices": ev.lcp_choices,
                         "lcp_ambiguous": ev.lcp_ambiguous}
                results.append(entry)
                print(f"{name:18s} {replay:15s} {wall:12,.0f} samples/s (cpu time {cpu:,.0f})   "
                      f"reference {ref_wall:10,.0f}/s   x{wall / ref_wall:.1f}   target {TARGETS[name]:,}",
                      file=sys.stderr, flush=True)
            if not args.no_memory:
                path = plan.save(Path(tmp) / f"{name}.npz")
                out = subprocess.run([sys.executable, __file__, "--memprobe", str(path), "--memory-samples",
                                      str(args.memory_samples)], capture_output=True, text=True, check=True)
                memory[name] = json.loads(out.stdout.strip().splitlines()[-1])
                print(f"{name:18s} memory at {args.memory_samples:,} samples: {memory[name]}", file=sys.stderr,
                      flush=True)
    payload = {"benchmark": "montecarlo", "block": BLOCK, "horizon": 20, "single_core": True,
               "load_average_start": list(load0), "load_average_end": list(os.getloadavg()),
               "results": results, "memory": memory,
               "note": "samples/s = samples / wall-clock seconds of evaluate(plan, S, seed=0, jobs=1), median of "
                       "the repeats; *_cpu_time uses process CPU time instead (less sensitive to other jobs on a "
                       "shared machine). The reference is the general path (per-step solve_lcp_batch, NumPy) "
                       "timed in the same run."}
    path = write_json(args.out, payload)
    print(json.dumps(payload, indent=1, default=str))
    print(f"written {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
