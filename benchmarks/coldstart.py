"""The first run: a cold ``sdlcs evaluate`` (empty numba cache) against a warm one, and what the compile costs.

Usage::

    python benchmarks/coldstart.py [--samples 1000] [--repeats 3] [--systems sliding_box,cartpole]   # both by default
    python benchmarks/coldstart.py --docs-only      # rewrite the Markdown table from the JSON

For each system it solves a plan once (at the first Δ of its table), then, ``--repeats``
times: points ``NUMBA_CACHE_DIR`` at a new empty folder and runs the command a user runs,
``python -m sdlcs.cli evaluate PLAN --samples S``, twice in fresh processes: the first is
cold (it compiles every kernel the run needs), the second warm (it loads them from that
cache).  A third process, cold as well, records which kernels and which type
specialisations were compiled and what each cost (numba's ``numba:compile`` events and
its per-overload timers; nested compiles are included in the caller's time).  It also
checks that the cold and the warm run give bit-identical evaluations (violations, mean and
covariance: the compile never changes a result).  Beside the wall seconds it records the CPU
seconds of each process (``getrusage`` of the children): the goal is in wall seconds, but on
a shared machine the CPU seconds of cold − warm are the less noisy measure of the compile.

The goal of issue #15: cold within 15 s of warm on 2 cores.  Output:
``benchmarks/results/coldstart.json`` (with the machine and the load average) and
``benchmarks/results/coldstart.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
GOAL_SECONDS = 15.0

PROBE = r"""
import collections, json, sys, time
from numba.core import event
seen = []
class L(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        seen.append((d.py_func.__name__, str(ev.data["args"])))
    def on_end(self, ev):
        pass
event.register("numba:compile", L())
import sdlcs
from sdlcs.evaluation import jitcache, kernels
from sdlcs.evaluation.montecarlo import evaluate
plan = sdlcs.Plan.load(sys.argv[1])
t = time.perf_counter()
evaluate(plan, int(sys.argv[2]), seed=0)
total = time.perf_counter() - t
rows = []
for name in sorted({n for n, _ in seen}):
    d = getattr(kernels, name, None)
    if d is None or not hasattr(d, "signatures"):
        continue
    for sig in d.signatures:
        tm = d.get_metadata(sig).get("timers", {})
        rows.append({"kernel": name, "signature": str(sig)[:160], "compile_s": tm.get("compiler_lock"),
                     "llvm_s": tm.get("llvm_lock")})
from numba.core.registry import CPUDispatcher
cached = sorted(n for n, d in vars(kernels).items()
                if isinstance(d, CPUDispatcher) and jitcache.cache_entries(d))
here = {n for n, _ in seen}
print(json.dumps({"evaluate_s": total, "compiles": len(seen), "kernels": rows,
                  "compiled_by_helper": [n for n in cached if n not in here]}))
"""


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run(args: list[str], cache: str) -> tuple[float, float, str, str]:
    """Run ``python ARGS`` with ``NUMBA_CACHE_DIR=cache``: wall seconds, CPU seconds, stdout, stderr."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT / "src")}
    c, t = _children_cpu(), time.perf_counter()
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=1800)
    el, cpu = time.perf_counter() - t, _children_cpu() - c
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{r.stderr}")
    return el, cpu, r.stdout, r.stderr


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def measure(systems: list[str], samples: int, repeats: int) -> dict:
    import numpy as np

    import sdlcs

    rows = []
    with tempfile.TemporaryDirectory(prefix="sdlcs-coldstart-") as tmp:
        for name in systems:
            p = sdlcs.get_preset(name)
            plan_path = Path(tmp) / f"{name}.npz"
            sdlcs.solve(p.system, p.task, delta=p.table_deltas[0]).save(plan_path)
            cmd = ["-m", "sdlcs.cli", "evaluate", str(plan_path), "--samples", str(samples), "--json", "--force",
                   "--out"]
            cold, warm, cold_cpu, warm_cpu, same, loads = [], [], [], [], True, []
            for i in range(repeats):
                cache = tempfile.mkdtemp(prefix="numba-cache-", dir=tmp)
                loads.append(_load())
                c, cc, out_c, err_c = _run([*cmd, f"{tmp}/cold.npz"], cache)
                w, wc, out_w, _ = _run([*cmd, f"{tmp}/warm.npz"], cache)
                cold.append(c)
                warm.append(w)
                cold_cpu.append(cc)
                warm_cpu.append(wc)
                ea, eb = sdlcs.Evaluation.load(f"{tmp}/cold.npz"), sdlcs.Evaluation.load(f"{tmp}/warm.npz")
                same &= (ea.violations == eb.violations and np.array_equal(ea.mean, eb.mean)
                         and np.array_equal(ea.cov, eb.cov))
                notices = [ln for ln in err_c.splitlines() if "compiling" in ln]
                print(f"{name}: cold {c:.1f} s, warm {w:.1f} s (CPU {cc:.1f} s, {wc:.1f} s; load {loads[-1]:.2f}); "
                      f"{len(notices)} notice(s) on stderr", flush=True)
            _, _, probe_out, _ = _run(["-c", PROBE, str(plan_path), str(samples)],
                                   tempfile.mkdtemp(prefix="numba-cache-", dir=tmp))
            probe = json.loads(probe_out.strip().splitlines()[-1])
            rows.append({"system": name, "samples": samples, "cold_s": cold, "warm_s": warm,
                         "cold_median_s": statistics.median(cold), "warm_median_s": statistics.median(warm),
                         "excess_median_s": statistics.median(c - w for c, w in zip(cold, warm)),
                         "excess_worst_s": max(c - w for c, w in zip(cold, warm)),
                         "cold_cpu_s": cold_cpu, "warm_cpu_s": warm_cpu,
                         "excess_cpu_median_s": statistics.median(c - w for c, w in zip(cold_cpu, warm_cpu)),
                         "excess_cpu_worst_s": max(c - w for c, w in zip(cold_cpu, warm_cpu)),
                         "goal_met": max(c - w for c, w in zip(cold, warm)) <= GOAL_SECONDS,
                         "identical_results": same, "load_average": loads, "compile_events": probe["compiles"],
                         "kernels": probe["kernels"], "compiled_by_helper": probe.get("compiled_by_helper", [])})
    return {"benchmark": "coldstart", "goal_seconds": GOAL_SECONDS, "rows": rows}


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def markdown(doc: dict) -> str:
    m = doc.get("machine", {})
    lines = [f"Cold first `sdlcs evaluate --samples {doc['rows'][0]['samples']}` (empty `NUMBA_CACHE_DIR`) against a "
             f"warm one, {m.get('cpu', '?')}, {m.get('cores', '?')} cores; medians over "
             f"{len(doc['rows'][0]['cold_s'])} runs (`python benchmarks/coldstart.py`).", "",
             "| system | cold s | warm s | cold − warm, median | worst | within 15 s | cold − warm CPU s, median | worst "
             "| load |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['system']} | {r['cold_median_s']:.1f} | {r['warm_median_s']:.1f} | "
                     f"{r['excess_median_s']:.1f} | {r['excess_worst_s']:.1f} | {'yes' if r['goal_met'] else 'no'} | "
                     f"{_num(r.get('excess_cpu_median_s'))} | {_num(r.get('excess_cpu_worst_s'))} | "
                     f"{min(r['load_average']):.1f}-{max(r['load_average']):.1f} |")
    for r in doc["rows"]:
        lines += ["", f"What the cold run of {r['system']} compiles in its own process (one cold process; a kernel's "
                  "time includes the kernels it calls):", "",
                  "| kernel | compile s | of which LLVM s | signature |", "|---|---|---|---|"]
        for k in sorted(r["kernels"], key=lambda k: -(k["compile_s"] or 0)):
            lines.append(f"| {k['kernel']} | {k['compile_s'] or 0:.1f} | {k['llvm_s'] or 0:.1f} | "
                         f"`{k['signature'][:60]}...` |")
        helper = r.get("compiled_by_helper")
        if helper:
            lines += ["", "Compiled at the same time by the second process, and loaded from the cache here: "
                      + ", ".join(f"`{n}`" for n in helper) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="sliding_box,cartpole")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(RESULTS / "coldstart.json"))
    ap.add_argument("--docs-only", action="store_true", help="only rewrite the .md from the JSON")
    args = ap.parse_args(argv)
    from sdlcs.io.machine import write_results

    doc = None if args.docs_only else measure([s.strip() for s in args.systems.split(",") if s.strip()],
                                              args.samples, args.repeats)
    print(write_results(args.out, doc, markdown))
    return 0


if __name__ == "__main__":
    sys.exit(main())
