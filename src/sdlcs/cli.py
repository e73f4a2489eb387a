"""The ``sdlcs`` command line.

Exit codes: 0 a plan (optimal, or feasible with its gap stated); 1 no plan (infeasible,
time limit without incumbent, solver or licence failure); 2 bad input; 130 interrupted
(Ctrl-C).  An error is one line on stderr (and one JSON object on stdout with ``--json``).

Every command checks all of its arguments, and that its outputs may and can be written,
before any work (:mod:`sdlcs.io.outputs`: an existing file is replaced only with
``--force``, an input never).  This module imports only the standard library at the top,
so that the arguments are parsed, and Ctrl-C is handled, before numpy and the solvers load.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import inspect
import json
import logging
import math
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any, Callable, Sequence

from sdlcs.errors import NoPlanError, OutputError, SdlcsError, TaskError

__all__ = ["main"]

log = logging.getLogger("sdlcs.cli")


class UsageError(Exception):
    """A command line that argparse refused (exit code 2); the message is one line."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit with code 2 (through :func:`main`)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: error: {message} (see '{self.prog} --help')")


# --- argument types: every value is checked while parsing, before any work ------------------

#: The most samples one command may ask for (a plan's Monte Carlo, --certify, a sweep point).
MAX_SAMPLES = 10**10


def _int_arg(lo: int, hi: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text.strip().replace("_", ""))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            rng = f"at least {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"must be {rng}, got {v}")
        return v
    parse.__name__ = what
    return parse


def _seed_arg(text: str) -> int:
    from sdlcs.model.validate import SEED_MAX

    return _int_arg(0, SEED_MAX, "an integer seed")(text)


def _float_arg(lo: float, hi: float, lo_open: bool = True, hi_open: bool = False,
               hint: str = "") -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        if not ok:
            rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
            raise argparse.ArgumentTypeError(f"must be a finite number in {rng}, got {text}{hint}")
        return v
    parse.__name__ = "a number"
    return parse


_COUNT = _int_arg(1, MAX_SAMPLES, "a positive integer")
_JOBS = _int_arg(1, 1024, "a positive integer")


def _time_limit_arg(text: str) -> float:
    from sdlcs.solvers.base import MAX_TIME_LIMIT

    return _float_arg(0.0, MAX_TIME_LIMIT, hint="; leave --time-limit out for no limit")(text)


def _threads_arg(text: str) -> int:
    from sdlcs.solvers.base import MAX_THREADS

    return _int_arg(1, MAX_THREADS, "an integer")(text)


_CONFIDENCE = _float_arg(0.0, 1.0, hi_open=True)
_GAP = _float_arg(0.0, 1.0, lo_open=False, hi_open=True)
_POSITIVE = _float_arg(0.0, 1e100)


_FLOAT_WORDS = {"inf", "+inf", "-inf", "infinity", "+infinity", "-infinity", "nan"}


def _parse_value(text: str) -> Any:
    """The value of ``--set KEY=VALUE``: JSON, or ``inf``/``-inf``/``nan`` as numbers, else the text itself."""
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        if text.strip().lower() in _FLOAT_WORDS:
            return float(text)
        return text


def build_problem(system_name: str, sets: Sequence[str], delta: float | None, eps: float | None):
    """Build (preset, system, task) from a preset name or a system file and ``--set KEY=VALUE`` overrides.

    ``system_name`` is a preset name or the path of a system file (``*.toml``, see
    docs/files.md).  Keys may be preset choices (e.g. ``u_max``) or, for a file, its
    ``[parameters]`` and the horizon ``N`` (the file is read again with it, so that its
    ``steps`` follow); fields of the system (``W``, ``std_F``...) or fields of the task
    (``x0``, ``delta``, ``eps``...).  Values are JSON (``inf`` and ``nan`` are numbers too).
    A system or task field is checked against the system before it is used, with the
    conversions of system files (a number is c·I for ``Q, R, W, V, Sigma0``, every entry
    otherwise), so a message names the ``--set`` key and the entry by the system's names.
    """
    from sdlcs.model.system import SDLCS
    from sdlcs.presets import BUILDERS, get_preset
    from sdlcs.model.task import Task

    overrides: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise TaskError(f"--set {item!r}: write KEY=VALUE, e.g. --set u_max=4")
        k, v = item.split("=", 1)
        k, val = k.strip(), _parse_value(v.strip())
        if k in overrides and json.dumps(overrides[k]) != json.dumps(val):
            raise TaskError(f"--set {k}: given twice, as {v.strip()[:40]} and before as "
                            f"{json.dumps(overrides[k])[:40]}; give it once")
        overrides[k] = val
    for k, flag_value in (("delta", delta), ("eps", eps)):
        if flag_value is not None and k in overrides:
            raise TaskError(f"--set {k} and --{k} both set {k}; give it once")
    reg = BUILDERS
    key = system_name.replace("-", "_")
    fn = reg.get(key)
    choice_names = set(inspect.signature(fn).parameters) - {"delta"} if fn else set()
    is_file = _is_file(system_name)
    if is_file:
        from sdlcs.io.files import parameter_names

        choice_names = set(parameter_names(system_name)) | {"N"}  # N: the file is read again with that horizon
    sys_fields = {f.name for f in fields(SDLCS)}
    task_fields = {f.name for f in fields(Task)}
    pre_kw = {k: v for k, v in overrides.items() if k in choice_names}
    unknown = sorted(set(overrides) - set(pre_kw) - sys_fields - task_fields)
    if unknown:
        k = unknown[0]
        known = sorted(choice_names | sys_fields | task_fields)
        close = difflib.get_close_matches(k, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(known)}"
        raise TaskError(f"--set {k}: unknown key{hint}")
    if is_file and "N" in pre_kw:
        pre_kw["N"] = _set_value("N", pre_kw["N"], None)
    preset = get_preset(system_name, **pre_kw)
    system, task = preset.system, preset.task
    sys_kw = {k: v for k, v in overrides.items() if k not in pre_kw and k in sys_fields}
    task_kw = {k: v for k, v in overrides.items() if k not in pre_kw and k not in sys_kw and k in task_fields}
    if sys_kw:
        system = system.replace(**{k: _set_value(k, v, system) for k, v in sys_kw.items()})
    task_kw = {k: _set_value(k, v, system) for k, v in task_kw.items()}
    if delta is not None:
        task_kw["delta"] = delta
    if eps is not None:
        task_kw["eps"] = eps
    if task_kw:
        task = task.replace(**task_kw)
    return preset, system, task


_SET_NUMBERS = {"delta", "eps", "M", "comp_share"}
_SET_TEXT = {"psi_model", "name"}
_SET_NAMES = {"state_names": "state", "input_names": "input", "contact_names": "contact"}
_SET_NULLABLE = {"W", "V", "std_C", "std_F", "std_h", "Sigma0", "lambda_wc", "comp_share"}


def _numbers_only(value: Any) -> bool:
    """Whether a JSON value is a number or (nested) lists of numbers only (no true/false, strings, null)."""
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _set_axes(system: Any) -> dict[str, Any]:
    """The rows and columns of every array field of a system and a task, by the system's names."""
    from sdlcs.model.validate import Axis

    X, U, L = (Axis("state", system.state_names), Axis("input", system.input_names),
               Axis("contact", system.contact_names))
    return {"A": (X, X), "B": (X, U), "C": (X, L), "D": (L, X), "E": (L, U), "F": (L, L), "W": (X, X), "V": (L, L),
            "std_C": (X, L), "std_F": (L, L), "Q": (X, X), "R": (U, U), "Sigma0": (X, X), "g": (X,), "h": (L,),
            "std_h": (L,), "x0": (X,), "lambda_u": (L,), "lambda_wc": (L,), "u_min": (U,), "u_max": (U,)}


def _set_value(key: str, value: Any, system: Any) -> Any:
    """Check the JSON value of ``--set key=value`` for a field of ``system`` or of its task; return it converted.

    Arrays get the shape of the field in ``system`` (named rows and columns in messages), a
    number is c·I for covariances and weights and every entry otherwise, entries must be
    finite (±inf only in ``u_min``, ``u_max``) and at most 1e100 in size, covariances and
    ``Q`` PSD, ``R`` positive definite, stds non-negative.
    """
    import numpy as np

    from sdlcs.errors import ModelError, ShapeError
    from sdlcs.io.files.arrays import MAX_MAGNITUDE
    from sdlcs.model.validate import as_array, as_matrix, as_vector, check_finite, check_nonneg, check_pd, check_psd

    where = "--set "
    shown = json.dumps(value)[:40]
    if key in ("constraints", "shared", "shared_signs"):
        raise TaskError(f"{where}{key}: cannot be set on the command line; write it in a system file (docs/files.md)")
    if value is None:
        if key in _SET_NULLABLE:
            return None
        raise TaskError(f"{where}{key}: expected a value, got null")
    if key in _SET_TEXT:
        if not isinstance(value, str):
            raise TaskError(f"{where}{key}: expected a string, e.g. --set {key}='\"full\"', got {shown}")
        return value
    if key in _SET_NAMES:
        n = len(getattr(system, key))
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise TaskError(f"{where}{key}: expected a JSON list of {n} names, got {shown}")
        if len(value) != n:
            raise TaskError(f"{where}{key}: expected {n} names (one per {_SET_NAMES[key]}), got {len(value)}")
        return value
    if key == "N":
        if isinstance(value, bool) or not isinstance(value, int):
            raise TaskError(f"{where}N: expected an integer horizon, got {shown}")
        if value < 1:
            raise TaskError(f"{where}N: the horizon N must be at least 1, got {value}; an empty horizon has nothing "
                            "to plan")
        return value
    if isinstance(value, (bool, str, dict)) or not _numbers_only(value):
        raise TaskError(f"{where}{key}: expected a number or a JSON list of numbers, got {shown}")
    if key in _SET_NUMBERS:
        if not isinstance(value, (int, float)):
            raise TaskError(f"{where}{key}: expected a number, got {shown}")
        check_finite(key, np.asarray(float(value)), where=where, error=TaskError, max_abs=MAX_MAGNITUDE)
        return float(value)
    arr = as_array(key, value, where=where)
    axes = _set_axes(system)[key]
    task_field = key in ("Q", "R", "Sigma0", "x0", "lambda_u", "lambda_wc", "u_min", "u_max")
    error = TaskError if task_field else ShapeError
    if len(axes) == 1:
        bounds = key in ("u_min", "u_max")
        if key in ("lambda_u", "lambda_wc", "u_min", "u_max") and arr.ndim == 0:
            check_finite(key, arr, where=where, error=error, allow_inf=bounds, max_abs=MAX_MAGNITUDE)
            return float(arr)
        out = as_vector(key, arr, len(axes[0]), where=where, error=error, axes=axes, allow_inf=bounds,
                        max_abs=MAX_MAGNITUDE)
    else:
        ident = key in ("Q", "R", "W", "V", "Sigma0")
        out = as_matrix(key, arr, (len(axes[0]), len(axes[1])), where=where, error=error, axes=axes,
                        scalar="identity" if ident else "fill", max_abs=MAX_MAGNITUDE)
        entry_error = TaskError if task_field else ModelError
        if key == "R":
            out = check_pd(key, out, where=where, error=entry_error, axes=axes)
        elif ident:
            out = check_psd(key, out, where=where, error=entry_error, axes=axes)
    if key.startswith("std_"):
        check_nonneg(key, out, where=where, error=ModelError, axes=axes)
    return out


def _is_file(name: str) -> bool:
    from sdlcs.io.files import is_problem_file

    return is_problem_file(name)


def _npz_outputs(out: str, force: bool, inputs: Sequence[str | Path] = ()) -> None:
    """Check, before any work, that ``--out`` (a ``.npz`` and its ``.json``) may and can be written."""
    from sdlcs.io.npz import npz_paths
    from sdlcs.io.outputs import check_outputs

    if not str(out).strip():
        raise OutputError("--out: give a file name, e.g. --out plan.npz")
    check_outputs(npz_paths(out), force=force, inputs=inputs)


def _input_files(path: str | None) -> list[str | Path]:
    """A plan or evaluation file and the ``.json`` beside it (what a command must not overwrite)."""
    if not path:
        return []
    from sdlcs.io.npz import npz_paths

    return [path, *npz_paths(path)]


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def cmd_solve(args: argparse.Namespace) -> int:
    from sdlcs.api import compile as compile_
    from sdlcs.api import solve_compiled
    from sdlcs.solvers.base import SolverSettings

    method = "deterministic" if args.deterministic else args.method
    if args.deterministic and args.method not in ("miqpcc", "deterministic"):
        raise TaskError("--deterministic cannot be combined with --method " + args.method)
    if args.out is not None:
        _npz_outputs(args.out, args.force, inputs=[args.system] if _is_file(args.system) else [])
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
        if r is not None and r.termination.value == "infeasible" and method in ("miqpcc", "deterministic"):
            out["elastic"] = _elastic_explanation(system, task, method, args.solver, settings)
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
        plan = _with_drake_model(plan, args.system, args.set or [])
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


def _elastic_explanation(system: Any, task: Any, method: str, solver: str | None, settings: Any) -> dict[str, Any]:
    """The elastic problem's account of an infeasible task (what must be relaxed, where, by how much)."""
    from sdlcs.api import explain_infeasible

    try:
        ex = explain_infeasible(system, task, method=method, solver=solver, settings=settings)
    except SdlcsError as exc:
        return {"status": "no plan", "error": str(exc).replace("\n", " ")}
    return {"status": ex["status"], "slack_total": ex["slack_total"], "objective": ex["objective"],
            "relaxations": [{"name": r.name, "constraint": r.constraint, "step": r.step, "sense": r.sense,
                             "bound": r.bound, "tightened": r.tightened, "slack": r.slack}
                            for r in ex["relaxations"]],
            "lines": [r.line() for r in ex["relaxations"]]}


def _num(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _emit(args: argparse.Namespace, out: dict[str, Any], ok: bool) -> None:
    if args.json:
        print(json.dumps(out))
        return
    if not ok:
        print(f"no plan: {out['error']}", file=sys.stderr)
        print(f"  status {out['status']}, bound {_fmt(out['bound'])}, solve time {out['solve_time']:.3f} s", file=sys.stderr)
        el = out.get("elastic")
        if el and el.get("lines"):
            print(f"  elastic problem (L1 slacks on the state chance constraints): the least violation needs "
                  f"{len(el['lines'])} row(s) relaxed, total {el['slack_total']:.4g}:", file=sys.stderr)
            for line in el["lines"][:12]:
                print(f"    {line}", file=sys.stderr)
            if len(el["lines"]) > 12:
                print(f"    ... and {len(el['lines']) - 12} more (--json lists all)", file=sys.stderr)
        elif el and el.get("lines") == []:
            print("  elastic problem: a plan exists with every state row met (the solver's verdict was numerical; "
                  "retry with --mip-gap or another --solver)", file=sys.stderr)
        elif el:
            print(f"  elastic problem: no plan either ({el.get('error', el.get('status'))}): the complementarity "
                  "rows or the input box cannot be met", file=sys.stderr)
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


def _with_drake_model(plan: Any, system_name: str, sets: Sequence[str]) -> Any:
    """The plan with the Drake model of its system file in ``info["drake"]`` (for ``evaluate --simulator drake``)."""
    if not _is_file(system_name):
        return plan
    from dataclasses import replace

    drake = _file_drake_model(system_name, sets)
    return plan if drake is None else replace(plan, info={**plan.info, "drake": drake.to_dict()})


def _file_drake_model(system_name: str, sets: Sequence[str]) -> Any:
    """The Drake model of a system file's ``[system.drake]`` table with its ``--set`` parameters (None: no table)."""
    from sdlcs.io.files import load, parameter_names

    names = set(parameter_names(system_name))
    params = {}
    for item in sets:
        k, _, v = item.partition("=")
        if k.strip() in names:
            params[k.strip()] = _parse_value(v.strip())
    return load(system_name, **params).drake  # the Drake build is cached: no second linearization


def _drake_model_for(plan: Any, system_file: str | None) -> Any:
    """The Drake model to replay ``plan`` in: that of ``--system FILE``, else the one the plan file records."""
    if system_file:
        from sdlcs.io.files import load

        model = load(system_file).drake
        if model is None:
            raise TaskError(f"--system {system_file}: the file has no [system.drake] table, so there is no Drake model "
                            "to simulate (docs/drake.md)")
        return model
    rec = plan.info.get("drake")
    if rec is None:
        raise TaskError("--simulator drake: the plan records no Drake model (it was not solved from a system file with "
                        "a [system.drake] table); give the file with --system FILE.toml")
    from sdlcs.drake.spec import DrakeModel

    return DrakeModel.from_dict(rec)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from sdlcs.evaluation.montecarlo import evaluate
    from sdlcs.plan import Plan

    if args.out is not None:
        _npz_outputs(args.out, args.force, inputs=_input_files(args.plan))
    plan = Plan.load(args.plan)
    show = _progress_bar(sys.stderr.isatty() and not args.json)
    if args.simulator == "drake":
        if args.replay != "exact" or args.per_step_params or args.scheduler:
            raise TaskError("--simulator drake replays the physics as it is: --replay eps-consistent, "
                            "--per-step-params and --scheduler are options of the LCP simulator")
        from sdlcs.drake.simulate import evaluate_drake

        model = _drake_model_for(plan, args.system)
        ev = evaluate_drake(plan, model, args.samples, seed=args.seed, confidence=args.confidence, jobs=args.jobs,
                            substeps=args.substeps, keep_trajectories=args.keep_trajectories, progress=show)
    else:
        if args.system or args.substeps is not None:
            raise TaskError("--system and --substeps are options of --simulator drake")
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
    import numpy as np

    worst = np.argsort(ev.first_failure)[::-1][:3]
    for l in worst:
        if ev.first_failure[l] > 0:
            print(f"  first failure   {ev.inequality_names[l]}: {ev.first_failure[l]:.4g}")
    if ev.replay == "drake":
        print(f"  Drake           {ev.lcp_unsolved} failed simulations (counted as violations)")
    else:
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

    systems = tuple(s.strip() for s in args.systems.split(",") if s.strip()) if args.systems is not None else PRESETS
    if not systems:
        raise TaskError("--systems: give at least one preset or system file, e.g. --systems cartpole")
    from sdlcs.presets import get_preset

    for s in systems:
        get_preset(s)  # unknown names fail here, before any work
    _headless_matplotlib()  # reproduce() checks every argument and the --out folder before any work
    res = reproduce(systems, samples=args.samples, seed=args.seed, out=args.out, quick=args.quick, jobs=args.jobs,
                    force=args.force, baselines=not args.no_baselines,
                    progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)))
    if args.json:
        print(json.dumps({"report": str(res["report"]), "elapsed": res["elapsed"], "figures": res["figures"],
                          "rows": len(res["rows"])}))
    else:
        print(f"report: {res['report']} ({res['elapsed']:.0f} s)")
    return 0


def _items(text: str, what: str, example: str) -> list[str]:
    """The comma-separated items of an option; an empty list or an empty item is an error, not the default."""
    items = [v.strip() for v in text.split(",")]
    if not any(items):
        raise TaskError(f"{what}: is empty; give a comma-separated list, e.g. {what} {example} (or leave the option "
                        "out for the default)")
    if not all(items):
        raise TaskError(f"{what}: {text!r} has an empty item; give a comma-separated list, e.g. {what} {example}")
    return items


def _floats(text: str, what: str) -> list[float]:
    """The comma-separated numbers of an option (see :func:`_items`)."""
    items = _items(text, what, "0.1,0.2")
    try:
        return [float(v) for v in items]
    except ValueError:
        raise TaskError(f"{what}: give comma-separated numbers, got {text!r}") from None


def _seeds(text: str) -> list[int]:
    """``--seeds 0,1,2``: integers in [0, SEED_MAX], at least one."""
    out = []
    for v in text.split(","):
        if v.strip():
            try:
                out.append(_seed_arg(v))
            except argparse.ArgumentTypeError as exc:
                raise TaskError(f"--seeds {v.strip()!r}: {exc}") from None
    if not out:
        raise TaskError(f"--seeds: give comma-separated integers, e.g. --seeds 0,1,2, got {text!r}")
    return out


def cmd_sweep(args: argparse.Namespace) -> int:
    from sdlcs.control.sweep import SweepPoint, sweep
    from sdlcs.presets import get_preset

    from sdlcs.control.sweep import check_table, table_path
    from sdlcs.io.outputs import check_outputs

    preset = get_preset(args.system)
    deltas = _floats(args.deltas, "--deltas") if args.deltas is not None else list(preset.table_deltas)
    methods = _items(args.methods, "--methods", "miqpcc,deterministic")
    seeds = _seeds(args.seeds) if args.seeds is not None else [args.seed]
    for d in deltas:
        preset.task.with_delta(d)  # validates Δ before any work
    out = table_path(args.out)
    inputs = [args.system] if _is_file(args.system) else []
    check_table(out, force=args.force, inputs=inputs)
    plots: list[Path] = []
    if args.plot:
        if not args.plot.strip():
            raise OutputError("--plot: give a file name, e.g. --plot pareto.png")
        plots = [Path(args.plot).with_suffix(x) for x in (".png", ".pdf")]
        check_outputs(plots, force=args.force, inputs=[out, *inputs], what="--plot")
    points = [SweepPoint(args.system, m, d, (), args.samples, sd, args.replay)
              for m in methods for d in deltas for sd in seeds]
    rows = sweep(points, out, jobs=args.jobs, scheduler=args.scheduler, force=args.force,
                 progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)))
    if args.plot:
        _headless_matplotlib()
        from sdlcs.report.figures import plot_pareto, save_figure

        save_figure(plot_pareto(rows, title=f"{preset.name}: cost against measured violation ({args.replay} replay)"),
                    args.plot)
    if args.json:
        print(json.dumps({"out": str(out), "rows": len(rows), "plot": [str(p) for p in plots] or None}))
    else:
        for r in rows:
            v = r.get("violation")
            print(f"{r['method']:<14} Δ={float(r['delta']):<7g} {r.get('status', ''):<10} "
                  f"objective={r.get('objective')}  violation={v}  {r.get('error') or ''}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """Validate a system file (or preset) and run the Lemma IV.1 precheck, without solving."""
    import numpy as np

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
    if _is_file(args.file) and problem.drake is not None:
        from sdlcs.io.files.drake import drake_build

        for label, rel in drake_build(problem.drake).dropped.items():
            notes.append(f"parameter {label} also moves {', '.join(rel)} (by up to {max(rel.values()):.2g} of their "
                         "largest entry per std), which eq. (3) holds deterministic: the LCP Monte Carlo leaves that "
                         "out, the Drake replay has it")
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

    if args.out is not None:
        from sdlcs.io.outputs import atomic_write_text, check_outputs

        if not args.out.strip():
            raise OutputError("--out: give a file name, e.g. --out sdlcs-schema.json")
        check_outputs([args.out], force=args.force)
    text = json.dumps(json_schema(), indent=2, ensure_ascii=False)
    if args.out is not None:
        try:
            atomic_write_text(args.out, text + "\n")
        except OSError as exc:
            raise OutputError(f"--out {args.out!r}: cannot write: {exc.strerror or exc}") from None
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
    from sdlcs.evaluation.montecarlo import Evaluation
    from sdlcs.io.outputs import atomic_open, check_outputs
    from sdlcs.plan import Plan

    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise TaskError(f"--out {args.out!r}: give a .png, .pdf or .svg file")
    check_outputs([out], force=args.force, inputs=[*_input_files(args.plan), *_input_files(args.eval)])
    plan = Plan.load(args.plan)
    ev = Evaluation.load(args.eval) if args.eval else None
    _headless_matplotlib()
    import matplotlib.pyplot as plt

    from sdlcs.report.plotting import plot

    fig = plot(plan, ev, states=args.state or None, dt=args.dt)
    try:
        with atomic_open(out, "wb") as fh:
            fig.savefig(fh, dpi=150, format=out.suffix[1:].lower())
    except OSError as exc:
        raise OutputError(f"--out {args.out!r}: cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    if args.json:
        print(json.dumps({"out": str(out)}))
    else:
        print(f"wrote {out}")
    return 0


def cmd_closed_loop(args: argparse.Namespace) -> int:
    from sdlcs.control.closedloop import CONTROLLERS, PLANTS, closed_loop

    names = [c.strip() for c in str(args.controller).split(",") if c.strip()]
    for c in names:
        if c not in CONTROLLERS:
            close = difflib.get_close_matches(c, CONTROLLERS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise TaskError(f"--controller {c!r}: choose from {', '.join(CONTROLLERS)} (comma-separated){hint}")
    if not names:
        raise TaskError("--controller: name at least one controller")
    if args.episodes < 1:
        raise TaskError(f"--episodes must be at least 1, got {args.episodes}")
    if args.deadline is not None and not args.deadline > 0:
        raise TaskError(f"--deadline must be a positive number of seconds, got {args.deadline}")
    if args.horizon is not None and args.horizon < 1:
        raise TaskError(f"--horizon must be at least 1, got {args.horizon}")
    if args.simulator not in (*PLANTS, "drake"):
        raise TaskError(f"--simulator {args.simulator!r}: choose from {', '.join((*PLANTS, 'drake'))}")
    if args.simulator == "drake" and not _is_file(args.system):
        raise TaskError(f"--simulator drake needs a system file with a [system.drake] table (docs/drake.md); "
                        f"{args.system!r} is a preset, which has no Drake model: e.g. examples/drake/cartpole.toml")
    if args.out is not None:
        from sdlcs.io.outputs import check_outputs

        if not str(args.out).strip():
            raise OutputError("--out: give a folder name, e.g. --out cl-cartpole")
        if Path(args.out).exists() and not Path(args.out).is_dir():
            raise OutputError(f"--out {args.out!r} is a file; closed-loop writes a folder: choose another name")
        check_outputs([Path(args.out) / n for n in CLOSED_LOOP_OUTPUTS], force=args.force,
                      inputs=[args.system] if _is_file(args.system) else [])
    _, system, task = build_problem(args.system, args.set or [], args.delta, None)
    from sdlcs.api import solve

    plant = PLANTS.get(args.simulator)
    if args.simulator == "drake":
        from sdlcs.drake.simulate import drake_plant

        model = _file_drake_model(args.system, args.set or [])
        if model is None:
            raise TaskError(f"--simulator drake: {args.system} has no [system.drake] table, so there is no Drake model "
                            "to simulate (docs/drake.md)")
        plant = drake_plant(model, args.seed)
    open_loop = solve(system, task)
    show = _progress_bar(sys.stderr.isatty() and not args.json)
    background = None if args.background == "none" else args.background
    results = []
    for c in names:
        res = closed_loop(system, task, controller=c, samples=args.episodes, seed=args.seed, budget=args.budget,
                          horizon=args.horizon, deadline=args.deadline, background=background, jobs=args.jobs,
                          open_loop=open_loop, plant=plant, progress=show,
                          certify_samples=args.certify_samples, tune_samples=args.tune_samples,
                          contact=args.contact)
        results.append(res)
    main_res = results[0]
    out: dict[str, Any] = {**main_res.summary(), "simulator": args.simulator}
    if len(results) > 1:
        out["baselines"] = {r.controller: r.summary() for r in results[1:]}
    if args.out:
        out["out"] = _write_closed_loop(args.out, results, task, out)
    if args.json:
        print(json.dumps(out, default=float))
        return 0
    for r in results:
        sm = r.summary()
        dl = "no deadline" if r.deadline is None else f"deadline {1e3 * r.deadline:g} ms"
        contact = f", {r.info['contact']} contact" if r.info.get("contact") else ""
        print(f"{r.system}: {r.controller} ({r.method}, budget {r.budget}{contact}), Δ = {r.delta:g}, "
              f"{r.samples} episodes, "
              f"{'Drake' if args.simulator == 'drake' else 'exact LCP'}, seed {r.seed}, {dl}")
        print(f"  violation   {r.rate:.4g} ({r.violations}/{r.samples}), {r.confidence:.0%} CI "
              f"[{r.ci_low:.4g}, {r.ci_high:.4g}]")
        print(f"  cost        {r.cost_mean:.6g} ± {r.cost_std:.3g} (open-loop plan {r.open_loop_objective:.6g})")
        print(f"  latency     p50 {1e3 * sm['latency_p50']:.3f} ms, p99 {1e3 * sm['latency_p99']:.3f} ms, "
              f"max {1e3 * sm['latency_max']:.3f} ms; {sm['deadline_misses']} deadline misses of {sm['steps']} steps")
        print(f"  steps       {sm['slack_steps']} with slack (max {sm['slack_max']:.3g}), {sm['unverified_steps']} "
              f"unverified, {sm['decided_steps']} with a decided row past its bound; "
              f"paths {dict((k, v) for k, v in r.path_counts.items() if v)}")
    if "out" in out:
        print(f"  wrote       {out['out']}")
    return 0


def _add_allow_path(sub: argparse.ArgumentParser) -> None:
    """Give a command that reads system files the option ``--allow-path DIR`` (docs/files.md, *Paths*)."""
    sub.add_argument("--allow-path", dest="allow_path", action="append", metavar="DIR",
                     help="a folder where files named by a system file may also be (by default they must be inside "
                          "the folder of the file that names them); repeatable")
    sub.set_defaults(func=functools.partial(_allowing, sub.get_default("func")))


def _allowing(run: Any, args: argparse.Namespace) -> int:
    """Run the command ``run`` with the folders of ``--allow-path`` allowed (also in its worker processes)."""
    from pathlib import Path

    from sdlcs.io.files.paths import allowing

    dirs = list(getattr(args, "allow_path", None) or [])
    for d in dirs:
        if not Path(d).expanduser().is_dir():
            raise TaskError(f"--allow-path {d!r}: no such folder; give an existing folder")
    with allowing(dirs):
        return run(args)


_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _log_level(text: str) -> str:
    """``--log-level``: one of :data:`_LOG_LEVELS`, in any case."""
    level = text.strip().upper()
    if level not in _LOG_LEVELS:
        close = difflib.get_close_matches(level, _LOG_LEVELS, n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        raise argparse.ArgumentTypeError(f"{text!r} is not a logging level; give one of {', '.join(_LOG_LEVELS)}{hint}")
    return level


def _write_closed_loop(out_dir: str, results: list[Any], task: Any, summary: dict[str, Any]) -> str:
    """--out DIR: the JSON summary, a latency histogram and the sampled trajectories."""
    from pathlib import Path

    from sdlcs.io.outputs import atomic_open, atomic_write_text

    d = Path(out_dir)
    atomic_write_text(d / "closed_loop.json", json.dumps(summary, default=float, indent=1) + "\n")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        log.warning("figures need matplotlib (pip install 'sdlcs[plot]'); wrote the JSON only")
        return str(d)
    _headless_matplotlib()
    import matplotlib.pyplot as plt

    from sdlcs.report.closedloop import plot_latency, plot_trajectories

    for name, fig in (("latency.png", plot_latency(results)), ("trajectories.png", plot_trajectories(results[0], task))):
        with atomic_open(d / name, "wb") as fh:
            fig.savefig(fh, dpi=130, format="png")
        plt.close(fig)
    return str(d)


#: What ``sdlcs closed-loop --out DIR`` writes into DIR.
CLOSED_LOOP_OUTPUTS = ("closed_loop.json", "latency.png", "trajectories.png")


def make_parser() -> argparse.ArgumentParser:
    from sdlcs._version import __version__

    p = _Parser(prog="sdlcs", description="Chance-constrained trajectory optimization for SDLCS (Shirai et al., ACC 2023)")
    p.add_argument("--version", action="version", version=f"sdlcs {__version__}")
    p.add_argument("--log-level", default="WARNING", type=_log_level, metavar="LEVEL",
                   help=f"logging level: {', '.join(_LOG_LEVELS)} (default WARNING)")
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
    s.add_argument("--time-limit", type=_time_limit_arg, help="seconds (default: no limit)")
    s.add_argument("--mip-gap", type=_GAP, default=1e-6, help="relative gap in [0, 1) (default 1e-6)")
    s.add_argument("--threads", type=_threads_arg, default=1, help="solver threads, 1 to 64 (default 1)")
    s.add_argument("--seed", type=_seed_arg, default=0, help="the solver's random seed, 0 to 2e9 (default 0)")
    s.add_argument("--eps", type=float, help="override the relaxation ε")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a preset choice or file parameter, a system matrix or a task field (JSON value); "
                        "repeatable")
    s.add_argument("--out", help="write the plan to PLAN.npz (+ PLAN.json)")
    s.add_argument("--force", action="store_true", help="replace an existing output file (never an input)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--verbose", action="store_true", help="show the solver's log")
    s.add_argument("--certify", action="store_true",
                   help="measure the plan by the exact replay, tighten until the violation bound meets Δ, and "
                        "certify it on fresh samples (docs/beyond.md)")
    s.add_argument("--samples", type=_COUNT, default=100_000, help="fresh samples of the certificate (default 100000)")
    s.add_argument("--tune-samples", dest="tune_samples", type=_COUNT, default=10_000,
                   help="samples per tuning evaluation of --certify (default 10000)")
    s.add_argument("--confidence", type=_CONFIDENCE, default=0.95, help="confidence of the certificate's upper bound")
    s.add_argument("--max-iter", dest="max_iter", type=_int_arg(1, 1000, "a positive integer"), default=12,
                   help="solves --certify may make (default 12)")
    s.add_argument("--jobs", type=_JOBS, default=1, help="worker processes for the --certify evaluations")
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
    _add_allow_path(s)
    e = sub.add_parser("evaluate", help="Monte Carlo evaluation of a plan by exact LCP rollouts (or in Drake)")
    e.add_argument("plan", help="a plan file written by 'sdlcs solve --out'")
    e.add_argument("--simulator", choices=("lcp", "drake"), default="lcp",
                   help="lcp: the plan's own SDLCS with exact LCPs (default); drake: Drake's simulator of the system "
                        "file's [system.drake] model (docs/drake.md)")
    e.add_argument("--system", help="with --simulator drake: the system file of the Drake model (default: the one "
                                    "the plan file records)")
    e.add_argument("--substeps", type=_int_arg(1, 1000, "a positive integer"),
                   help="with --simulator drake: Drake steps per plan step (default: the model's, 1)")
    e.add_argument("--samples", type=_COUNT, default=1000)
    e.add_argument("--seed", type=_seed_arg, default=0, help="0 to 2e9 (default 0)")
    e.add_argument("--replay", choices=("exact", "eps-consistent"), default="exact")
    e.add_argument("--per-step-params", action="store_true", help="draw C, F, h at every step")
    e.add_argument("--confidence", type=_CONFIDENCE, default=0.95, help="level of the Clopper-Pearson interval")
    e.add_argument("--jobs", type=_JOBS, default=1, help="worker processes (results do not depend on it)")
    e.add_argument("--scheduler", help="address of a Dask scheduler, e.g. tcp://host:8786 (results do not depend on it)")
    e.add_argument("--keep-trajectories", action="store_true", help="store every trajectory in --out")
    e.add_argument("--out", help="write the evaluation to EVAL.npz (+ EVAL.json)")
    e.add_argument("--force", action="store_true", help="replace an existing output file (never an input)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--spread", action="store_true",
                   help="also evaluate the other replay and report the planned against the measured std per state "
                        "and step (docs/modeaware.md)")
    e.add_argument("--spread-plot", dest="spread_plot", metavar="FIG",
                   help="draw the planned against the measured std into FIG (.png, .pdf, .svg); implies --spread")
    e.set_defaults(func=cmd_evaluate)
    r = sub.add_parser("reproduce", help="rebuild the paper's Tables I-III and Figs. 3-8")
    r.add_argument("--systems", help="comma-separated presets or system files (default: the three presets)")
    r.add_argument("--samples", type=_COUNT, default=1000)
    r.add_argument("--seed", type=_seed_arg, default=0)
    r.add_argument("--out", default="reproduce-out",
                   help="output folder: new, empty, or written by 'sdlcs reproduce' (default reproduce-out)")
    r.add_argument("--quick", action="store_true", help="the cartpole only, 200 samples")
    r.add_argument("--jobs", type=_JOBS, default=1, help="worker processes")
    r.add_argument("--force", action="store_true",
                   help="recompute everything (deleting only the files sdlcs recorded in the folder's manifest), "
                        "and write into a non-empty folder that sdlcs did not write")
    r.add_argument("--no-baselines", action="store_true", help="skip ERM and [14]")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_reproduce)
    _add_allow_path(r)
    w = sub.add_parser("sweep", help="solve and evaluate a grid of Δ × methods (× seeds), resumably")
    w.add_argument("system")
    w.add_argument("--deltas", help="comma-separated Δ values (default: the preset's table)")
    w.add_argument("--methods", default="miqpcc", help="comma-separated methods or variants (default miqpcc)")
    w.add_argument("--seeds", help="comma-separated base seeds (default: --seed)")
    w.add_argument("--seed", type=_seed_arg, default=0)
    w.add_argument("--samples", type=_COUNT, default=1000)
    w.add_argument("--replay", choices=("exact", "eps-consistent"), default="exact")
    w.add_argument("--out", default="sweep.parquet",
                   help="the results table (.parquet, or .csv); an existing sweep table is continued")
    w.add_argument("--force", action="store_true",
                   help="replace an existing --plot figure, or an existing --out that is not a sweep table (a sweep "
                        "table is always continued)")
    w.add_argument("--jobs", type=_JOBS, default=1)
    w.add_argument("--scheduler", help="address of a Dask scheduler")
    w.add_argument("--plot", help="write a cost-against-violation figure (PNG/PDF)")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_sweep)
    _add_allow_path(w)
    cl = sub.add_parser("closed-loop", help="run controllers (MPC and baselines) in closed loop against the exact LCP")
    cl.add_argument("system", help="a preset name or a system file FILE.toml")
    cl.add_argument("--controller", default="mpc",
                    help="mpc (receding, default), shrinking, deterministic (margins 0), open-loop (the paper's "
                         "plan), certified (the certified plan); comma-separated for several in the same run")
    cl.add_argument("--horizon", type=_int_arg(1, 100_000, "a positive integer"), help="receding horizon H (default: the task's N)")
    cl.add_argument("--deadline", type=_POSITIVE, default=None,
                    help="seconds per step (default none); e.g. 0.033, the presets' dt")
    cl.add_argument("--episodes", "--samples", dest="episodes", type=_COUNT, default=200,
                    help="closed-loop episodes (default 200)")
    cl.add_argument("--delta", type=float, help="joint violation budget Δ (default: the task's)")
    cl.add_argument("--seed", type=_seed_arg, default=0, help="Monte Carlo seed of parameters and noise (0 to 2e9)")
    cl.add_argument("--budget", choices=("allocated", "full"), default="allocated",
                    help="remaining-budget rule (docs/mpc.md)")
    cl.add_argument("--contact", choices=("exact", "relaxed"), default=None,
                    help="contact model of the MPC's re-plans: exact (at the mean) or relaxed (the task's ε-relaxed "
                         "chance complementarity, as the open-loop plan); default: exact for shrinking, relaxed for "
                         "mpc and deterministic (docs/mpc.md)")
    cl.add_argument("--background", choices=("idle", "process", "none"), default="idle",
                    help="where the background MIQP runs: idle (between steps, deterministic; default), process "
                         "(a worker process, wall-clock timing), none")
    cl.add_argument("--simulator", default="lcp",
                    help="the plant: lcp (the exact LCP, default) or drake (Drake's simulator of a system file's "
                         "[system.drake] model, docs/drake.md)")
    cl.add_argument("--certify-samples", dest="certify_samples", type=int, default=10_000,
                    help="certificate samples of --controller certified (default 10000)")
    cl.add_argument("--tune-samples", dest="tune_samples", type=int, default=2_000,
                    help="tuning samples of --controller certified (default 2000)")
    cl.add_argument("--set", action="append", metavar="KEY=VALUE", help="as for 'sdlcs solve'")
    cl.add_argument("--jobs", type=_JOBS, default=1, help="worker processes (results do not depend on it)")
    cl.add_argument("--out", help="write closed_loop.json, latency.png and trajectories.png into DIR")
    cl.add_argument("--force", action="store_true", help="replace those files if DIR already has them")
    cl.add_argument("--json", action="store_true")
    cl.set_defaults(func=cmd_closed_loop)
    _add_allow_path(cl)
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
    _add_allow_path(c)
    sc = sub.add_parser("schema", help="print the JSON Schema of system files (for editors)")
    sc.add_argument("--out", help="write it to this file instead")
    sc.add_argument("--force", action="store_true", help="replace an existing output file (never an input)")
    sc.set_defaults(func=cmd_schema)
    pl = sub.add_parser("plot", help="draw a plan (and its evaluation) into a figure")
    pl.add_argument("plan", help="a plan file written by 'sdlcs solve --out'")
    pl.add_argument("--eval", help="an evaluation written by 'sdlcs evaluate --out' (with --keep-trajectories "
                                   "for sample lines)")
    pl.add_argument("--out", required=True, help="the figure: FIG.png, .pdf or .svg")
    pl.add_argument("--force", action="store_true", help="replace an existing output file (never an input)")
    pl.add_argument("--state", action="append", help="a state to show, by name or x1, x2, ...; repeatable")
    pl.add_argument("--dt", type=_POSITIVE, help="time step (s) for the time axis (default: steps k)")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=cmd_plot)
    return p


def _error_json(message: str, exit_code: int, error_type: str) -> str:
    return json.dumps({"status": "bad_input" if exit_code == 2 else "error", "error": message,
                       "error_type": error_type})


def _fail(message: str, exit_code: int, error_type: str, as_json: bool) -> int:
    """Report an error: one line on stderr, and one JSON object on stdout with ``--json``."""
    message = " ".join(str(message).split())
    if as_json:
        print(_error_json(message, exit_code, error_type), flush=True)
    print(message if message.startswith("sdlcs") else f"sdlcs: error: {message}", file=sys.stderr, flush=True)
    return exit_code


def _wants_json(argv: Sequence[str]) -> bool:
    return "--json" in argv[: argv.index("--")] if "--" in argv else "--json" in argv


def _silence_broken_stdout() -> None:
    """After a closed stdout (``sdlcs ... | head``), send the rest of the output nowhere."""
    import os

    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sdlcs`` command.

    Returns the exit code: 0 a plan, 1 no plan, 2 bad input (module docstring), 130
    interrupted; 3 for an error that sdlcs did not expect (a bug: the message asks for a
    report, and ``--log-level DEBUG`` shows the traceback).  Nothing else reaches the
    user: no traceback, whatever the arguments.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    as_json = _wants_json(argv)
    try:
        try:
            parser = make_parser()
            try:
                args = parser.parse_args(argv)
            except SystemExit as exc:  # --help or --version (already printed)
                return int(exc.code or 0) if not isinstance(exc.code, str) else 2
            logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                                format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
            if not getattr(args, "command", None):
                parser.print_help()
                return 2
            return int(args.func(args))
        except UsageError as exc:
            return _fail(str(exc), 2, "UsageError", as_json)
        except SdlcsError as exc:
            return _fail(str(exc), exc.exit_code, type(exc).__name__, as_json)
        except BrokenPipeError:
            _silence_broken_stdout()
            return 0
        except MemoryError:
            return _fail("out of memory; ask for fewer samples (--samples) or fewer workers (--jobs)", 1,
                         "MemoryError", as_json)
        except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback for the user
            log.debug("unexpected error", exc_info=True)
            tb = exc.__traceback__
            while tb is not None and tb.tb_next is not None:
                tb = tb.tb_next
            where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}" if tb is not None else ""
            return _fail(f"internal error ({type(exc).__name__}{where}: {exc}); this is a bug in sdlcs, please "
                         "report it with the command line (--log-level DEBUG shows the traceback)", 3,
                         "InternalError", as_json)
    except KeyboardInterrupt:
        try:
            print("sdlcs: interrupted", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
