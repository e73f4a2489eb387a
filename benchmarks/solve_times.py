"""Build and solve times of every preset x Δ (Tables I-III + deterministic) on every installed backend.

Usage::

    python benchmarks/solve_times.py [--repeats 3] [--systems cartpole,sliding_box] [--out benchmarks/results/solve_times.json]

One thread per solve; the median of ``--repeats`` runs is reported.  Writes JSON (with the
machine) and a Markdown table of ratios against Gurobi on the paper's formulation, measured
in the same run.  Gurobi's size-limited pip licence refuses the dual manipulators; such
cells are recorded as "licence".
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import sdlcs
from sdlcs._bench import write_json
from sdlcs.api import compile as compile_
from sdlcs.errors import SolverLicenseError
from sdlcs.solvers.base import SolverSettings, available_backends, get_backend

VARIANTS = {"paper": {}}


def run(systems: list[str], repeats: int, backends: list[str], variants: dict[str, dict]) -> list[dict]:
    rows = []
    for name in systems:
        p = sdlcs.get_preset(name)
        for delta in (*p.table_deltas, None):
            method = "deterministic" if delta is None else "miqpcc"
            task = p.task if delta is None else p.task.with_delta(delta)
            for vname, opts in variants.items():
                for bname in backends:
                    b = get_backend(bname, kind="miqp")
                    builds, solves, res = [], [], None
                    status = "ok"
                    for _ in range(repeats):
                        t0 = time.perf_counter()
                        c = compile_(p.system, task, method, **opts)
                        compile_time = time.perf_counter() - t0
                        try:
                            res = b.solve(c.problem, SolverSettings(mip_gap=1e-6, threads=1))
                        except SolverLicenseError:
                            status = "licence"
                            break
                        builds.append(compile_time + res.build_time)
                        solves.append(res.solve_time)
                    row = {"system": name, "delta": delta, "method": method, "variant": vname, "solver": bname,
                           "status": status}
                    if status == "ok" and res is not None:
                        row.update(termination=res.termination.value, objective=res.objective, bound=res.bound,
                                   gap=res.gap, nodes=res.nodes, solver_version=res.solver_version,
                                   build_time=statistics.median(builds), solve_time=statistics.median(solves),
                                   build_fraction=statistics.median(builds) / max(statistics.median(solves), 1e-12),
                                   runs=len(solves))
                    rows.append(row)
                    print(f"{name:<18} {('det' if delta is None else delta)!s:<6} {vname:<8} {bname:<7} "
                          f"{row.get('termination', status):<10} obj={row.get('objective', float('nan')):.8g} "
                          f"solve={row.get('solve_time', float('nan')):.3f}s", file=sys.stderr)
    return rows


def markdown(rows: list[dict]) -> str:
    ref = {(r["system"], r["delta"]): r for r in rows
           if r["solver"] == "gurobi" and r["variant"] == "paper" and r["status"] == "ok"}
    lines = ["| system | Δ | variant | solver | status | objective | build s | solve s | vs Gurobi (paper) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = "det" if r["delta"] is None else f"{r['delta']:g}"
        if r["status"] != "ok":
            lines.append(f"| {r['system']} | {d} | {r['variant']} | {r['solver']} | {r['status']} | | | | |")
            continue
        g = ref.get((r["system"], r["delta"]))
        ratio = f"{r['solve_time'] / g['solve_time']:.2f}" if g else "n/a"
        lines.append(f"| {r['system']} | {d} | {r['variant']} | {r['solver']} | {r['termination']} | "
                     f"{r['objective']:.8g} | {r['build_time']:.4f} | {r['solve_time']:.3f} | {ratio} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="cartpole,sliding_box,dual_manipulators")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solvers", default=",".join(available_backends("miqp")))
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "solve_times.json"))
    args = ap.parse_args(argv)
    rows = run(args.systems.split(","), args.repeats, args.solvers.split(","), VARIANTS)
    out = write_json(args.out, {"benchmark": "solve_times", "repeats": args.repeats, "threads": 1,
                                "mip_gap": 1e-6, "rows": rows})
    md = markdown(rows)
    Path(out).with_suffix(".md").write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
