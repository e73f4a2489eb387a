"""The ``sdlcs`` command line.

Exit codes: 0 a plan (optimal, or feasible with its gap stated); 1 no plan (infeasible,
time limit without incumbent, solver or licence failure); 2 bad input.
"""

from __future__ import annotations

import argparse
import difflib
import inspect
import json
import logging
import sys
from dataclasses import fields
from typing import Any, Sequence

import numpy as np

from .errors import NoPlanError, SdlcsError, TaskError

__all__ = ["main"]

log = logging.getLogger("sdlcs.cli")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit with code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def build_problem(system_name: str, sets: Sequence[str], delta: float | None, eps: float | None):
    """Build (preset, system, task) from a preset name and ``--set KEY=VALUE`` overrides.

    Keys may be preset choices (e.g. ``u_max``), fields of the system (``W``, ``std_F``...)
    or fields of the task (``x0``, ``N``...).  Values are JSON.
    """
    from .system import SDLCS
    from .systems import _registry, get_preset
    from .task import Task

    overrides: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise TaskError(f"--set {item!r}: write KEY=VALUE, e.g. --set u_max=4")
        k, v = item.split("=", 1)
        overrides[k.strip()] = _parse_value(v.strip())
    reg = _registry()
    key = system_name.replace("-", "_")
    fn = reg.get(key)
    choice_names = set(inspect.signature(fn).parameters) - {"delta"} if fn else set()
    sys_fields = {f.name for f in fields(SDLCS)}
    task_fields = {f.name for f in fields(Task)} - {"delta", "eps"}
    pre_kw = {k: v for k, v in overrides.items() if k in choice_names}
    preset = get_preset(system_name, **pre_kw)
    system, task = preset.system, preset.task
    sys_kw = {k: v for k, v in overrides.items() if k not in pre_kw and k in sys_fields}
    task_kw = {k: v for k, v in overrides.items() if k not in pre_kw and k not in sys_kw and k in task_fields}
    unknown = set(overrides) - set(pre_kw) - set(sys_kw) - set(task_kw)
    if unknown:
        k = sorted(unknown)[0]
        known = sorted(choice_names | sys_fields | task_fields)
        close = difflib.get_close_matches(k, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(known)}"
        raise TaskError(f"--set {k}: unknown key{hint}")
    if sys_kw:
        system = system.replace(**{k: (np.array(v, dtype=float) if isinstance(v, list) else v) for k, v in sys_kw.items()})
    if delta is not None:
        task_kw["delta"] = delta
    if eps is not None:
        task_kw["eps"] = eps
    if task_kw:
        task = task.replace(**{k: (np.array(v, dtype=float) if isinstance(v, list) and k != "constraints" else v)
                               for k, v in task_kw.items()})
    return preset, system, task


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def cmd_solve(args: argparse.Namespace) -> int:
    from .api import compile as compile_
    from .api import plan_from_result
    from .solvers.base import SolverSettings, get_backend

    method = "deterministic" if args.deterministic else args.method
    if args.deterministic and args.method not in ("miqpcc", "deterministic"):
        raise TaskError("--deterministic cannot be combined with --method " + args.method)
    _, system, task = build_problem(args.system, args.set or [], args.delta, args.eps)
    settings = SolverSettings(time_limit=args.time_limit, mip_gap=args.mip_gap, threads=args.threads, seed=args.seed,
                              verbose=args.verbose)
    options: dict[str, Any] = {}
    if getattr(args, "beta", None) is not None:
        options["beta"] = args.beta
    if getattr(args, "delta_z", None) is not None:
        options["delta_z"] = args.delta_z
    compiled = compile_(system, task, method, **options)
    backend = get_backend(args.solver or ("scip" if compiled.kind == "miqp" else "ipopt"), kind=compiled.kind)
    result = backend.solve(compiled.problem, settings)
    prob = compiled.problem
    out: dict[str, Any] = {"system": system.name, "method": method, "delta": task.delta,
                           "status": result.termination.value, "objective": _num(result.objective),
                           "bound": _num(result.bound), "gap": _num(result.gap), "nodes": result.nodes,
                           "solver": result.solver, "solver_version": result.solver_version,
                           "build_time": compiled.build_time + result.build_time, "solve_time": result.solve_time,
                           "n_variables": int(getattr(prob, "n", 0)), "n_binaries": int(getattr(prob, "n_integer", 0))}
    try:
        plan = plan_from_result(compiled, result, settings)
    except NoPlanError as exc:
        out["error"] = str(exc)
        _emit(args, out, ok=False)
        return 1
    if args.out:
        out["out"] = str(plan.save(args.out))
    _emit(args, out, ok=True)
    return 0


def _num(v: float) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _emit(args: argparse.Namespace, out: dict[str, Any], ok: bool) -> None:
    if args.json:
        print(json.dumps(out))
        return
    if not ok:
        print(f"no plan: {out['error']}", file=sys.stderr)
        print(f"  status {out['status']}, bound {_fmt(out['bound'])}, solve time {out['solve_time']:.3f} s", file=sys.stderr)
        return
    gap_note = "" if out["status"] == "optimal" else f"  (NOT proved optimal: gap {_fmt(out['gap'])})"
    print(f"{out['system']}: {out['method']} plan, Δ = {out['delta']:g}{gap_note}")
    print(f"  status      {out['status']}")
    print(f"  objective   {_fmt(out['objective'])}   bound {_fmt(out['bound'])}   gap {_fmt(out['gap'])}")
    print(f"  solver      {out['solver_version']}, {out['nodes']} nodes")
    print(f"  size        {out['n_variables']} variables, {out['n_binaries']} binary")
    print(f"  time        build {out['build_time']:.3f} s, solve {out['solve_time']:.3f} s")
    if "out" in out:
        print(f"  saved       {out['out']}")


def cmd_systems(args: argparse.Namespace) -> int:
    from .systems import PRESETS, get_preset

    rows = []
    for name in PRESETS:
        p = get_preset(name)
        rows.append({"name": name, "table": p.table, "nx": p.system.nx, "nu": p.system.nu, "nc": p.system.nc,
                     "N": p.task.N, "deltas": list(p.table_deltas), "choices": p.choices})
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"{r['name']:<18} {r['table']:<10} nx={r['nx']} nu={r['nu']} nc={r['nc']} N={r['N']}  "
                  f"Δ ∈ {r['deltas']}  choices {r['choices']}")
    return 0


def cmd_solvers(args: argparse.Namespace) -> int:
    from .solvers.base import BACKENDS, _load

    rows = []
    for name in BACKENDS:
        b = _load(name)
        ok = b.available()
        row = {"name": name, "kinds": list(b.kinds), "installed": ok, "version": b.version() if ok else None,
               "licence": (b.license_state() if hasattr(b, "license_state") else "n/a") if ok else None,
               "install": None if ok else b.install_hint}
        rows.append(row)
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            if r["installed"]:
                print(f"{r['name']:<8} {'/'.join(r['kinds']):<5} installed  {r['version']}; {r['licence']}")
            else:
                print(f"{r['name']:<8} {'/'.join(r['kinds']):<5} missing    {r['install']}")
    return 0


def _progress_bar(enabled: bool):
    """A one-line progress bar on stderr (only on a terminal)."""
    if not enabled:
        return None
    import time as _t

    t0 = _t.perf_counter()

    def show(done: int, total: int) -> None:
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        el = _t.perf_counter() - t0
        sys.stderr.write(f"\r  [{bar:<30}] {done}/{total} samples, {el:.1f} s")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return show


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .montecarlo import evaluate
    from .plan import Plan

    plan = Plan.load(args.plan)
    show = _progress_bar(sys.stderr.isatty() and not args.json)
    ev = evaluate(plan, args.samples, seed=args.seed, replay=args.replay, per_step_params=args.per_step_params,
                  confidence=args.confidence, jobs=args.jobs, progress=show,
                  keep_trajectories=args.keep_trajectories)
    out = {"system": plan.system.name, "method": plan.method, **ev.summary()}
    if args.out:
        out["out"] = str(ev.save(args.out))
    if args.json:
        print(json.dumps(out))
        return 0
    verdict = "within" if ev.ci_high <= ev.delta else ("above" if ev.ci_low > ev.delta else "not distinguishable from")
    print(f"{plan.system.name}: {plan.method} plan, Δ = {ev.delta:g}, {ev.replay} replay, seed {ev.seed}")
    print(f"  violation rate  {ev.rate:.4g}  ({ev.violations}/{ev.samples}), "
          f"{ev.confidence:.0%} CI [{ev.ci_low:.4g}, {ev.ci_high:.4g}]: {verdict} Δ")
    worst = np.argsort(ev.first_failure)[::-1][:3]
    for l in worst:
        if ev.first_failure[l] > 0:
            print(f"  first failure   {ev.inequality_names[l]}: {ev.first_failure[l]:.4g}")
    print(f"  LCP             {ev.lcp_unsolved} unsolved, {ev.lcp_choices} sample-steps with several solutions "
          f"({ev.lcp_ambiguous} differ in Cλ)")
    print(f"  speed           {ev.samples_per_second:,.0f} samples/s ({ev.elapsed:.2f} s)")
    if "out" in out:
        print(f"  saved           {out['out']}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce
    from .systems import PRESETS

    systems = tuple(s.strip() for s in args.systems.split(",") if s.strip()) if args.systems else PRESETS
    from .systems import get_preset

    for s in systems:
        get_preset(s)  # unknown names fail here, before any work
    res = reproduce(systems, samples=args.samples, seed=args.seed, out=args.out, quick=args.quick, jobs=args.jobs,
                    force=args.force, baselines=not args.no_baselines,
                    progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)))
    if args.json:
        print(json.dumps({"report": str(res["report"]), "elapsed": res["elapsed"], "figures": res["figures"],
                          "rows": len(res["rows"])}))
    else:
        print(f"report: {res['report']} ({res['elapsed']:.0f} s)")
    return 0


def make_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="sdlcs", description="Chance-constrained trajectory optimization for SDLCS (Shirai et al., ACC 2023)")
    p.add_argument("--version", action="version", version=f"sdlcs {__version__}")
    p.add_argument("--log-level", default="WARNING", help="logging level (DEBUG, INFO, WARNING)")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    s = sub.add_parser("solve", help="plan a trajectory for a preset system")
    s.add_argument("system", help="a preset name (see 'sdlcs systems')")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--delta", type=float, help="joint violation budget Δ in (0, 0.5] (default: the preset's)")
    g.add_argument("--deterministic", action="store_true", help="solve the deterministic MIQP (Σ = 0, ψ = 0)")
    s.add_argument("--method", default="miqpcc", help="miqpcc (default), deterministic, erm, ccc-nlp")
    s.add_argument("--beta", type=float, help="ERM weight β (--method erm)")
    s.add_argument("--delta-z", dest="delta_z", type=float, help="risk Δ_z of [14] (--method ccc-nlp)")
    s.add_argument("--solver", help="scip (default), gurobi; ipopt for NLP methods")
    s.add_argument("--time-limit", type=float, help="seconds")
    s.add_argument("--mip-gap", type=float, default=1e-6, help="relative gap (default 1e-6)")
    s.add_argument("--threads", type=int, default=1)
    s.add_argument("--seed", type=int, default=0, help="the solver's random seed")
    s.add_argument("--eps", type=float, help="override the relaxation ε")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a preset choice, a system matrix or a task field (JSON value); repeatable")
    s.add_argument("--out", help="write the plan to PLAN.npz (+ PLAN.json)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--verbose", action="store_true", help="show the solver's log")
    s.set_defaults(func=cmd_solve)
    e = sub.add_parser("evaluate", help="Monte Carlo evaluation of a plan by exact LCP rollouts")
    e.add_argument("plan", help="a plan file written by 'sdlcs solve --out'")
    e.add_argument("--samples", type=int, default=1000)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--replay", choices=("exact", "eps-consistent"), default="exact")
    e.add_argument("--per-step-params", action="store_true", help="draw C, F, h at every step")
    e.add_argument("--confidence", type=float, default=0.95, help="level of the Clopper-Pearson interval")
    e.add_argument("--jobs", type=int, default=1, help="worker processes (results do not depend on it)")
    e.add_argument("--keep-trajectories", action="store_true", help="store every trajectory in --out")
    e.add_argument("--out", help="write the evaluation to EVAL.npz (+ EVAL.json)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=cmd_evaluate)
    r = sub.add_parser("reproduce", help="rebuild the paper's Tables I-III and Figs. 3-8")
    r.add_argument("--systems", help="comma-separated presets (default: all three)")
    r.add_argument("--samples", type=int, default=1000)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default="reproduce-out", help="output directory (default reproduce-out)")
    r.add_argument("--quick", action="store_true", help="the cartpole only, 200 samples")
    r.add_argument("--jobs", type=int, default=1, help="worker processes")
    r.add_argument("--force", action="store_true", help="recompute everything, ignoring the cache")
    r.add_argument("--no-baselines", action="store_true", help="skip ERM and [14]")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_reproduce)
    sy = sub.add_parser("systems", help="list the benchmark presets")
    sy.add_argument("--json", action="store_true")
    sy.set_defaults(func=cmd_systems)
    so = sub.add_parser("solvers", help="list the solver backends, what is installed, and the licence state")
    so.add_argument("--json", action="store_true")
    so.set_defaults(func=cmd_solvers)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sdlcs`` command."""
    parser = make_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error (already printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except SdlcsError as exc:
        msg = str(exc).replace("\n", " ")
        if getattr(args, "json", False):
            print(json.dumps({"status": "bad_input" if exc.exit_code == 2 else "error", "error": msg,
                              "error_type": type(exc).__name__}))
        print(f"sdlcs: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("sdlcs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
