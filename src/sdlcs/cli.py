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

from sdlcs.errors import NoPlanError, SdlcsError, TaskError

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
    """Build (preset, system, task) from a preset name or a system file and ``--set KEY=VALUE`` overrides.

    ``system_name`` is a preset name or the path of a system file (``*.toml``, see
    docs/files.md).  Keys may be preset choices (e.g. ``u_max``) or, for a file, its
    ``[parameters]``; fields of the system (``W``, ``std_F``...) or fields of the task
    (``x0``, ``N``...).  Values are JSON.
    """
    from sdlcs.model.system import SDLCS
    from sdlcs.presets import BUILDERS, get_preset
    from sdlcs.model.task import Task

    overrides: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise TaskError(f"--set {item!r}: write KEY=VALUE, e.g. --set u_max=4")
        k, v = item.split("=", 1)
        overrides[k.strip()] = _parse_value(v.strip())
    reg = BUILDERS
    key = system_name.replace("-", "_")
    fn = reg.get(key)
    choice_names = set(inspect.signature(fn).parameters) - {"delta"} if fn else set()
    if _is_file(system_name):
        from sdlcs.io.files import parameter_names

        choice_names = set(parameter_names(system_name))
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
        system = system.replace(**{k: _set_value(k, v) for k, v in sys_kw.items()})
    task_kw = {k: _set_value(k, v) for k, v in task_kw.items()}
    if delta is not None:
        task_kw["delta"] = delta
    if eps is not None:
        task_kw["eps"] = eps
    if task_kw:
        task = task.replace(**task_kw)
    return preset, system, task


_SET_NUMBERS = {"delta", "eps", "M", "comp_share"}
_SET_TEXT = {"psi_model", "name"}
_SET_NAMES = {"state_names", "input_names", "contact_names"}
_SET_NULLABLE = {"W", "V", "std_C", "std_F", "std_h", "Sigma0", "lambda_wc", "comp_share"} | _SET_NAMES


def _set_value(key: str, value: Any) -> Any:
    """Check the JSON value of ``--set key=value`` for a system or task field and convert lists to arrays."""
    from sdlcs.model.validate import as_array

    where = f"--set {key}: "
    shown = json.dumps(value)[:40]
    if key in ("constraints", "shared"):
        raise TaskError(f"{where}cannot be set on the command line; write it in a system file (docs/files.md)")
    if value is None:
        if key in _SET_NULLABLE:
            return None
        raise TaskError(f"{where}expected a value, got null")
    if key in _SET_TEXT:
        if not isinstance(value, str):
            raise TaskError(f"{where}expected a string, e.g. --set {key}='\"full\"', got {shown}")
        return value
    if key in _SET_NAMES:
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise TaskError(f"{where}expected a JSON list of names, got {shown}")
        return value
    if isinstance(value, (bool, str, dict)):
        raise TaskError(f"{where}expected a number or a JSON list of numbers, got {shown}")
    if key == "N":
        if not isinstance(value, int):
            raise TaskError(f"{where}expected an integer horizon, got {shown}")
        return value
    if key in _SET_NUMBERS and not isinstance(value, (int, float)):
        raise TaskError(f"{where}expected a number, got {shown}")
    arr = as_array(f"--set {key}", value) if isinstance(value, list) else np.asarray(float(value))
    if np.any(np.abs(np.nan_to_num(arr, nan=0.0, posinf=0.0, neginf=0.0)) > 1e100):
        raise TaskError(f"{where}entries larger than 1e100 in size are refused (check the units)")
    return arr if isinstance(value, list) else value


def _is_file(name: str) -> bool:
    from sdlcs.io.files import is_problem_file

    return is_problem_file(name)


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def cmd_solve(args: argparse.Namespace) -> int:
    from sdlcs.api import compile as compile_
    from sdlcs.api import solve_compiled
    from sdlcs.solvers.base import SolverSettings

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
    allocation, closure = getattr(args, "allocation", None), getattr(args, "closure", None)
    if getattr(args, "certify", False) and (allocation not in (None, "uniform") or closure is not None):
        raise TaskError("--allocation joint and --closure are not supported with --certify; drop one of them")
    if closure is not None and getattr(args, "propagation", "paper") != "mode-aware":
        raise TaskError("--closure is an option of --propagation mode-aware; add --propagation mode-aware or drop it")
    if allocation is not None:
        options["allocation"] = allocation
    if closure is not None:
        options["closure"] = closure
    if getattr(args, "propagation", "paper") == "mode-aware" and not getattr(args, "certify", False):
        return _solve_mode_aware(args, system, task, method, settings, options)
    compiled = compile_(system, task, method, **options)
    prob = compiled.problem
    out: dict[str, Any] = {"system": system.name, "method": method, "delta": task.delta,
                           "n_variables": int(getattr(prob, "n", 0)), "n_binaries": int(getattr(prob, "n_integer", 0))}
    try:
        plan = solve_compiled(compiled, args.solver, settings)
    except NoPlanError as exc:
        r = exc.result
        out.update(status="error", objective=None, bound=None, gap=None, nodes=0, solve_time=0.0)
        if r is not None:
            out.update(status=r.termination.value, objective=_num(r.objective), bound=_num(r.bound),
                       gap=_num(r.gap), nodes=r.nodes, solver=r.solver, solver_version=r.solver_version,
                       build_time=compiled.build_time + r.build_time, solve_time=r.solve_time)
        out["error"] = str(exc)
        _emit(args, out, ok=False)
        return 1
    out.update(status=plan.status, objective=_num(plan.objective), bound=_num(plan.bound), gap=_num(plan.gap),
               nodes=plan.nodes, solver=plan.solver, solver_version=plan.solver_version, build_time=plan.build_time,
               solve_time=plan.solve_time)
    cert = None
    if getattr(args, "certify", False):
        from sdlcs.control.certify import certify

        res = certify(system, task, method=method, samples=args.samples, tune_samples=args.tune_samples,
                      confidence=args.confidence, max_iter=args.max_iter, seed=args.seed, solver=args.solver,
                      settings=settings, initial=plan, jobs=args.jobs, rule=args.rule, propagation=args.propagation,
                      progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)),
                      **options)
        plan, cert = res.plan, res.certificate
        out.update(method=plan.method, objective=_num(plan.objective), bound=_num(plan.bound), gap=_num(plan.gap),
                   status=plan.status, nodes=plan.nodes, build_time=plan.build_time, solve_time=plan.solve_time,
                   certificate=cert.to_dict())
    if args.out:
        out["out"] = str(plan.save(args.out))
    _emit(args, out, ok=True)
    if cert is not None:
        if not args.json:
            print("\n".join(cert.lines()))
        return 0 if cert.certified else 1
    return 0


def _solve_mode_aware(args: argparse.Namespace, system: Any, task: Any, method: str, settings: Any,
                      options: dict[str, Any]) -> int:
    """``sdlcs solve --propagation mode-aware``: the fixed point of mode-aware margins and the binaries."""
    from sdlcs.control.modeaware import solve_mode_aware

    out: dict[str, Any] = {"system": system.name, "method": method, "delta": task.delta, "propagation": "mode-aware"}
    try:
        res = solve_mode_aware(system, task, method=method, solver=args.solver, settings=settings, **options)
    except NoPlanError as exc:
        r = exc.result
        out.update(status="error" if r is None else r.termination.value, objective=None, bound=None, gap=None,
                   nodes=0, solve_time=0.0, error=str(exc))
        _emit(args, out, ok=False)
        return 1
    plan = res.plan
    out.update(status=plan.status, objective=_num(plan.objective), bound=_num(plan.bound), gap=_num(plan.gap),
               nodes=plan.nodes, solver=plan.solver, solver_version=plan.solver_version,
               build_time=sum(it.build_time for it in res.iterations),
               solve_time=sum(it.solve_time for it in res.iterations), n_variables=int(plan.point.size)
               if plan.point is not None else 0, n_binaries=int(plan.z.size), mode_aware=res.to_dict())
    if args.out:
        out["out"] = str(plan.save(args.out))
    _emit(args, out, ok=True)
    if not args.json:
        print("\n".join(res.lines()))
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
    from sdlcs.presets import PRESETS, get_preset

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
    from sdlcs.solvers.base import BACKENDS, load_backend

    rows = []
    for name in BACKENDS:
        b = load_backend(name)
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
    from sdlcs.evaluation.montecarlo import evaluate
    from sdlcs.plan import Plan

    plan = Plan.load(args.plan)
    show = _progress_bar(sys.stderr.isatty() and not args.json)
    ev = evaluate(plan, args.samples, seed=args.seed, replay=args.replay, per_step_params=args.per_step_params,
                  confidence=args.confidence, jobs=args.jobs, scheduler=args.scheduler, progress=show,
                  keep_trajectories=args.keep_trajectories)
    out = {"system": plan.system.name, "method": plan.method, **ev.summary()}
    if args.out:
        out["out"] = str(ev.save(args.out))
    report = _spread(args, plan, ev) if (args.spread or args.spread_plot) else None
    if report is not None:
        out["spread"] = report.to_dict()
        if args.spread_plot:
            out["spread_plot"] = args.spread_plot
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
    if report is not None:
        print("\n".join(report.lines()))
        if args.spread_plot:
            print(f"  spread figure   {args.spread_plot}")
    return 0


def _spread(args: argparse.Namespace, plan: Any, ev: Any) -> Any:
    """Evaluate the other replay too (same samples and seed) and build the planned-against-measured report."""
    from sdlcs.evaluation.montecarlo import REPLAYS, evaluate
    from sdlcs.evaluation.spread import spread_report

    evs = [ev]
    for rep in REPLAYS:
        if rep != ev.replay:
            evs.append(evaluate(plan, args.samples, seed=args.seed, replay=rep, per_step_params=args.per_step_params,
                                confidence=args.confidence, jobs=args.jobs, scheduler=args.scheduler))
    report = spread_report(plan, sorted(evs, key=lambda e: REPLAYS.index(e.replay)))
    if args.spread_plot:
        _headless_matplotlib()
        from sdlcs.report.figures import plot_spread

        fig = plot_spread(report, title=f"{plan.system.name}: {plan.method}, Δ = {plan.task.delta:g}")
        fig.savefig(args.spread_plot, dpi=150)
        from sdlcs.report.figures import pyplot

        pyplot().close(fig)
    return report


def _headless_matplotlib() -> None:
    """Select matplotlib's file-only backend: the command writes figures and never shows them."""
    try:
        import matplotlib
    except ImportError:
        raise SdlcsError("figures need matplotlib: pip install 'sdlcs[plot]'") from None
    matplotlib.use("Agg")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from sdlcs.report.reproduce import reproduce
    from sdlcs.presets import PRESETS

    systems = tuple(s.strip() for s in args.systems.split(",") if s.strip()) if args.systems else PRESETS
    from sdlcs.presets import get_preset

    for s in systems:
        get_preset(s)  # unknown names fail here, before any work
    _headless_matplotlib()
    res = reproduce(systems, samples=args.samples, seed=args.seed, out=args.out, quick=args.quick, jobs=args.jobs,
                    force=args.force, baselines=not args.no_baselines,
                    progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)))
    if args.json:
        print(json.dumps({"report": str(res["report"]), "elapsed": res["elapsed"], "figures": res["figures"],
                          "rows": len(res["rows"])}))
    else:
        print(f"report: {res['report']} ({res['elapsed']:.0f} s)")
    return 0


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise TaskError(f"{what}: give comma-separated numbers, got {text!r}") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    from sdlcs.control.sweep import SweepPoint, sweep
    from sdlcs.presets import get_preset

    preset = get_preset(args.system)
    deltas = _floats(args.deltas, "--deltas") if args.deltas else list(preset.table_deltas)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    seeds = [int(v) for v in _floats(args.seeds, "--seeds")] if args.seeds else [args.seed]
    for d in deltas:
        preset.task.with_delta(d)  # validates Δ before any work
    points = [SweepPoint(args.system, m, d, (), args.samples, sd, args.replay)
              for m in methods for d in deltas for sd in seeds]
    rows = sweep(points, args.out, jobs=args.jobs, scheduler=args.scheduler,
                 progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)))
    if args.plot:
        _headless_matplotlib()
        from sdlcs.report.figures import plot_pareto, save_figure

        save_figure(plot_pareto(rows, title=f"{preset.name}: cost against measured violation ({args.replay} replay)"),
                    args.plot)
    if args.json:
        print(json.dumps({"out": str(args.out), "rows": len(rows), "plot": args.plot}))
    else:
        for r in rows:
            v = r.get("violation")
            print(f"{r['method']:<14} Δ={float(r['delta']):<7g} {r.get('status', ''):<10} "
                  f"objective={r.get('objective')}  violation={v}  {r.get('error') or ''}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a system file (or preset) and run the Lemma IV.1 precheck, without solving."""
    from sdlcs.formulations.common import precheck, prepare

    overrides = bool(args.set) or args.delta is not None or args.eps is not None
    if _is_file(args.file):
        from sdlcs.io.files import load

        problem = load(args.file)  # every error of the file surfaces here, before --set
        system, task = problem.system, problem.task
        if task is not None and overrides:
            _, system, task = build_problem(args.file, args.set or [], args.delta, args.eps)
    else:
        _, system, task = build_problem(args.file, args.set or [], args.delta, args.eps)
    out: dict[str, Any] = {"file": args.file, "ok": True,
                           "system": {"name": system.name, "nx": system.nx, "nu": system.nu, "nc": system.nc,
                                      "states": list(system.state_names), "inputs": list(system.input_names),
                                      "contacts": list(system.contact_names),
                                      "uncertain_draws": len(system.uncertain_entries()[0])}}
    notes: list[str] = []
    if task is not None:
        m = prepare(system, task, stochastic=not args.deterministic)
        bad = [nm for nm, v in (("covariances", m.Sigma_x), ("psi", m.psi), ("margins", m.tightening))
               if not np.all(np.isfinite(v))]
        if bad:
            from sdlcs.errors import ModelError

            raise ModelError(f"{args.file}: the propagation of eq. (13) overflows over N={task.N} steps "
                             f"({', '.join(bad)} are not finite); the system is far too unstable or the "
                             "uncertainty too large for this horizon")
        pre = precheck(system, task, m)
        total = task.total_risk(system)
        only_c = int((pre["contact_ok"] & ~pre["free_ok"]).sum())
        only_f = int((pre["free_ok"] & ~pre["contact_ok"]).sum())
        out["task"] = {"N": task.N, "delta": task.delta, "eps": task.eps, "M": task.M, "psi_model": task.psi_model,
                       "constraints": len(task.constraints), "inequalities": len(m.ineq), "total_risk": total,
                       "theta": m.theta}
        out["precheck"] = {"ok": True, "pairs": int(task.N * system.nc), "contact_only": only_c,
                           "no_contact_only": only_f, "stochastic": not args.deterministic}
        if total > 1 + 1e-9:
            notes.append(f"the individual risks add up to {total:.4g} Δ > Δ, so Boole's inequality no longer "
                         "guarantees the joint constraint (5c); lower some shares")
    else:
        notes.append("the file has no [task]; only the system was checked")
    out["notes"] = notes
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["system"]
    print(f"{args.file}: OK")
    print(f"  system    {s['name']}: nx={s['nx']} nu={s['nu']} nc={s['nc']}, {s['uncertain_draws']} uncertain "
          "parameter draw(s)")
    print(f"  states    {', '.join(s['states'])}")
    print(f"  inputs    {', '.join(s['inputs'])}")
    print(f"  contacts  {', '.join(s['contacts'])}")
    if task is not None:
        t, p = out["task"], out["precheck"]
        print(f"  task      N={t['N']}, Δ={t['delta']:g}, ε={t['eps']:g}, M={t['M']:g}, ψ model {t['psi_model']}; "
              f"{t['constraints']} chance constraint(s) = {t['inequalities']} one-sided inequalities; "
              f"risks add up to {t['total_risk']:.4g} Δ")
        print(f"  precheck  Lemma IV.1: all {p['pairs']} complementarity pairs (k, i) can meet a mode "
              f"({p['contact_only']} only in contact, {p['no_contact_only']} only without)")
    for n in notes:
        print(f"  note      {n}")
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    """Print (or write) the JSON Schema of system files."""
    from sdlcs.io.files import json_schema

    text = json.dumps(json_schema(), indent=2, ensure_ascii=False)
    if args.out:
        from pathlib import Path

        try:
            Path(args.out).write_text(text + "\n", encoding="utf-8")
        except OSError as exc:
            raise TaskError(f"--out {args.out!r}: cannot write: {exc.strerror or exc}") from None
        print(f"wrote {args.out}", file=sys.stderr)
    else:
        try:
            print(text)
            sys.stdout.flush()
        except BrokenPipeError:  # e.g. 'sdlcs schema | head'
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw a plan (and its evaluation) into one figure file."""
    from pathlib import Path

    from sdlcs.evaluation.montecarlo import Evaluation
    from sdlcs.plan import Plan

    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise TaskError(f"--out {args.out!r}: give a .png, .pdf or .svg file")
    plan = Plan.load(args.plan)
    ev = Evaluation.load(args.eval) if args.eval else None
    _headless_matplotlib()
    import matplotlib.pyplot as plt

    from sdlcs.report.plotting import plot

    fig = plot(plan, ev, states=args.state or None, dt=args.dt)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=150)
    except OSError as exc:
        raise TaskError(f"--out {args.out!r}: cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    if args.json:
        print(json.dumps({"out": str(out)}))
    else:
        print(f"wrote {out}")
    return 0


def cmd_closed_loop(args: argparse.Namespace) -> int:
    from sdlcs.control.closedloop import closed_loop

    _, system, task = build_problem(args.system, args.set or [], args.delta, None)
    show = _progress_bar(sys.stderr.isatty() and not args.json)
    res = closed_loop(system, task, samples=args.samples, seed=args.seed, method=args.method, budget=args.budget,
                      jobs=args.jobs, progress=show)
    out = {k: v for k, v in res.summary().items()}
    if args.json:
        print(json.dumps(out, default=float))
        return 0
    tm = res.timing()
    print(f"{res.system}: closed-loop re-planning ({res.method}, budget rule {res.budget}), Δ = {res.delta:g}, "
          f"{res.samples} samples, exact LCP, seed {res.seed}")
    print(f"  violation   {res.rate:.4g} ({res.violations}/{res.samples}), {res.confidence:.0%} CI "
          f"[{res.ci_low:.4g}, {res.ci_high:.4g}]")
    print(f"  cost        {res.cost_mean:.6g} ± {res.cost_std:.3g} (open-loop plan {res.open_loop_objective:.6g})")
    if tm.get("replans"):
        print(f"  re-plan     median {1e3 * tm['median']:.1f} ms, p90 {1e3 * tm['p90']:.1f} ms, max {tm['max']:.2f} s; "
              f"QP median {1e3 * tm['qp_median']:.1f} ms; fallback {tm['fallback_count']}/{tm['replans']} "
              f"({100 * tm['fallback_fraction']:.1f} %), no plan {res.no_plan}")
        print(f"  paths       {res.info['paths']}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    from sdlcs._version import __version__

    p = _Parser(prog="sdlcs", description="Chance-constrained trajectory optimization for SDLCS (Shirai et al., ACC 2023)")
    p.add_argument("--version", action="version", version=f"sdlcs {__version__}")
    p.add_argument("--log-level", default="WARNING", help="logging level (DEBUG, INFO, WARNING)")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    s = sub.add_parser("solve", help="plan a trajectory for a preset or a system file")
    s.add_argument("system", help="a preset name (see 'sdlcs systems') or a system file FILE.toml (docs/files.md)")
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
                   help="override a preset choice or file parameter, a system matrix or a task field (JSON value); "
                        "repeatable")
    s.add_argument("--out", help="write the plan to PLAN.npz (+ PLAN.json)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--verbose", action="store_true", help="show the solver's log")
    s.add_argument("--certify", action="store_true",
                   help="measure the plan by the exact replay, tighten until the violation bound meets Δ, and "
                        "certify it on fresh samples (docs/beyond.md)")
    s.add_argument("--samples", type=int, default=100_000, help="fresh samples of the certificate (default 100000)")
    s.add_argument("--tune-samples", dest="tune_samples", type=int, default=10_000,
                   help="samples per tuning evaluation of --certify (default 10000)")
    s.add_argument("--confidence", type=float, default=0.95, help="confidence of the certificate's upper bound")
    s.add_argument("--max-iter", dest="max_iter", type=int, default=12, help="solves --certify may make (default 12)")
    s.add_argument("--jobs", type=int, default=1, help="worker processes for the --certify evaluations")
    s.add_argument("--propagation", choices=("paper", "mode-aware"), default="paper",
                   help="paper: eq. (13) at λ_wc (default); mode-aware: margins from the plan's own modes, iterated "
                        "to a fixed point (docs/modeaware.md)")
    s.add_argument("--allocation", choices=("uniform", "joint"),
                   help="how the state rows share the budget: uniform, the task's shares (default), or joint, each "
                        "row's risk a decision of the MIQP (docs/modeaware.md)")
    s.add_argument("--closure", choices=("linear", "eps-consistent", "exact"),
                   help="with --propagation mode-aware: linear holds every contact in its planned mode (default); "
                        "exact or eps-consistent models the one-sided response of isolated contacts as that replay "
                        "sees it (docs/modeaware.md)")
    s.add_argument("--rule", choices=("rows", "margin", "delta"), default="rows",
                   help="the --certify tightening: scale the failing rows' margins (default), every margin, or Δ")
    s.set_defaults(func=cmd_solve)
    e = sub.add_parser("evaluate", help="Monte Carlo evaluation of a plan by exact LCP rollouts")
    e.add_argument("plan", help="a plan file written by 'sdlcs solve --out'")
    e.add_argument("--samples", type=int, default=1000)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--replay", choices=("exact", "eps-consistent"), default="exact")
    e.add_argument("--per-step-params", action="store_true", help="draw C, F, h at every step")
    e.add_argument("--confidence", type=float, default=0.95, help="level of the Clopper-Pearson interval")
    e.add_argument("--jobs", type=int, default=1, help="worker processes (results do not depend on it)")
    e.add_argument("--scheduler", help="address of a Dask scheduler, e.g. tcp://host:8786 (results do not depend on it)")
    e.add_argument("--keep-trajectories", action="store_true", help="store every trajectory in --out")
    e.add_argument("--out", help="write the evaluation to EVAL.npz (+ EVAL.json)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--spread", action="store_true",
                   help="also evaluate the other replay and report the planned against the measured std per state "
                        "and step (docs/modeaware.md)")
    e.add_argument("--spread-plot", dest="spread_plot", metavar="FIG",
                   help="draw the planned against the measured std into FIG (.png, .pdf, .svg); implies --spread")
    e.set_defaults(func=cmd_evaluate)
    r = sub.add_parser("reproduce", help="rebuild the paper's Tables I-III and Figs. 3-8")
    r.add_argument("--systems", help="comma-separated presets or system files (default: the three presets)")
    r.add_argument("--samples", type=int, default=1000)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default="reproduce-out", help="output directory (default reproduce-out)")
    r.add_argument("--quick", action="store_true", help="the cartpole only, 200 samples")
    r.add_argument("--jobs", type=int, default=1, help="worker processes")
    r.add_argument("--force", action="store_true", help="recompute everything, ignoring the cache")
    r.add_argument("--no-baselines", action="store_true", help="skip ERM and [14]")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_reproduce)
    w = sub.add_parser("sweep", help="solve and evaluate a grid of Δ × methods (× seeds), resumably")
    w.add_argument("system")
    w.add_argument("--deltas", help="comma-separated Δ values (default: the preset's table)")
    w.add_argument("--methods", default="miqpcc", help="comma-separated methods or variants (default miqpcc)")
    w.add_argument("--seeds", help="comma-separated base seeds (default: --seed)")
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--samples", type=int, default=1000)
    w.add_argument("--replay", choices=("exact", "eps-consistent"), default="exact")
    w.add_argument("--out", default="sweep.parquet", help="the results table (.parquet, or .csv)")
    w.add_argument("--jobs", type=int, default=1)
    w.add_argument("--scheduler", help="address of a Dask scheduler")
    w.add_argument("--plot", help="write a cost-against-violation figure (PNG/PDF)")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_sweep)
    cl = sub.add_parser("closed-loop", help="simulate shrinking-horizon re-planning against the exact LCP with noise")
    cl.add_argument("system", help="a preset name")
    cl.add_argument("--delta", type=float, help="joint violation budget Δ (default: the preset's)")
    cl.add_argument("--samples", type=int, default=200, help="closed-loop episodes (default 200)")
    cl.add_argument("--seed", type=int, default=0)
    cl.add_argument("--method", default="miqpcc", help="re-planning formulation: miqpcc (default), miqpcc-consistent")
    cl.add_argument("--budget", choices=("allocated", "full"), default="allocated",
                    help="remaining-budget rule (docs/beyond.md)")
    cl.add_argument("--set", action="append", metavar="KEY=VALUE", help="as for 'sdlcs solve'")
    cl.add_argument("--jobs", type=int, default=1, help="worker processes (results do not depend on it)")
    cl.add_argument("--json", action="store_true")
    cl.set_defaults(func=cmd_closed_loop)
    sy = sub.add_parser("systems", help="list the benchmark presets")
    sy.add_argument("--json", action="store_true")
    sy.set_defaults(func=cmd_systems)
    so = sub.add_parser("solvers", help="list the solver backends, what is installed, and the licence state")
    so.add_argument("--json", action="store_true")
    so.set_defaults(func=cmd_solvers)
    c = sub.add_parser("check", help="validate a system file and run the Lemma IV.1 precheck, without solving")
    c.add_argument("file", help="a system file FILE.toml (or a preset name)")
    c.add_argument("--delta", type=float, help="override Δ")
    c.add_argument("--eps", type=float, help="override ε")
    c.add_argument("--deterministic", action="store_true", help="check the deterministic problem (ψ = 0)")
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="as for 'sdlcs solve'; repeatable")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=cmd_check)
    sc = sub.add_parser("schema", help="print the JSON Schema of system files (for editors)")
    sc.add_argument("--out", help="write it to this file instead")
    sc.set_defaults(func=cmd_schema)
    pl = sub.add_parser("plot", help="draw a plan (and its evaluation) into a figure")
    pl.add_argument("plan", help="a plan file written by 'sdlcs solve --out'")
    pl.add_argument("--eval", help="an evaluation written by 'sdlcs evaluate --out' (with --keep-trajectories "
                                   "for sample lines)")
    pl.add_argument("--out", required=True, help="the figure: FIG.png, .pdf or .svg")
    pl.add_argument("--state", action="append", help="a state to show, by name or x1, x2, ...; repeatable")
    pl.add_argument("--dt", type=float, help="time step (s) for the time axis (default: steps k)")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=cmd_plot)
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
