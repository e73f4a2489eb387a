"""The same tree on every machine: nodes and objectives under each OpenBLAS kernel (issue 18).

Usage::

    python benchmarks/kernels.py [--kernels Prescott,Sandybridge,Haswell,SkylakeX] [--seeds 0-2]
        [--out benchmarks/results/kernels.json]

OpenBLAS (numpy's and SciPy's BLAS) picks a CPU kernel per machine, and the kernels round
differently in the last bits.  Each kernel runs in a subprocess with ``OPENBLAS_CORETYPE`` set
(the kernels this CPU cannot run are left out), and compiles and solves the same cases with
the default SCIP path (one thread, gap 1e-6) under each SCIP seed.  A case whose node counts
differ between kernels has a tree that depends on the machine, not on the model.  The JSON
records, per kernel, the OpenBLAS core that actually ran, and per case and seed the nodes,
the objective and the number of rows of the compiled model.

To measure another commit's code (say the one before round 10), run this script with that
commit's ``src`` first on ``PYTHONPATH`` (``git worktree add``); the subprocesses inherit it.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from sdlcs.io.machine import OPENBLAS_KERNELS, openblas_kernels, write_json  # noqa: E402

#: (system, Δ, preset overrides): the box's table and its long horizon, the dual at one Δ.
CASES = [("sliding_box", d, {}) for d in (0.002, 0.01, 0.1, 0.5)] + [
    ("sliding_box", 0.1, {"N": 40}), ("dual_manipulators", 0.3, {}), ("cartpole", 0.1, {})]
#: More cases for ``--cases``, by name.
EXTRA_CASES = {"dual_manipulators/0.3/N=40": ("dual_manipulators", 0.3, {"N": 40}),
               "dual_manipulators/0.2": ("dual_manipulators", 0.2, {})}

_CHILD = r"""
import json, pickle, sys
import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.solvers.base import SolverSettings, get_backend

cases, seeds = json.loads(sys.argv[1]), json.loads(sys.argv[2])
from sdlcs.io.machine import openblas_core
arch = openblas_core()
rows = []
for name, delta, kw in cases:
    p = sdlcs.get_preset(name, **kw)
    c = compile_(p.system, p.task.with_delta(delta), "miqpcc")
    for seed in seeds:
        r = get_backend("scip", kind="miqp").solve(c.problem, SolverSettings(mip_gap=1e-6, threads=1, seed=seed, time_limit=60))
        rows.append({"case": f"{name}/{delta}" + "".join(f"/{k}={v}" for k, v in kw.items()), "seed": seed,
                     "nodes": int(r.nodes), "objective": r.objective, "termination": r.termination.value,
                     "rows": int(c.problem.A_in.shape[0]), "cuts": int(c.info["cuts"].get("cuts", 0))})
pickle.dump({"arch": arch, "rows": rows}, sys.stdout.buffer)
"""


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernels", default=",".join(OPENBLAS_KERNELS))
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "kernels.json"))
    ap.add_argument("--label", default="this commit", help="what code ran (recorded in the JSON)")
    ap.add_argument("--cases", default="", help="comma-separated case names instead of the default set "
                    "(e.g. sliding_box/0.5, " + ", ".join(EXTRA_CASES) + ")")
    args = ap.parse_args(argv)
    bad = [k for k in args.kernels.split(",") if k not in OPENBLAS_KERNELS]
    if bad:
        ap.error(f"unknown kernels {bad}; choose from {', '.join(OPENBLAS_KERNELS)}")
    kernels = openblas_kernels(args.kernels.split(","))
    seeds = _seeds(args.seeds)
    named = {f"{n}/{d}" + "".join(f"/{k}={v}" for k, v in kw.items()): (n, d, kw) for n, d, kw in CASES}
    named.update(EXTRA_CASES)
    if args.cases:
        bad = [c for c in args.cases.split(",") if c not in named]
        if bad:
            ap.error(f"unknown cases {bad}; choose from {', '.join(named)}")
    case_list = [named[c] for c in args.cases.split(",")] if args.cases else CASES
    results = {}
    for k in kernels:
        env = {**os.environ, "OPENBLAS_CORETYPE": k}
        r = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(case_list), json.dumps(seeds)],
                           capture_output=True, env=env, timeout=3600)
        if r.returncode:
            print(f"kernel {k} failed:\n{r.stderr.decode()[-2000:]}", file=sys.stderr)
            return 1
        results[k] = pickle.loads(r.stdout)
        print(f"{k} (OpenBLAS core {results[k]['arch']}): done", file=sys.stderr)
    by = {(row["case"], row["seed"]): {} for res in results.values() for row in res["rows"]}
    for k, res in results.items():
        for row in res["rows"]:
            by[(row["case"], row["seed"])][k] = row
    table = []
    for (case, seed), per in by.items():
        nodes = {k: v["nodes"] for k, v in per.items()}
        table.append({"case": case, "seed": seed, "nodes": nodes, "rows": {k: v["rows"] for k, v in per.items()},
                      "cuts": {k: v["cuts"] for k, v in per.items()},
                      "objective": {k: v["objective"] for k, v in per.items()},
                      "same_tree": len(set(nodes.values())) == 1})
    lines = ["| case | seed | nodes per kernel | rows per kernel | same tree |", "|---|---|---|---|---|"]
    for t in table:
        lines.append(f"| {t['case']} | {t['seed']} | {' / '.join(str(v) for v in t['nodes'].values())} | "
                     f"{' / '.join(str(v) for v in t['rows'].values())} | {'yes' if t['same_tree'] else 'no'} |")
    payload = {"benchmark": "kernels", "kernels": {k: r["arch"] for k, r in results.items()}, "seeds": seeds,
               "code": args.label, "table": table,
               "same_tree": sum(t["same_tree"] for t in table), "cases": len(table), "markdown": "\n".join(lines)}
    write_json(Path(args.out), payload)
    ran = ", ".join(f"{k} ({a[0] if a else '?'})" for k, a in payload["kernels"].items())
    Path(args.out).with_suffix(".md").write_text(
        f"# Nodes per OpenBLAS kernel ({args.label}; seeds {seeds}, default SCIP path, 1 thread, gap 1e-6)\n\n"
        f"Kernels (OpenBLAS core that ran): {ran}.\n\n" + "\n".join(lines) + f"\n\nSame tree under every kernel: {payload['same_tree']} of {payload['cases']}.\n",
        encoding="utf-8")
    print("\n".join(lines))
    print(f"same tree under every kernel: {payload['same_tree']} of {payload['cases']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
