"""Build and solve times of every preset x Δ (Tables I-III + deterministic) on every installed
backend and formulation variant.

Usage::

    python benchmarks/solve_times.py [--repeats 3] [--systems cartpole,sliding_box]
        [--variants core|all|paper,default,...] [--solvers scip,gurobi] [--time-limit 60]
        [--out benchmarks/results/solve_times.json]

One thread per solve, relative gap 1e-6.  Every case runs all its (variant, solver) pairs
in turn, ``--repeats`` times over (interleaved, so that load on a shared machine hits every
variant alike); the median of the runs is reported.  The JSON has every run (build time =
compile + the backend's model build, solve time, nodes, objective, bound, gap, solver
version) and the machine; the Markdown file has the per-case table, the ratio of each
solve time to the paper's formulation on Gurobi *measured in the same run*, and per-preset
medians of those ratios.  Gurobi's size-limited pip licence refuses the dual manipulators;
such cells are recorded as "licence".

Baselines (issue 4): ``--baselines on`` (default) also solves ERM [13] at β ∈ {1e3, 1e4, 1e5}
and the chance complementarity of [14] at Δ_z = 0.5 on IPOPT, per preset, from the
deterministic MIQP plan (solved once per preset by the default path; its time is reported
apart as ``init_time`` and is not part of the NLP's solve time).  ``--baselines only``
re-runs just these and replaces them in an existing ``--out`` JSON.

Variants
--------
``paper``      the formulation exactly as the paper writes it (one M, nothing added);
``default``    the compiler's defaults (see ``docs/solve_speed.md``);
``sweep``      the defaults, solving the Δ of a table from the smallest Δ up with each plan
               as the MIP start of the next (feasible, since the feasible set grows with Δ),
               and the deterministic twin last; the compiler polishes each start's modes and
               uses its cost as an objective cutoff of the LP bounds (``polish``, ``cutoff``);
``sweep-plain`` the same sweep with the start passed as it is (``polish=False, cutoff=False``);
``paper+X``    the paper's formulation with one option X switched on;
``default-X``  the defaults with one option X switched off.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import sdlcs
from sdlcs.io.machine import write_json
from sdlcs.api import compile as compile_
from sdlcs.errors import SolverLicenseError
from sdlcs.formulations.miqpcc import DEFAULT_OPTIONS
from sdlcs.solvers.base import SolverSettings, available_backends, get_backend

#: option sets; "formulation" selects the preset, the rest override it
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {"formulation": "paper"},
    "default": {},
    "sweep": {},
    "sweep-plain": {"polish": False, "cutoff": False},
    "paper+tight": {"formulation": "paper", "big_m": "tight", "bounds": "lp", "bound_rounds": 2},
    "paper+fix": {"formulation": "paper", "fix_modes": True, "bounds": "lp", "bound_rounds": 2},
    "paper+hull": {"formulation": "paper", "cuts": "hull"},
    "paper+prio": {"formulation": "paper", "priorities": True},
    "paper+ind": {"formulation": "paper", "indicators": True},
    "default-lp": {"bounds": "interval"},
    "default-round2": {"bound_rounds": 1},
    "default-fix": {"fix_modes": False},
    "default-hull": {"cuts": None},
    "default+prio": {"priorities": True},
    "default+ind": {"indicators": True},
}
CORE = ("paper", "default", "sweep", "sweep-plain")
#: backends that run only the core variants (slow or experimental)
CORE_ONLY_SOLVERS = ("highs",)


def _backend(name: str) -> Any:
    """A registered backend, or the unregistered HiGHS outer-approximation backend."""
    from sdlcs.solvers.base import BACKENDS

    if name == "highs" and name not in BACKENDS:
        from sdlcs.solvers.highs import HighsBackend

        return HighsBackend()
    return get_backend(name, kind="miqp")


def _cases(systems: list[str]) -> list[tuple[str, float | None]]:
    out = []
    for name in systems:
        p = sdlcs.get_preset(name)
        out += [(name, d) for d in (*p.table_deltas, None)]
    return out


def _run_one(name: str, delta: float | None, opts: dict[str, Any], solver: str, time_limit: float,
             start: Any = None) -> dict[str, Any]:
    p = sdlcs.get_preset(name)
    method = "deterministic" if delta is None else "miqpcc"
    task = p.task if delta is None else p.task.with_delta(delta)
    kw = dict(opts)
    if start is not None:
        kw["start"] = start
    t0 = time.perf_counter()
    c = compile_(p.system, task, method, **kw)
    compile_time = time.perf_counter() - t0
    b = _backend(solver)
    try:
        res = b.solve(c.problem, SolverSettings(mip_gap=1e-6, threads=1, time_limit=time_limit))
    except SolverLicenseError:
        return {"status": "licence"}
    return {"status": "ok", "termination": res.termination.value, "objective": res.objective, "bound": res.bound,
            "gap": res.gap, "nodes": res.nodes, "solver_version": res.solver_version, "compile_time": compile_time,
            "backend_build_time": res.build_time, "build_time": compile_time + res.build_time,
            "solve_time": res.solve_time, "bounds_time": c.info.get("build_breakdown", {}).get("bounds", 0.0),
            "start_time": c.info.get("build_breakdown", {}).get("start", 0.0),
            "x": res.x, "compiled": c}


def run(systems: list[str], repeats: int, solvers: list[str], variants: list[str], time_limit: float,
        log=sys.stderr) -> list[dict[str, Any]]:
    rows: dict[tuple, dict[str, Any]] = {}
    runs: dict[tuple, list[dict[str, Any]]] = {}
    pairs = [(v, s) for v in variants for s in solvers
             if v in CORE or s not in CORE_ONLY_SOLVERS]
    refused: set[tuple] = set()
    by_system: dict[str, list] = {}
    for case in _cases(systems):
        by_system.setdefault(case[0], []).append(case)
    for name, cases in by_system.items():
        # the sweep: smallest Δ first (its plan is feasible for every larger Δ), the deterministic twin last
        order = sorted([c for c in cases if c[1] is not None], key=lambda c: c[1]) + [c for c in cases if c[1] is None]
        for rep in range(repeats):
            prev: dict[str, Any] = {}
            for case in order:
                for v, s in pairs:
                    key = (case[0], case[1], v, s)
                    if (case[0], s) in refused:
                        rows[key] = {"status": "licence"}
                        continue
                    start = prev.get((v, s)) if v.startswith("sweep") else None
                    r = _run_one(case[0], case[1], VARIANTS[v], s, time_limit, start=start)
                    if r["status"] == "licence":
                        refused.add((case[0], s))
                        rows[key] = {"status": "licence"}
                        print(f"{case[0]:<18} {'det' if case[1] is None else case[1]!s:<6} {v:<15} {s:<7} licence",
                              file=log)
                        continue
                    if v.startswith("sweep") and r.get("x") is not None:
                        prev[(v, s)] = r["x"]                 # the next Δ's MIP start
                    r.pop("x", None)
                    r.pop("compiled", None)
                    runs.setdefault(key, []).append(r)
                    print(f"{case[0]:<18} {'det' if case[1] is None else case[1]!s:<6} {v:<15} {s:<7} "
                          f"{r['termination']:<10} obj={r['objective']:.10g} build={r['build_time']:.3f}s "
                          f"solve={r['solve_time']:.3f}s nodes={r['nodes']}", file=log, flush=True)
    out = []
    for name, cases in by_system.items():
        for case in cases:
            for v, s in pairs:
                key = (case[0], case[1], v, s)
                base = {"system": case[0], "delta": case[1], "method": "deterministic" if case[1] is None else "miqpcc",
                        "variant": v, "solver": s}
                if key in rows and key not in runs:
                    out.append({**base, **rows[key]})
                    continue
                rs = runs.get(key, [])
                if not rs:
                    continue
                med = lambda k: statistics.median(r[k] for r in rs)  # noqa: E731
                last = rs[-1]
                out.append({**base, "status": "ok", "termination": last["termination"],
                            "terminations": [r["termination"] for r in rs],
                            "objective": last["objective"], "bound": last["bound"], "gap": last["gap"],
                            "nodes": int(med("nodes")), "solver_version": last["solver_version"],
                            "compile_time": med("compile_time"), "backend_build_time": med("backend_build_time"),
                            "bounds_time": med("bounds_time"), "start_time": med("start_time"),
                            "build_time": med("build_time"),
                            "solve_time": med("solve_time"),
                            "build_fraction": med("build_time") / max(med("solve_time"), 1e-12),
                            "solve_times": [r["solve_time"] for r in rs], "runs": len(rs)})
    return out


BASELINES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("erm", {"beta": 1e3}), ("erm", {"beta": 1e4}), ("erm", {"beta": 1e5}), ("ccc-nlp", {"delta_z": 0.5}))


def run_baselines(systems: list[str], repeats: int, log=sys.stderr) -> list[dict[str, Any]]:
    """ERM and the NLP chance complementarity on IPOPT (module docstring): one row per case."""
    from sdlcs.api import plan_from_result
    from sdlcs.errors import NoPlanError

    out = []
    for name in systems:
        p = sdlcs.get_preset(name)
        t0 = time.perf_counter()
        init = sdlcs.solve(p.system, p.task, method="deterministic", mip_gap=1e-6)
        init_time = time.perf_counter() - t0
        for method, opts in BASELINES:
            rs = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                c = compile_(p.system, p.task, method, init=init, **opts)
                compile_time = time.perf_counter() - t0
                res = get_backend("ipopt", kind="nlp").solve(c.problem, SolverSettings())
                try:
                    plan = plan_from_result(c, res)
                    info, status = plan.info, "ok"
                except NoPlanError as exc:
                    info, status = dict(res.info), f"no plan: {exc}"[:200]
                rs.append({"status": status, "termination": res.termination.value, "objective": res.objective,
                           "iterations": res.nodes, "converged": bool(info.get("converged", False)),
                           "complementarity_residual": info.get("complementarity_residual"),
                           "homotopy_steps": info.get("homotopy_steps"), "compile_time": compile_time,
                           "build_time": compile_time + res.build_time, "solve_time": res.solve_time,
                           "solver_version": res.solver_version})
            med = lambda k: statistics.median(r[k] for r in rs)  # noqa: E731
            last = rs[-1]
            label = ", ".join(f"{k}={v:g}" for k, v in opts.items())
            row = {**last, "system": name, "delta": None, "method": method, "variant": label, "solver": "ipopt",
                   "init": "deterministic", "init_time": init_time, "build_time": med("build_time"),
                   "solve_time": med("solve_time"), "solve_times": [r["solve_time"] for r in rs], "runs": len(rs)}
            out.append(row)
            print(f"{name:<18} {method:<8} {label:<12} ipopt   {row['termination']:<10} obj={row['objective']:.10g} "
                  f"build={row['build_time']:.3f}s solve={row['solve_time']:.3f}s iters={row['iterations']}",
                  file=log, flush=True)
    return out


def baselines_markdown(rows: list[dict[str, Any]], miqp_rows: list[dict[str, Any]]) -> str:
    """The baselines beside the MIQPCC's default path on the same preset (median over Δ)."""
    if not rows:
        return ""
    lines = ["", "## Baselines on IPOPT (issue 4), beside the MIQPCC", "",
             "ERM [13] and the chance complementarity of [14] are NLPs (no Δ: [14] at Δ_z = 0.5 is "
             "complementarity on the mean), started from the deterministic MIQP plan (*init s*, solved "
             "once per preset, not included in *solve s*). *MIQPCC s* is the median solve time of the "
             "default path (default / scip) over the table's Δ in the same run.", "",
             "| system | method | setting | status | objective | iterations | converged | build s | solve s "
             "| init s | MIQPCC s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mi = [q["solve_time"] for q in miqp_rows if q["system"] == r["system"] and q.get("status") == "ok"
              and q["variant"] == "default" and q["solver"] == "scip" and q["delta"] is not None]
        ms = f"{statistics.median(mi):.3f}" if mi else "n/a"
        lines.append(f"| {r['system']} | {r['method']} | {r['variant']} | {r['termination']} | {r['objective']:.8g} "
                     f"| {r['iterations']} | {'yes' if r['converged'] else 'NO'} | {r['build_time']:.3f} "
                     f"| {r['solve_time']:.3f} | {r['init_time']:.2f} | {ms} |")
    return "\n".join(lines) + "\n"


def _ratio_table(rows: list[dict[str, Any]]) -> tuple[dict, dict]:
    ref = {(r["system"], r["delta"]): r for r in rows
           if r["solver"] == "gurobi" and r["variant"] == "paper" and r.get("status") == "ok"}
    ratios: dict[tuple, list[float]] = {}
    totals: dict[tuple, list[float]] = {}
    for r in rows:
        g = ref.get((r["system"], r["delta"]))
        if r.get("status") != "ok" or g is None:
            continue
        ratios.setdefault((r["system"], r["variant"], r["solver"]), []).append(r["solve_time"] / g["solve_time"])
        totals.setdefault((r["system"], r["variant"], r["solver"]), []).append(
            (r["solve_time"] + r["build_time"]) / (g["solve_time"] + g["build_time"]))
    return ratios, totals


def markdown(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    ratios, totals = _ratio_table(rows)
    ref = {(r["system"], r["delta"]): r for r in rows
           if r["solver"] == "gurobi" and r["variant"] == "paper" and r.get("status") == "ok"}
    lines = [f"# Solve times ({meta['date']}, {meta['cpu']}, {meta['cores']} cores, 1 thread per solve, "
             f"gap 1e-6, median of {meta['repeats']} runs)", ""]
    lines += ["The default open-source path is **default / scip**. \"vs Gurobi\" is the solve time over that of "
              "the paper's formulation on Gurobi in the same run; \"total\" adds the build time on both sides.", ""]
    # summary per preset
    lines += ["## Median ratio to Gurobi on the paper's formulation, per preset", "",
              "| system | variant | solver | median solve ratio | median total ratio | max solve s | max total s "
              "| max build fraction |",
              "|---|---|---|---|---|---|---|---|"]
    systems = list(dict.fromkeys(r["system"] for r in rows))
    for sysname in systems:
        combos = list(dict.fromkeys((r["variant"], r["solver"]) for r in rows if r["system"] == sysname))
        for v, s in combos:
            rs = [r for r in rows if r["system"] == sysname and r["variant"] == v and r["solver"] == s
                  and r.get("status") == "ok"]
            if not rs:
                lines.append(f"| {sysname} | {v} | {s} | licence | | | | |")
                continue
            rat = ratios.get((sysname, v, s))
            tot = totals.get((sysname, v, s))
            mr = f"{statistics.median(rat):.2f}" if rat else "n/a"
            mt = f"{statistics.median(tot):.2f}" if tot else "n/a"
            mark = " **" if (v, s) == ("default", "scip") else ""
            lines.append(f"| {sysname} | {v}{mark} | {s} | {mr} | {mt} | {max(r['solve_time'] for r in rs):.3f} | "
                         f"{max(r['solve_time'] + r['build_time'] for r in rs):.3f} | "
                         f"{max(r['build_fraction'] for r in rs):.1%} |")
    lines += ["", "## Per case", "",
              "| system | Δ | variant | solver | status | objective | nodes | build s | solve s | build/solve | vs Gurobi (paper) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = "det" if r["delta"] is None else f"{r['delta']:g}"
        if r.get("status") != "ok":
            lines.append(f"| {r['system']} | {d} | {r['variant']} | {r['solver']} | {r.get('status')} | | | | | | |")
            continue
        g = ref.get((r["system"], r["delta"]))
        ratio = f"{r['solve_time'] / g['solve_time']:.2f}" if g else "n/a"
        term = r["termination"] if len(set(r["terminations"])) == 1 else "/".join(r["terminations"])
        lines.append(f"| {r['system']} | {d} | {r['variant']} | {r['solver']} | {term} | {r['objective']:.10g} | "
                     f"{r['nodes']} | {r['build_time']:.4f} | {r['solve_time']:.3f} | {r['build_fraction']:.1%} | {ratio} |")
    # objective check: every variant against the paper's formulation on the same solver
    lines += ["", "## Objective check (relative difference to the paper's formulation, same solver)", ""]
    worst: dict[tuple, float] = {}
    for r in rows:
        if r.get("status") != "ok" or r["variant"] == "paper":
            continue
        p = next((q for q in rows if q["system"] == r["system"] and q["delta"] == r["delta"] and q["variant"] == "paper"
                  and q["solver"] == r["solver"] and q.get("status") == "ok"), None)
        if p is None:
            continue
        rel = abs(r["objective"] - p["objective"]) / max(abs(p["objective"]), 1e-12)
        k = (r["variant"], r["solver"])
        worst[k] = max(worst.get(k, 0.0), rel)
    lines += ["| variant | solver | max relative difference |", "|---|---|---|"]
    lines += [f"| {v} | {s} | {w:.1e} |" for (v, s), w in worst.items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="cartpole,sliding_box,dual_manipulators")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solvers", default=",".join(available_backends("miqp")))
    ap.add_argument("--variants", default="all", help="core, all, or a comma-separated list of " + ", ".join(VARIANTS))
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per solve")
    ap.add_argument("--baselines", choices=("on", "off", "only"), default="on",
                    help="also time ERM and [14] on IPOPT; 'only' replaces them in an existing --out")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "solve_times.json"))
    args = ap.parse_args(argv)
    import json

    systems = args.systems.split(",")
    if args.variants == "all":
        variants = list(VARIANTS)
    elif args.variants == "core":
        variants = list(CORE)
    else:
        variants = args.variants.split(",")
        bad = [v for v in variants if v not in VARIANTS]
        if bad:
            ap.error(f"unknown variants {bad}; choose from {', '.join(VARIANTS)}")
    solvers = [s for s in args.solvers.split(",") if s]
    if args.baselines == "only":
        if not Path(args.out).is_file():
            ap.error(f"--baselines only adds the baselines to an existing result, but {args.out} does not exist; "
                     "run without --baselines only first, or point --out at an earlier result")
        payload = json.loads(Path(args.out).read_text())
        payload["baselines"] = run_baselines(systems, args.repeats)   # the MIQP rows keep their machine entry
        payload["baselines_date"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        payload["baselines_repeats"] = args.repeats
    else:
        rows = run(systems, args.repeats, solvers, variants, args.time_limit)
        payload = {"benchmark": "solve_times", "repeats": args.repeats, "threads": 1, "mip_gap": 1e-6,
                   "time_limit": args.time_limit, "solvers": solvers, "variants": {v: VARIANTS[v] for v in variants},
                   "default_options": {k: v for k, v in DEFAULT_OPTIONS.items()}, "rows": rows,
                   "baselines": run_baselines(systems, args.repeats) if args.baselines == "on" else []}
    out = write_json(args.out, payload)
    meta = json.loads(Path(out).read_text())["machine"]
    meta["repeats"] = payload["repeats"]
    md = markdown(payload["rows"], meta) + baselines_markdown(payload.get("baselines", []), payload["rows"])
    Path(out).with_suffix(".md").write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
