"""Reading system files: :func:`load`, :func:`loads`, :func:`load_system`, :func:`load_task`, :func:`load_preset`.

A file is read as UTF-8 TOML, its structure is checked against :class:`~sdlcs.io.files.schema.ProblemFile`,
and then its parts are built in order: the ``[parameters]`` (with overrides), the
``[system]`` (names, sizes, matrices and uncertainty; or the system of another file), the
``[task]`` with its chance constraints, and the ``[reproduce]`` table.  The result is a
:class:`Problem`.  Every error names the file and the field; see ``docs/errors.md``.
"""

from __future__ import annotations

import logging
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from pydantic import ValidationError

from sdlcs.errors import ModelError, SdlcsError, ShapeError, TaskError
from sdlcs.io.files.arrays import (MAX_FILE_BYTES, Context, located, matrix, noise_covariances, nonneg, psd, raw_array,
                                   scalar, strip_bom, vector)
from sdlcs.io.files.expressions import RESERVED_NAMES, evaluate_expression
from sdlcs.io.files.messages import FileFormatError, kind, short, suggest, translate
from sdlcs.io.files.paths import allowed_roots, contained_path
from sdlcs.io.files.schema import FILE_FORMAT, MAX_HORIZON, ProblemFile, SystemModel, TaskModel, UncertaintyModel
from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task
from sdlcs.model.validate import Axis, describe_shape

if TYPE_CHECKING:  # pragma: no cover
    from sdlcs.model.preset import Preset

__all__ = ["Problem", "load", "loads", "load_system", "load_task", "load_preset", "parameter_names",
           "is_problem_file"]

log = logging.getLogger(__name__)


def _read_text(path: Path) -> str:
    if not path.exists():
        raise FileFormatError(f"{str(path)!r}: no such file; give the path of a system file (.toml) or a preset "
                              "name (see 'sdlcs systems')", path=str(path))
    if not path.is_file():
        raise FileFormatError(f"{str(path)!r} is not a file", path=str(path))
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise FileFormatError(f"{str(path)!r} is larger than {MAX_FILE_BYTES >> 20} MB; put big matrices "
                                  "into .npy files", path=str(path))
        data = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"{str(path)!r} cannot be read: {exc.strerror or exc}", path=str(path)) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{str(path)!r} is not UTF-8 text (byte {exc.start}); a system file is TOML text",
                              path=str(path)) from None


_TOML_AT = re.compile(r"\s*\((at line \d+, column \d+|at end of document)\)\s*$")
#: tomllib messages that quote the file, and what they are said as instead.
_TOML_QUOTING = (("Found invalid character", "an invalid character"), ("Illegal character", "an invalid character"),
                 ("Cannot declare", "a table or key is declared twice"),
                 ("Cannot mutate immutable namespace", "a table or key is declared twice"),
                 ("Cannot redefine namespace", "a table is declared twice"),
                 ("Duplicate inline table key", "a key appears twice in an inline table"))


def toml_error_text(exc: tomllib.TOMLDecodeError) -> str:
    """tomllib's message, with its line and column, but without any text of the file it may quote.

    ``"Cannot declare ('secret',) twice (at line 3, column 9)"`` becomes ``"a table or key is
    declared twice (at line 3, column 9)"``; messages of fixed text are kept as they are.
    """
    msg = str(exc).replace("\n", " ")
    m = _TOML_AT.search(msg)
    at = f" ({m.group(1)})" if m else ""
    base = msg[:m.start()] if m else msg
    for prefix, said in _TOML_QUOTING:
        if base.startswith(prefix):
            return said + at
    if re.fullmatch(r"Expected '.{1,3}'", base) or not re.search(r"['\"(]", base):
        return base + at
    return "invalid syntax" + at


def _parse(text: str, where: str, path: str | None) -> ProblemFile:
    try:
        raw = tomllib.loads(strip_bom(text))
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{where}not valid TOML: {toml_error_text(exc)} (is the file truncated, or a quote or "
                              "bracket missing?)", path=path) from None
    except (RecursionError, MemoryError):
        raise FileFormatError(f"{where}not valid TOML: nested too deeply", path=path) from None
    return _validate(raw, where, path)


def _validate(raw: Any, where: str, path: str | None) -> ProblemFile:
    if not isinstance(raw, dict):
        raise FileFormatError(f"{where}expected a table of fields", path=path)
    fmt = raw.get("format")
    if isinstance(fmt, int) and not isinstance(fmt, bool) and fmt != FILE_FORMAT:
        from sdlcs._version import __version__

        raise FileFormatError(f"{where}format = {fmt}: this sdlcs ({__version__}) reads system file format "
                              f"{FILE_FORMAT}; use a matching sdlcs or rewrite the file", path=path, field="format")
    try:
        return ProblemFile.model_validate(raw)
    except ValidationError as exc:
        raise translate(exc, ProblemFile, where, path) from None
    except RecursionError:
        raise FileFormatError(f"{where}the file is nested too deeply", path=path) from None


_NAME_RE = re.compile(r"^[^\W\d]\w*$")


def _parameters(raw: Mapping[str, Any], overrides: Mapping[str, Any], ctx: Context) -> dict[str, float]:
    unknown = [k for k in overrides if k not in raw]
    if unknown:
        k = unknown[0]
        hint = suggest(k, list(raw))
        known = f"; the file's parameters are {', '.join(raw)}" if raw else "; the file has no [parameters]"
        raise ctx.fail("parameters", f"no parameter {k!r} to override{hint or known}", FileFormatError)
    out: dict[str, float] = {}
    for k, v in raw.items():
        loc = f"parameters.{k}"
        if not _NAME_RE.match(k) or k in RESERVED_NAMES:
            raise ctx.fail(loc, f"{k!r} cannot be a parameter name: use letters, digits and _ (not starting with a "
                                f"digit), and none of {', '.join(sorted(RESERVED_NAMES))}")
        if k in overrides:
            ov = overrides[k]
            if isinstance(ov, bool) or not isinstance(ov, (int, float, str)):
                raise ctx.fail(loc, f"the override must be a number, got {kind(ov)} {short(ov)}", TaskError)
            v = ov
        sub = Context(ctx.path, ctx.base, dict(out), ctx.depth, ctx.allow)
        val = scalar(v, loc, sub)
        if math.isnan(val):
            raise ctx.fail(loc, "the override is nan; give a number" if k in overrides else "is nan; give a number",
                           TaskError if k in overrides else FileFormatError)
        out[k] = val
    return out


def _names(given: list[str] | None, n: int, loc: str, prefix: str, ctx: Context) -> list[str]:
    """The names of the ``n`` states (inputs, contacts): ``given``, checked, or ``<prefix>1 .. <prefix>n``."""
    if given is None:
        return [f"{prefix}{i + 1}" for i in range(n)]
    for i, s in enumerate(given):
        if not s.strip() or any(ch in s for ch in ",[]"):
            raise ctx.fail(f"{loc}#{i + 1}", f"{s!r} is not a usable name: it must be non-empty and must not contain "
                                             "',', '[' or ']'", ModelError)
    dup = [s for s in given if given.count(s) > 1]
    if dup:
        raise ctx.fail(loc, f"the name {dup[0]!r} appears twice; names must be unique", ModelError)
    return list(given)


def _resolve(tok: str, names: Sequence[str], prefix: str, what: str, loc: str, ctx: Context) -> int:
    tok = tok.strip()
    if tok in names:
        return list(names).index(tok)
    m = re.fullmatch(rf"(?:{prefix})?([+-]?\d+)", tok)
    if m:
        k = int(m.group(1))
        if 1 <= k <= len(names):
            return k - 1
        raise ctx.fail(loc, f"{tok!r}: there is no {what} {k}; {what}s are numbered 1..{len(names)}", ModelError)
    hint = suggest(tok, names)
    raise ctx.fail(loc, f"no {what} named {tok!r}{hint or ''}; the {what}s are {', '.join(names)} (or {prefix}1.."
                        f"{prefix}{len(names)})", ModelError)


_ENTRY_RE = re.compile(r"^\s*(-?)\s*(Cc|C|F|h)\s*\[([^\[\]]*)\]\s*$")


def _shared(groups: list[list[str]], ctx: Context, states: Sequence[str],
            contacts: Sequence[str]) -> tuple[list[list[tuple]], list[list[float]]]:
    """The shared groups' entries and their signs (a leading ``-`` moves an entry against the draw)."""
    out, signs = [], []
    for gi, group in enumerate(groups):
        entries, sg = [], []
        for ei, text in enumerate(group):
            loc = f"system.uncertainty.shared#{gi + 1}#{ei + 1}"
            m = _ENTRY_RE.match(text)
            if not m:
                raise ctx.fail(loc, f"{text!r} is not an entry; write \"F[1,1]\", \"C[x2, wall]\" or \"h[2]\" "
                                    "(1-based indices or names; \"-h[2]\" moves against the draw)", ModelError)
            mat = "C" if m.group(2) == "Cc" else m.group(2)
            toks = m.group(3).split(",")
            axes = {"C": [(states, "x", "state"), (contacts, "lambda", "contact")],
                    "F": [(contacts, "lambda", "contact")] * 2, "h": [(contacts, "lambda", "contact")]}[mat]
            if len(toks) != len(axes):
                raise ctx.fail(loc, f"{text!r}: {mat} needs {len(axes)} index(es)", ModelError)
            idx = tuple(_resolve(t, ax[0], ax[1], ax[2], loc, ctx) for t, ax in zip(toks, axes))
            entries.append((mat, *idx))
            sg.append(-1.0 if m.group(1) else 1.0)
        out.append(entries)
        signs.append(sg)
    return out, signs


@dataclass(frozen=True, eq=False)
class Problem:
    """What a file describes.

    Attributes
    ----------
    system : SDLCS
    task : Task or None
        None for a file with only a ``[system]``.
    path : str or None
        The file it was read from.
    dt : float or None
        The time step, when the file gives one (used for time axes).
    parameters : dict
        The values of ``[parameters]`` after overrides.
    reproduce : dict
        The ``[reproduce]`` table (empty without one).
    name, description : str
    drake : DrakeModel or None
        The model of a ``[system.drake]`` table (:mod:`sdlcs.io.files.drake`), else None.
    """

    system: SDLCS
    task: Task | None
    path: str | None = None
    dt: float | None = None
    parameters: dict[str, float] = field(default_factory=dict)
    reproduce: dict[str, Any] = field(default_factory=dict)
    name: str = ""
    description: str = ""
    drake: Any = None

    def __repr__(self) -> str:
        task = "no task" if self.task is None else f"N={self.task.N}, Δ={self.task.delta:g}"
        return f"Problem({self.system!r}, {task}, path={self.path!r})"


_DISCRETE = ("A", "B", "C", "g")
_CONTINUOUS = ("Ac", "Bc", "Cc", "gc")


def _build_system(sm: SystemModel, ctx: Context, default_name: str) -> tuple[SDLCS, float | None, Any]:
    if sm.drake is not None:
        from sdlcs.io.files.drake import drake_system  # imports pydrake only for such a file

        return drake_system(sm, ctx, default_name)
    if sm.file is not None:
        others = [k for k in sm.model_fields_set if k != "file"]
        if others:
            raise ctx.fail("system", f"with file = {sm.file!r} the [system] table takes the system from that file and "
                                     f"has no other keys; remove {', '.join(sorted(others))}")
        if ctx.depth >= 4:
            raise ctx.fail("system.file", "files include each other too deeply (a cycle?)")
        contained_path(sm.file, ctx.base, what="system file", where=f"{ctx.where('system.file')}: ", allow=ctx.allow,
                       path=ctx.path, field="system.file")
        # the included file is read from where it is named (its own folder is then the root of what it names)
        named = Path(sm.file).expanduser()
        prob = _load_path(named if named.is_absolute() else ctx.base / named, {}, depth=ctx.depth + 1,
                          need_system=True, allow=ctx.allow)
        return prob.system, prob.dt, prob.drake
    given = sm.model_fields_set
    disc = [k for k in _DISCRETE if k in given]
    cont = [k for k in _CONTINUOUS if k in given]
    if disc and cont:
        raise ctx.fail("system", f"mixes discrete-time ({', '.join(disc)}) and continuous-time ({', '.join(cont)}) "
                                 "matrices; give either A, B, C (and g) or Ac, Bc, Cc (and gc) with dt", ModelError)
    continuous = bool(cont)
    tag = "c" if continuous else ""
    nA, nB, nC, ng = (f"{m}{tag}" for m in ("A", "B", "C", "g"))
    missing = [k for k in (nA, nB, nC, "D", "F") if getattr(sm, k) is None]
    if missing:
        form = "continuous-time Ac, Bc, Cc with dt" if continuous else "discrete-time A, B, C (or Ac, Bc, Cc with dt)"
        raise ctx.fail("system", f"missing {', '.join(missing)}; a system needs the {form} and the contact rows D, F "
                                 "(E, g and h default to 0)", FileFormatError)
    dt = None
    if sm.dt is not None:
        dt = scalar(sm.dt, "system.dt", ctx)
        if not (math.isfinite(dt) and dt > 0):
            raise ctx.fail("system.dt", f"must be a positive time step in seconds, got {dt!r}", ModelError)
    if continuous and dt is None:
        raise ctx.fail("system.dt", "continuous-time matrices (Ac, Bc, Cc) need the time step dt "
                                    "(A = I + dt·Ac, B = dt·Bc, C = dt·Cc, g = dt·gc)", FileFormatError)
    u = sm.uncertainty or UncertaintyModel()
    # sizes: from the names, else from A, B, C
    rawA = raw_array(getattr(sm, nA), f"system.{nA}", ctx)
    rawB = raw_array(getattr(sm, nB), f"system.{nB}", ctx)
    rawC = raw_array(getattr(sm, nC), f"system.{nC}", ctx)
    nx = len(sm.states) if sm.states is not None else (rawA.shape[0] if rawA.ndim == 2 else None)
    if nx is None:
        raise ctx.fail(f"system.{nA}", f"cannot tell the number of states from {describe_shape(rawA)}: give {nA} as a "
                                       "full nx×nx matrix or list the states", ShapeError)
    if nx == 0:
        raise ctx.fail("system", "needs at least one state", ModelError)
    nu = len(sm.inputs) if sm.inputs is not None else (
        rawB.shape[1] if rawB.ndim == 2 else 1 if rawB.ndim == 1 and rawB.size == nx else None)
    if nu is None:
        raise ctx.fail(f"system.{nB}", f"cannot tell the number of inputs from {describe_shape(rawB)}: give {nB} as an "
                                       f"{nx}×nu matrix or list the inputs", ShapeError)
    if nu == 0:
        raise ctx.fail("system", "needs at least one input (there is nothing to plan without one)", ModelError)
    nc = len(sm.contacts) if sm.contacts is not None else (
        rawC.shape[1] if rawC.ndim == 2 else 1 if rawC.ndim == 1 and rawC.size == nx else None)
    if nc is None:
        raise ctx.fail(f"system.{nC}", f"cannot tell the number of contacts from {describe_shape(rawC)}: give {nC} as an "
                                       f"{nx}×nc matrix or list the contacts", ShapeError)
    if nc == 0:
        raise ctx.fail("system", "needs at least one contact (an LCS without contacts is a linear system)", ModelError)
    X = Axis("state", _names(sm.states, nx, "system.states", "x", ctx))
    U = Axis("input", _names(sm.inputs, nu, "system.inputs", "u", ctx))
    L = Axis("contact", _names(sm.contacts, nc, "system.contacts", "lambda", ctx))
    if sm.states is None and rawA.ndim == 2 and rawA.shape[0] != rawA.shape[1]:
        raise ctx.fail(f"system.{nA}", f"must be square (nx×nx), got {describe_shape(rawA)}; {nA} maps x_k to x_(k+1)",
                       ShapeError)
    A = matrix(None, f"system.{nA}", ctx, X, X, raw=rawA)
    B = matrix(None, f"system.{nB}", ctx, X, U, raw=rawB)
    C = matrix(None, f"system.{nC}", ctx, X, L, raw=rawC)
    g = vector(0.0 if getattr(sm, ng) is None else getattr(sm, ng), f"system.{ng}", ctx, X)
    D = matrix(sm.D, "system.D", ctx, L, X)
    E = matrix(0.0 if sm.E is None else sm.E, "system.E", ctx, L, U)
    F = matrix(sm.F, "system.F", ctx, L, L)
    h = vector(0.0 if sm.h is None else sm.h, "system.h", ctx, L)
    loc = "system.uncertainty"
    kw: dict[str, Any] = noise_covariances(u, ctx, X, L)
    if u.std_C is not None and u.std_Cc is not None:
        raise ctx.fail(loc, "give std_C (discrete C) or std_Cc (continuous Cc, scaled by dt), not both", ModelError)
    if u.std_Cc is not None and not continuous:
        raise ctx.fail(f"{loc}.std_Cc", "is the std of the continuous-time Cc; with discrete A, B, C use std_C",
                       ModelError)
    std_Cc = None
    for nm, spec in (("std_C", u.std_C), ("std_Cc", u.std_Cc)):
        if spec is not None:
            arr = matrix(spec, f"{loc}.{nm}", ctx, X, L)
            nonneg(arr, f"{loc}.{nm}", ctx, (X, L))
            if nm == "std_C":
                kw["std_C"] = arr
            else:
                std_Cc = arr
    if u.std_F is not None:
        arr = matrix(u.std_F, f"{loc}.std_F", ctx, L, L)
        nonneg(arr, f"{loc}.std_F", ctx, (L, L))
        kw["std_F"] = arr
    if u.std_h is not None:
        arr = np.asarray(vector(u.std_h, f"{loc}.std_h", ctx, L))
        nonneg(arr, f"{loc}.std_h", ctx, (L,))
        kw["std_h"] = arr
    if u.shared:
        kw["shared"], kw["shared_signs"] = _shared(u.shared, ctx, X.names, L.names)
    name = sm.name or default_name
    with located(ctx):
        if continuous:
            assert dt is not None
            system = SDLCS.from_continuous(A, B, C, g, D, E, F, h, dt, std_Cc=std_Cc, state_names=X.names,
                                           input_names=U.names, contact_names=L.names, name=name, **kw)
        else:
            system = SDLCS(A=A, B=B, C=C, g=g, D=D, E=E, F=F, h=h, state_names=X.names, input_names=U.names,
                           contact_names=L.names, name=name, **kw)
    return system, dt, None


def _int_expr(text: str, loc: str, names: Mapping[str, float]) -> int:
    v = evaluate_expression(text, names, loc)
    if not math.isfinite(v) or not float(v).is_integer():
        raise FileFormatError(f"{loc}: {text!r} is {v!r}, not a whole step number", field=loc)
    return int(v)


def _steps(spec: Any, N: int, loc: str, ctx: Context) -> list[int]:
    names = {**ctx.names, "N": float(N)}
    where = ctx.where(loc)
    out: list[int] = []
    if isinstance(spec, int):
        out = [spec]
    elif isinstance(spec, list):
        out = list(spec)
    else:
        text = str(spec).strip()
        if text.lower() == "all":
            text = "0..N"
        for part in text.split(","):
            part = part.strip()
            if not part:
                raise ctx.fail(loc, f"{spec!r} has an empty item; write e.g. \"0..N-1\" or \"0, 5, N\"", TaskError)
            if ".." in part:
                a_txt, b_txt = part.split("..", 1)
                a, b = _int_expr(a_txt, where, names), _int_expr(b_txt, where, names)
                if a > b:
                    raise ctx.fail(loc, f"the range {part!r} is {a}..{b}, which is empty; write the smaller step "
                                        "first", TaskError)
                if a < 0 or b > N:
                    raise ctx.fail(loc, f"the range {part!r} = {a}..{b} leaves 0..N = 0..{N}", TaskError)
                out.extend(range(a, b + 1))
            else:
                out.append(_int_expr(part, where, names))
    if not out:
        raise ctx.fail(loc, "is empty; give at least one step, e.g. \"0..N\"", TaskError)
    bad = [k for k in out if not 0 <= k <= N]
    if bad:
        raise ctx.fail(loc, f"step {bad[0]} is outside 0..N = 0..{N}", TaskError)
    dup = sorted({k for k in out if out.count(k) > 1}) if len(out) != len(set(out)) else []
    if dup:
        raise ctx.fail(loc, f"step {dup[0]} is listed twice", TaskError)
    return sorted(out)


def _share(spec: Any, N: int, loc: str, ctx: Context) -> float:
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return float(spec)
    text = str(spec)
    base = {**ctx.names, "N": float(N)}
    f1 = evaluate_expression(text, {**base, "Delta": 1.0, "delta": 1.0, "Δ": 1.0}, ctx.where(loc))
    f2 = evaluate_expression(text, {**base, "Delta": 0.5, "delta": 0.5, "Δ": 0.5}, ctx.where(loc))
    uses_delta = f1 != f2
    if uses_delta and not math.isclose(f2, 0.5 * f1, rel_tol=1e-9, abs_tol=0.0):
        raise ctx.fail(loc, f"{text!r} is not proportional to Delta; write the risk of one step as a fraction of Δ, "
                            "e.g. \"Delta/(4N)\"", TaskError)
    return f1


def _build_task(tm: TaskModel, system: SDLCS, ctx: Context) -> Task:
    X, U, L = Axis("state", system.state_names), Axis("input", system.input_names), Axis("contact", system.contact_names)
    N = tm.N
    if N < 1:
        raise ctx.fail("task.N", f"the horizon N must be at least 1, got {N}; an empty horizon has nothing to plan",
                       TaskError)
    if N > MAX_HORIZON:
        raise ctx.fail("task.N", f"N = {N} is more than {MAX_HORIZON} steps; no MIQP of that size can be solved",
                       TaskError)
    x0 = vector(tm.x0, "task.x0", ctx, X, error=TaskError)
    S0 = None
    if tm.Sigma0 is not None:
        S0 = matrix(tm.Sigma0, "task.Sigma0", ctx, X, X, identity=True, error=TaskError)
        psd(S0, "task.Sigma0", ctx, X, TaskError)
    Q = matrix(0.0 if tm.Q is None else tm.Q, "task.Q", ctx, X, X, identity=True, error=TaskError)
    psd(Q, "task.Q", ctx, X, TaskError)
    R = matrix(tm.R, "task.R", ctx, U, U, identity=True, error=TaskError)
    psd(R, "task.R", ctx, U, TaskError, definite=True)
    scal = {nm: scalar(getattr(tm, nm), f"task.{nm}", ctx) for nm in ("delta", "eps", "M")}
    lam_u = vector(tm.lambda_u, "task.lambda_u", ctx, L, error=TaskError, keep_scalar=True)
    lam_wc = None if tm.lambda_wc is None else vector(tm.lambda_wc, "task.lambda_wc", ctx, L, error=TaskError,
                                                       keep_scalar=True)
    u_min = vector(tm.u_min, "task.u_min", ctx, U, error=TaskError, allow_inf=True, keep_scalar=True)
    u_max = vector(tm.u_max, "task.u_max", ctx, U, error=TaskError, allow_inf=True, keep_scalar=True)
    lu = np.broadcast_to(np.asarray(lam_u, dtype=float), (len(L),))
    if math.isfinite(scal["M"]) and np.any(lu > scal["M"]):
        i = int(np.argmax(lu > scal["M"]))
        raise ctx.fail("task.M", f"M = {scal['M']:g} is smaller than lambda_u[{L.names[i]}] = {lu[i]:g}; M is the big-M of "
                                 "eq. (14g) and must bound λ: raise M or lower lambda_u", TaskError)
    comp_share = None if tm.comp_share is None else scalar(tm.comp_share, "task.comp_share", ctx)
    # chance constraints
    rows: list[dict[str, Any]] = []
    for ci, c in enumerate(tm.constraints):
        loc = f"task.constraints#{ci + 1}"
        if (c.row is None) == (c.a is None):
            raise ctx.fail(loc, "give either row = \"<state>\" (a state by name, or x1, x2, ...) or a general "
                                "a = [...]", TaskError)
        if c.row is not None:
            a = np.zeros(len(X))
            a[_resolve(c.row, X.names, "x", "state", f"{loc}.row", ctx)] = 1.0
        elif isinstance(c.a, dict):
            a = np.zeros(len(X))
            for k, v in c.a.items():
                a[_resolve(k, X.names, "x", "state", f"{loc}.a", ctx)] = scalar(v, f"{loc}.a.{k}", ctx)
        else:
            a = np.asarray(vector(c.a, f"{loc}.a", ctx, X, error=TaskError))
        if c.b is not None and c.le is not None:
            raise ctx.fail(loc, "give le or b (they mean the same: a'x <= b), not both", TaskError)
        hi_spec = c.le if c.le is not None else c.b
        hi = None if hi_spec is None else scalar(hi_spec, f"{loc}.{'le' if c.le is not None else 'b'}", ctx)
        lo = None if c.ge is None else scalar(c.ge, f"{loc}.ge", ctx)
        if hi is None and lo is None:
            raise ctx.fail(loc, "has no bound; give le = ... (a'x <= le), ge = ... (a'x >= ge) or both", TaskError)
        steps = _steps(c.steps, N, f"{loc}.steps", ctx)
        share = None if c.share is None else _share(c.share, N, f"{loc}.share", ctx)
        name = c.name or (c.row.strip() if c.row is not None else f"c{ci + 1}")
        rows.append({"loc": loc, "a": a, "lo": lo, "hi": hi, "steps": steps, "share": share, "name": name})
    given = sum(r["share"] * len(r["steps"]) for r in rows if r["share"] is not None)
    open_steps = sum(len(r["steps"]) for r in rows if r["share"] is None)
    cons = []
    for r in rows:
        if r["share"] is None:
            left = 0.5 - given
            if left <= 0:
                raise ctx.fail(r["loc"], "has no share, and the other constraints already use the state half of Δ "
                                         f"({given:.3g} Δ); give it a share", TaskError)
            r["share"] = left / open_steps
        with located(ctx, r["loc"]):
            cons.append(ChanceConstraint(r["a"], lo=r["lo"], hi=r["hi"], steps=r["steps"], share=r["share"],
                                         name=r["name"]))
    with located(ctx):
        task = Task(N=N, x0=x0, Q=Q, R=R, delta=scal["delta"], eps=scal["eps"], M=scal["M"], lambda_u=lam_u,
                    lambda_wc=lam_wc, u_min=u_min, u_max=u_max, constraints=tuple(cons), Sigma0=S0,
                    psi_model=tm.psi_model, comp_share=comp_share)
        task.check_against(system)
    return task


def _build(pf: ProblemFile, ctx: Context, overrides: Mapping[str, Any], default_name: str, need_system: bool,
           system: SDLCS | None = None) -> Problem:
    params = _parameters(pf.parameters, overrides, ctx)
    ctx = Context(ctx.path, ctx.base, params, ctx.depth, ctx.allow)
    dt = drake = None
    if system is None:
        if pf.system is None:
            raise ctx.fail("system", "the file has no [system] table; describe the system there, or point to "
                                     "another file with [system] file = \"robot.toml\"")
        system, dt, drake = _build_system(pf.system, ctx, pf.name or default_name)
    task = None
    if pf.task is not None:
        assert system is not None
        task = _build_task(pf.task, system, ctx)
    rep = {} if pf.reproduce is None else pf.reproduce.model_dump(exclude_none=True)
    assert system is not None
    return Problem(system=system, task=task, path=ctx.path, dt=dt, parameters=params, reproduce=rep,
                   name=pf.name or system.name, description=pf.description or "", drake=drake)


def _load_path(path: Path, overrides: Mapping[str, Any], *, depth: int = 0, need_system: bool = False,
               system: SDLCS | None = None, allow: Any = None, horizon: int | None = None) -> Problem:
    text = _read_text(path)
    where = f"{path}: "
    pf = _parse(text, where, str(path))
    if horizon is not None and pf.task is not None:  # before the steps and shares, which may use N, are read
        pf = pf.model_copy(update={"task": pf.task.model_copy(update={"N": horizon})})
    ctx = Context(str(path), path.parent, {}, depth, allowed_roots(allow))
    prob = _build(pf, ctx, overrides, path.stem, need_system, system)
    log.debug("read %s: %r", path, prob)
    return prob


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------

def is_problem_file(name: str | Path) -> bool:
    """Whether ``name`` names a system file rather than a preset (it ends in .toml or is a path)."""
    s = str(name)
    return s.lower().endswith(".toml") or "/" in s or "\\" in s


def load(path: str | Path, *, allow_paths: Sequence[str | Path] | None = None, **parameters: Any) -> Problem:
    """Read a system/task file.

    Parameters
    ----------
    path : str or Path
        A TOML file; matrix files it names are found relative to its folder.
    allow_paths : sequence of paths, optional
        Folders besides the folder of each file where the files it names may be (matrix
        files, ``[system] file = ...``).  Without it every named path must resolve, after
        symlinks, inside the folder of the file that names it (:mod:`sdlcs.io.files.paths`).
    **parameters
        Overrides of the file's ``[parameters]`` (e.g. ``m_p=0.2``).

    Returns
    -------
    Problem
        The system, the task (None for a system-only file) and the file's extras.

    Raises
    ------
    FileFormatError
        Missing or unreadable file, invalid TOML, unknown or missing fields, bad expressions,
        a named file outside the allowed folders (:class:`~sdlcs.io.files.paths.PathOutsideError`).
    ModelError, ShapeError, TaskError
        A value the system or the task rejects, with the file and field in the message.
    """
    return _load_path(_as_path(path), parameters, allow=allow_paths)


def loads(text: str, *, base: str | Path = ".", name: str = "system", allow_paths: Sequence[str | Path] | None = None,
          **parameters: Any) -> Problem:
    """Like :func:`load` for the text of a file; the files it names are relative to (and inside) ``base``."""
    pf = _parse(text, "", None)
    ctx = Context(None, Path(base), {}, 0, allowed_roots(allow_paths))
    return _build(pf, ctx, parameters, name, False)


def load_system(path: str | Path, *, allow_paths: Sequence[str | Path] | None = None, **parameters: Any) -> SDLCS:
    """The :class:`~sdlcs.model.system.SDLCS` of a file's ``[system]`` (see :func:`load`)."""
    return _load_path(_as_path(path), parameters, need_system=True, allow=allow_paths).system


def _as_path(path: Any) -> Path:
    if not isinstance(path, (str, Path)) or not str(path):
        from sdlcs.errors import ModelTypeError

        raise ModelTypeError(f"expected the path of a system file (a str or Path), got {short(path)}")
    return Path(path)


def load_task(path: str | Path, system: SDLCS | None = None, *, allow_paths: Sequence[str | Path] | None = None,
              **parameters: Any) -> Task:
    """The :class:`~sdlcs.model.task.Task` of a file's ``[task]``.

    Parameters
    ----------
    path : str or Path
    system : SDLCS, optional
        The system the task is for (state names in the constraints refer to it).  Default:
        the file's own ``[system]``.
    allow_paths : sequence of paths, optional
        As for :func:`load`.
    **parameters
        Overrides of ``[parameters]``.
    """
    if system is not None and not isinstance(system, SDLCS):
        from sdlcs.errors import ModelTypeError

        raise ModelTypeError(f"load_task: system must be an sdlcs.SDLCS or None, got {type(system).__name__}")
    prob = _load_path(_as_path(path), parameters, system=system, allow=allow_paths)
    if prob.task is None:
        raise FileFormatError(f"{path}: the file has no [task] table; add one with at least N, x0 and R",
                              path=str(path), field="task")
    return prob.task


def parameter_names(path: str | Path) -> tuple[str, ...]:
    """The names in a file's ``[parameters]`` (the keys ``--set`` may override)."""
    p = _as_path(path)
    return tuple(_parse(_read_text(p), f"{p}: ", str(p)).parameters)


def load_preset(path: str | Path, delta: float | None = None, *, N: int | None = None,
                allow_paths: Sequence[str | Path] | None = None, **parameters: Any) -> "Preset":
    """A :class:`~sdlcs.presets.Preset` from a file, for ``sdlcs reproduce --systems FILE``.

    The preset's ``name`` is the resolved path, so ``get_preset(preset.name)`` reads it again
    (worker processes do).  ``table_deltas`` come from ``[reproduce] deltas`` (default: the
    task's Δ), paper rates from ``[reproduce.paper_rates]`` (default: none, shown as —).
    ``N`` replaces the task's horizon before its ``steps`` and ``share`` (which may use
    ``N``) are read, as ``N`` of a Python preset does.  Worker processes read the file
    without ``allow_paths``: the command line passes ``--allow-path`` to them in
    :data:`~sdlcs.io.files.paths.ALLOW_PATH_ENV`.
    """
    from sdlcs.model.preset import Preset

    p = _as_path(path)
    if N is not None and (isinstance(N, bool) or not isinstance(N, (int, np.integer))):
        raise TaskError(f"{path}: the horizon N must be an integer, got {short(N)}")
    prob = _load_path(p, parameters, allow=allow_paths, horizon=None if N is None else int(N))
    if prob.task is None:
        raise FileFormatError(f"{path}: the file has no [task] table; a preset needs one", path=str(path), field="task")
    task = prob.task if delta is None else _with_delta(prob.task, delta, str(path))
    rep = prob.reproduce
    ctx = Context(str(p), p.parent, prob.parameters, 0, allowed_roots(allow_paths))
    _check_reproduce(rep, task, ctx)
    deltas = tuple(rep.get("deltas") or (task.delta,))
    betas = tuple(rep.get("erm_betas") or (1e3, 1e4, 1e5))
    rates = rep.get("paper_rates") or {}
    for key, n in (("miqpcc", len(deltas)), ("erm", len(betas))):
        if rates.get(key) is not None and len(rates[key]) != n:
            raise ctx.fail(f"reproduce.paper_rates.{key}", f"has {len(rates[key])} rates for {n} table entries")
    paper = {"miqpcc": tuple(rates.get("miqpcc") or (None,) * len(deltas)),
             "erm": tuple(rates.get("erm") or (None,) * len(betas)), "ccc": rates.get("ccc")}
    X = list(prob.system.state_names)
    if rep.get("constrained_state") is not None:
        cs = _resolve(rep["constrained_state"], X, "x", "state", "reproduce.constrained_state", ctx)
    else:
        singles = [int(np.flatnonzero(c.a)[0]) for c in task.constraints if np.count_nonzero(c.a) == 1]
        cs = singles[0] if singles else 0
    return Preset(name=str(p.resolve()), system=prob.system, task=task, table_deltas=deltas, paper_rates=paper,
                  erm_betas=betas, ccc_delta_z=float(rep.get("ccc_delta_z", 0.5)),
                  choices={**prob.parameters, **({"dt": prob.dt} if prob.dt is not None else {})},
                  constrained_state=cs, table=rep.get("table") or prob.system.name)


def _check_reproduce(rep: Mapping[str, Any], task: Task, ctx: Context) -> None:
    """Refuse a ``[reproduce]`` table that a run would only trip over later (or would ignore)."""
    loc = "reproduce"
    for key in ("deltas", "erm_betas"):
        if key in rep and not rep[key]:
            raise ctx.fail(f"{loc}.{key}", "is empty; list at least one value, or leave the key out for the default")
    for i, d in enumerate(rep.get("deltas") or ()):
        if not (math.isfinite(d) and 0 < d <= 0.5):
            raise ctx.fail(f"{loc}.deltas#{i + 1}", f"Δ = {d!r} is outside (0, 0.5] (eq. (5c))", TaskError)
    for i, b in enumerate(rep.get("erm_betas") or ()):
        if not (math.isfinite(b) and b > 0):
            raise ctx.fail(f"{loc}.erm_betas#{i + 1}", f"β = {b!r} must be a positive finite weight", TaskError)
    dz = rep.get("ccc_delta_z")
    if dz is not None and not (math.isfinite(dz) and 0 < dz < 1):
        raise ctx.fail(f"{loc}.ccc_delta_z", f"Δ_z = {dz!r} must be in (0, 1)", TaskError)
    for key, vals in (rep.get("paper_rates") or {}).items():
        for i, r in enumerate(vals if isinstance(vals, list) else [vals]):
            if r is not None and not (math.isfinite(r) and 0 <= r <= 1):
                where = f"{loc}.paper_rates.{key}" + (f"#{i + 1}" if isinstance(vals, list) else "")
                raise ctx.fail(where, f"a violation rate is in [0, 1], got {r!r}")


def _with_delta(task: Task, delta: Any, where: str) -> Task:
    try:
        return task.with_delta(delta)
    except SdlcsError as exc:
        exc.args = (f"{where}: {exc}", *exc.args[1:])
        raise
