"""System and task files: an SDLCS and its planning task described in TOML.

A file has up to five parts (``docs/files.md`` is the full reference)::

    format = 1                      # optional: the version of this file format
    [parameters]                    # optional named numbers, usable in expressions
    [system]                        # the SDLCS, eq. (3): continuous (Ac, Bc, Cc, gc + dt) or discrete (A, B, C, g)
    [system.uncertainty]            # W, V, std_C / std_Cc, std_F, std_h and shared draws
    [task]                          # N, x0, Sigma0, Q, R, input box, lambda_u, lambda_wc, M, eps, delta, psi_model
    [[task.constraints]]            # the linear state chance constraints, eq. (9)
    [reproduce]                     # optional: the table of ``sdlcs reproduce`` for this system

The structure (field names, types, required fields) is checked by pydantic models, from
which :func:`json_schema` exports a JSON Schema for editors.  The numbers (shapes, finite
entries, symmetric and semidefinite covariances, non-negative stds) are checked while the
matrices are built, with messages that name the file, the field and, where states,
inputs and contacts are named, the entry by its names.  Every error is one of the classes
of :mod:`sdlcs.errors` or :class:`FileFormatError`; see ``docs/errors.md``.
"""

from __future__ import annotations

import ast
import difflib
import json
import logging
import math
import operator
import re
import tomllib
import typing
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Iterator, Literal, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, WithJsonSchema
from pydantic_core import PydanticCustomError

from sdlcs.errors import ModelError, SdlcsError, ShapeError, TaskError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import ChanceConstraint, Task

if TYPE_CHECKING:  # pragma: no cover
    from sdlcs.model.preset import Preset

__all__ = ["FileFormatError", "Problem", "FILE_FORMAT", "load", "loads", "load_system", "load_task", "load_preset",
           "parameter_names", "is_problem_file", "json_schema", "dumps"]

log = logging.getLogger(__name__)

#: The version of the file format this module reads and writes (the ``format`` key).
FILE_FORMAT = 1
#: Largest horizon a file may ask for (a larger MIQP is far beyond any solver).
MAX_HORIZON = 1_000
#: Largest file read (bytes), for system files and matrix files alike.
MAX_FILE_BYTES = 64 * 2 ** 20
#: Suffixes of matrix files that a matrix field may name.
MATRIX_SUFFIXES = (".npy", ".npz", ".csv", ".txt")
#: Longest expression accepted in a string.
MAX_EXPRESSION = 300
#: Largest magnitude of a finite matrix entry (larger ones overflow the propagation).
MAX_MAGNITUDE = 1e100


class FileFormatError(SdlcsError, ValueError):
    """A system or task file is missing, unreadable, not TOML, or does not follow the format.

    Attributes
    ----------
    path : str or None
        The file.
    field : str or None
        Where in the file, e.g. ``"task.constraints#2.steps"`` (``#k`` counts from 1).
    suggestion : str or None
        For an unknown field, the closest known name.
    """

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None,
                 suggestion: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.field = field
        self.suggestion = suggestion


# --------------------------------------------------------------------------------------------
# Expressions: numbers may be written as arithmetic of [parameters] (and N, Delta in steps/share)
# --------------------------------------------------------------------------------------------

_FUNCS: dict[str, Any] = {"sqrt": math.sqrt, "exp": math.exp, "log": math.log, "sin": math.sin, "cos": math.cos,
                          "tan": math.tan, "abs": abs, "min": min, "max": max}
_CONSTS = {"pi": math.pi, "inf": math.inf}
_RESERVED = {"N", "Delta", "delta", "Δ", *_FUNCS, *_CONSTS}
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.Pow: operator.pow}
_NUM = r"(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_IMPLICIT_NUM = re.compile(rf"(?<![\w.])({_NUM})\s*(?=[^\W\d]|\()")
_IMPLICIT_PAREN = re.compile(r"\)\s*(?=[\w(])")


class _ExprError(Exception):
    pass


def _ev(node: ast.AST, names: Mapping[str, float]) -> float:
    if isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _ExprError(f"{v!r} is not a number")
        return float(v)
    if isinstance(node, ast.Name):
        if node.id in names:
            return float(names[node.id])
        known = sorted(k for k in names if k not in _CONSTS)
        hint = _suggest(node.id, known)
        raise _ExprError(f"unknown name {node.id!r}" + (hint or (f"; known names: {', '.join(known)}" if known else
                                                             "; define it in [parameters]")))
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        out = _BINOPS[type(node.op)](_ev(node.left, names), _ev(node.right, names))
        if isinstance(out, complex):
            raise _ExprError("the result is complex (a negative number to a fractional power)")
        return float(out)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _ev(node.operand, names)
        return -v if isinstance(node.op, ast.USub) else v
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS
            and not node.keywords):
        args = [_ev(a, names) for a in node.args]
        return float(_FUNCS[node.func.id](*args))
    raise _ExprError("only numbers, names, + - * / ** ( ) and " + ", ".join(_FUNCS) + " are allowed")


def evaluate_expression(text: str, names: Mapping[str, float], where: str = "expression") -> float:
    """Evaluate an arithmetic expression such as ``"g*m_p/m_c"`` or ``"Delta/(4N)"``.

    Numbers followed by a name or a parenthesis multiply (``4N`` is ``4*N``).  Only
    arithmetic on numbers and the given names is allowed (no attribute access, no calls
    other than sqrt, exp, log, sin, cos, tan, abs, min, max); ``pi`` and ``inf`` are known.

    Raises
    ------
    FileFormatError
        If the text is not such an expression, or the value is NaN or complex.
    """
    text = str(text)
    if len(text) > MAX_EXPRESSION:
        raise FileFormatError(f"{where}: the expression is longer than {MAX_EXPRESSION} characters", field=where)
    src = _IMPLICIT_PAREN.sub(")*", _IMPLICIT_NUM.sub(r"\1*", text.strip()))
    scope = {**_CONSTS, **names}
    try:
        tree = ast.parse(src, mode="eval")
        val = _ev(tree.body, scope)
    except _ExprError as exc:
        raise FileFormatError(f"{where}: {text!r}: {exc}", field=where) from None
    except (SyntaxError, ValueError, TypeError, ZeroDivisionError, OverflowError, RecursionError, MemoryError) as exc:
        what = {ZeroDivisionError: "divides by zero", OverflowError: "overflows"}.get(type(exc))
        detail = what or f"is not a number or an arithmetic expression ({type(exc).__name__}: {exc})"
        raise FileFormatError(f"{where}: {text!r} {detail}".replace("\n", " "), field=where) from None
    if math.isnan(val):
        raise FileFormatError(f"{where}: {text!r} evaluates to NaN; give a number", field=where)
    return val


# --------------------------------------------------------------------------------------------
# The pydantic models: structure only; numbers are checked when the arrays are built
# --------------------------------------------------------------------------------------------

def _kind(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), f"a {type(v).__name__} value")


def _custom(msg: str) -> PydanticCustomError:
    return PydanticCustomError("sdlcs", "{msg}", {"msg": msg})


def _check_number(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise _custom(f"expected a number or an expression string, got {_kind(v)}")
    return v


def _check_array(v: Any) -> Any:
    if isinstance(v, (int, float, str, list)) and not isinstance(v, bool):
        return v
    if isinstance(v, dict):
        keys = set(v)
        if keys == {"diag"}:
            return v
        if ("file" in keys and keys <= {"file", "key"} and isinstance(v["file"], str)
                and isinstance(v.get("key", ""), str)):
            return v
        raise _custom("a matrix written as a table is either { diag = [...] } or { file = \"name.npz\", key = \"A\" }, "
                      f"got the keys {sorted(keys)}")
    raise _custom("expected numbers: a list (of rows), a number, { diag = [...] }, or a file name such as "
                  f"\"A.npy\" / \"A.csv\", got {_kind(v)}")


def _check_steps(v: Any) -> Any:
    if isinstance(v, bool):
        raise _custom("expected steps such as \"0..N-1\", \"N\", 3 or [0, 5, 10], got a boolean")
    if isinstance(v, (int, str)):
        return v
    if isinstance(v, list) and all(isinstance(k, int) and not isinstance(k, bool) for k in v):
        return v
    raise _custom(f"expected steps such as \"0..N-1\", \"N\", 3 or [0, 5, 10] (integers), got {_kind(v)}")


def _check_row(v: Any) -> Any:
    if isinstance(v, dict):
        for k, c in v.items():
            if isinstance(c, bool) or not isinstance(c, (int, float, str)):
                raise _custom(f"the coefficient of {k!r} must be a number, got {_kind(c)}")
        return v
    return _check_array(v)


_NUMBER_SCHEMA = {"anyOf": [{"type": "number"}, {"type": "string", "description": "an arithmetic expression of "
                                                                                   "[parameters], e.g. \"g*m/k\""}]}
_ENTRY_SCHEMA = _NUMBER_SCHEMA
_ARRAY_SCHEMA = {"anyOf": [
    {"type": "number", "description": "a scalar (Q, R, W, V, Sigma0: times the identity; other matrices: every entry)"},
    {"type": "string", "description": "a matrix file (.npy, .npz, .csv, .txt) relative to this file, or an expression"},
    {"type": "array", "items": {"anyOf": [*_NUMBER_SCHEMA["anyOf"], {"type": "array", "items": _ENTRY_SCHEMA}]},
     "description": "rows of numbers, or one list of numbers for a vector"},
    {"type": "object", "properties": {"diag": {"type": "array", "items": _ENTRY_SCHEMA}}, "required": ["diag"],
     "additionalProperties": False},
    {"type": "object", "properties": {"file": {"type": "string"}, "key": {"type": "string"}}, "required": ["file"],
     "additionalProperties": False},
]}
_STEPS_SCHEMA = {"anyOf": [{"type": "integer"}, {"type": "array", "items": {"type": "integer"}},
                           {"type": "string", "description": "ranges like \"0..N-1\", \"N\", \"1..N, 0\" or \"all\""}]}
_ROW_SCHEMA = {"anyOf": [*_ARRAY_SCHEMA["anyOf"][1:3],
                         {"type": "object", "additionalProperties": _NUMBER_SCHEMA,
                          "description": "coefficients by state name, e.g. { position = 1, velocity = 0.5 }"}]}

Number = Annotated[Any, BeforeValidator(_check_number), WithJsonSchema(_NUMBER_SCHEMA)]
ArrayLike = Annotated[Any, BeforeValidator(_check_array), WithJsonSchema(_ARRAY_SCHEMA)]
Steps = Annotated[Any, BeforeValidator(_check_steps), WithJsonSchema(_STEPS_SCHEMA)]
RowLike = Annotated[Any, BeforeValidator(_check_row), WithJsonSchema(_ROW_SCHEMA)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class UncertaintyModel(_Model):
    """``[system.uncertainty]``: the Gaussian noise and parameter uncertainty of eq. (3)."""

    W: ArrayLike | None = Field(None, description="covariance of the additive state noise w_k (nx×nx, discrete time)")
    V: ArrayLike | None = Field(None, description="covariance of the additive contact noise v_k (nc×nc)")
    std_C: ArrayLike | None = Field(None, description="std of each entry of the discrete C (nx×nc)")
    std_Cc: ArrayLike | None = Field(None, description="std of each entry of the continuous Cc (nx×nc), scaled by dt")
    std_F: ArrayLike | None = Field(None, description="std of each entry of F (nc×nc)")
    std_h: ArrayLike | None = Field(None, description="std of each entry of h (nc)")
    shared: list[list[str]] = Field(default_factory=list, description="groups of entries driven by one draw, "
                                                                      "e.g. [[\"F[1,1]\", \"F[2,2]\"]]")


class SystemModel(_Model):
    """``[system]``: the SDLCS of eq. (3)."""

    file: str | None = Field(None, description="take the [system] of another file (relative path); no other keys")
    name: str | None = Field(None, description="a short name of the system")
    description: str | None = None
    states: list[str] | None = Field(None, description="names of the states (nx of them)")
    inputs: list[str] | None = Field(None, description="names of the inputs (nu of them)")
    contacts: list[str] | None = Field(None, description="names of the contacts (nc of them)")
    dt: Number | None = Field(None, description="time step (s); required with Ac, Bc, Cc")
    A: ArrayLike | None = Field(None, description="discrete-time A (nx×nx)")
    B: ArrayLike | None = Field(None, description="discrete-time B (nx×nu)")
    C: ArrayLike | None = Field(None, description="discrete-time C (nx×nc)")
    g: ArrayLike | None = Field(None, description="discrete-time affine term g (nx), default 0")
    Ac: ArrayLike | None = Field(None, description="continuous-time A: A = I + dt·Ac")
    Bc: ArrayLike | None = Field(None, description="continuous-time B: B = dt·Bc")
    Cc: ArrayLike | None = Field(None, description="continuous-time C: C = dt·Cc")
    gc: ArrayLike | None = Field(None, description="continuous-time g: g = dt·gc, default 0")
    D: ArrayLike | None = Field(None, description="contact rows D (nc×nx)")
    E: ArrayLike | None = Field(None, description="contact rows E (nc×nu), default 0")
    F: ArrayLike | None = Field(None, description="contact rows F (nc×nc)")
    h: ArrayLike | None = Field(None, description="contact offsets h (nc), default 0")
    uncertainty: UncertaintyModel | None = None


class ConstraintModel(_Model):
    """``[[task.constraints]]``: ``Pr(ge <= a'x_k <= le) >= 1 - share`` at each step k, eq. (9)."""

    name: str | None = Field(None, description="used in tables, plots and errors (default: the row)")
    row: str | None = Field(None, description="a state by name, or x1, x2, ... (1-based)")
    a: RowLike | None = Field(None, description="a general row: [a1, ..., anx] or { state = coefficient }")
    le: Number | None = Field(None, description="upper bound: a'x <= le")
    ge: Number | None = Field(None, description="lower bound: a'x >= ge")
    b: Number | None = Field(None, description="same as le (the a'x <= b form)")
    steps: Steps = Field("0..N", description="the steps k where it holds, e.g. \"0..N-1\", \"N\", [0, 5]")
    share: Number | None = Field(None, description="risk of one step, e.g. \"Delta/(4N)\" (a number is a fraction "
                                                   "of Δ); default: an even split of what is left of Δ/2")


class TaskModel(_Model):
    """``[task]``: the chance-constrained planning task, problem (5)/(14)."""

    description: str | None = None
    N: int = Field(description=f"horizon (number of steps), 1..{MAX_HORIZON}")
    x0: ArrayLike = Field(description="mean of the initial state (nx)")
    Sigma0: ArrayLike | None = Field(None, description="covariance of x0 (nx×nx), default 0")
    Q: ArrayLike | None = Field(None, description="state cost weight, Q = Q' >= 0, default 0")
    R: ArrayLike = Field(description="input cost weight, R = R' > 0")
    delta: Number = Field(0.1, description="joint violation budget Δ in (0, 0.5], eq. (5c)")
    eps: Number = Field(1e-3, description="complementarity relaxation ε > 0, eq. (12)")
    M: Number = Field(100.0, description="big-M of eq. (14g)-(14i), at least lambda_u")
    lambda_u: ArrayLike = Field(100.0, description="upper bound of λ (nc or a number), eq. (14d)")
    lambda_wc: ArrayLike | None = Field(None, description="worst-case λ for propagation, eq. (13); default lambda_u")
    u_min: ArrayLike = Field(-math.inf, description="input lower bounds (nu or a number), may be -inf")
    u_max: ArrayLike = Field(math.inf, description="input upper bounds (nu or a number), may be inf")
    psi_model: Literal["state", "param", "full"] = Field("full", description="sources of ψ, the std of y")
    comp_share: Number | None = Field(None, description="risk of one complementarity pair as a fraction of Δ; "
                                                        "default 1/(2 N nc)")
    constraints: list[ConstraintModel] = Field(default_factory=list)


class PaperRatesModel(_Model):
    """``[reproduce.paper_rates]``: reference violation rates to print beside ours."""

    miqpcc: list[float | None] | None = None
    erm: list[float | None] | None = None
    ccc: float | None = None


class ReproduceModel(_Model):
    """``[reproduce]``: what ``sdlcs reproduce --systems FILE`` runs."""

    deltas: list[float] | None = Field(None, description="the Δ of the table (default: the task's Δ)")
    erm_betas: list[float] | None = Field(None, description="ERM weights β (default 1e3, 1e4, 1e5)")
    ccc_delta_z: float | None = Field(None, description="Δ_z of the [14] baseline (default 0.5)")
    constrained_state: str | None = Field(None, description="the state shown in the sample figure")
    table: str | None = Field(None, description="title of the table")
    paper_rates: PaperRatesModel | None = None


class ProblemFile(_Model):
    """An sdlcs system/task file."""

    model_config = ConfigDict(extra="forbid", strict=True, title="sdlcs system and task file")

    format: int | None = Field(None, description=f"file format version (this sdlcs reads {FILE_FORMAT})")
    name: str | None = None
    description: str | None = None
    parameters: dict[str, Number] = Field(default_factory=dict, description="named numbers usable in expressions")
    system: SystemModel | None = None
    task: TaskModel | None = None
    reproduce: ReproduceModel | None = None


def json_schema() -> dict[str, Any]:
    """The JSON Schema of the file format (``sdlcs schema``), for editors such as taplo."""
    schema = _drop_null(ProblemFile.model_json_schema())
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


def _drop_null(node: Any) -> Any:
    """TOML has no null: drop ``{"type": "null"}`` alternatives and ``"default": null``."""
    if isinstance(node, list):
        return [_drop_null(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {k: _drop_null(v) for k, v in node.items() if not (k == "default" and v is None)}
    if "anyOf" in out:
        alts = [a for a in out["anyOf"] if a != {"type": "null"}]
        if len(alts) == 1:
            del out["anyOf"]
            out = {**alts[0], **out}
        else:
            out["anyOf"] = alts
    return out


# --------------------------------------------------------------------------------------------
# Reading and error translation
# --------------------------------------------------------------------------------------------

_SYNONYMS = {"epsilon": "eps", "ε": "eps", "Δ": "delta", "Delta": "delta", "horizon": "N", "T": "N",
             "sigma0": "Sigma0", "Σ0": "Sigma0", "cov0": "Sigma0", "λ_u": "lambda_u", "lambda_max": "lambda_u",
             "λ_wc": "lambda_wc", "lo": "ge", "lower": "ge", "min": "ge", "hi": "le", "upper": "le", "max": "le",
             "noise": "uncertainty", "ψ": "psi_model", "psi": "psi_model", "bigM": "M", "big_M": "M",
             "constraint": "constraints", "chance_constraints": "constraints", "params": "parameters",
             "umin": "u_min", "umax": "u_max", "state_names": "states", "input_names": "inputs",
             "contact_names": "contacts", "step": "steps", "risk": "share", "version": "format"}


def _suggest(key: str, known: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest known name, or ``""``."""
    known = list(known)
    if not known:
        return ""
    target = _SYNONYMS.get(key)
    if target in known:
        return f"; did you mean {target!r}?"
    lower = {k.lower(): k for k in known}
    if key.lower() in lower:
        return f"; did you mean {lower[key.lower()]!r}?"
    close = difflib.get_close_matches(key.lower(), list(lower), n=1, cutoff=0.6)
    if close:
        return f"; did you mean {lower[close[0]]!r}?"
    return ""


def _model_at(loc: Sequence[Any]) -> type[BaseModel] | None:
    model: type[BaseModel] | None = ProblemFile
    for part in loc:
        if model is None:
            return None
        if isinstance(part, int):
            continue
        f = model.model_fields.get(str(part))
        if f is None:
            return None
        model = _find_model(f.annotation)
    return model


def _find_model(ann: Any) -> type[BaseModel] | None:
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in typing.get_args(ann):
        m = _find_model(arg)
        if m is not None:
            return m
    return None


def _fmt_loc(loc: Sequence[Any]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"#{part + 1}"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


_EXPECTED = {"float_type": "a number", "int_type": "an integer", "string_type": "a string", "list_type": "an array",
             "model_type": "a table", "dict_type": "a table", "bool_type": "a boolean",
             "model_attributes_type": "a table"}


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _translate(exc: ValidationError, where: str, path: str | None) -> FileFormatError:
    errs = exc.errors(include_url=False)
    msgs: list[str] = []
    first_field, first_hint = None, None
    for e in errs[:3]:
        loc = tuple(e["loc"])
        t = e["type"]
        hint = None
        if t == "extra_forbidden":
            key = str(loc[-1])
            model = _model_at(loc[:-1])
            known = list(model.model_fields) if model is not None else []
            hint = _suggest(key, known)
            where_ = _fmt_loc(loc[:-1])
            section = "at the top level" if not loc[:-1] else f"in [{where_}]"
            msg = (f"{_fmt_loc(loc)}: unknown field {key!r} {section}{hint or ''}"
                   + ("" if hint else f" (the fields are: {', '.join(known)})" if known else ""))
            hint = hint[len("; did you mean "):-1].strip("'") if hint else None
        elif t == "missing":
            msg = f"{_fmt_loc(loc)}: required field is missing"
        elif t == "sdlcs":
            msg = f"{_fmt_loc(loc)}: {e['ctx']['msg']}"
        elif t in _EXPECTED:
            msg = f"{_fmt_loc(loc)}: expected {_EXPECTED[t]}, got {_kind(e.get('input'))} {_short(e.get('input'))}"
        elif t == "literal_error":
            inp = e.get("input")
            extra = _suggest(str(inp), list(typing.get_args(TaskModel.model_fields["psi_model"].annotation))) \
                if isinstance(inp, str) else ""
            msg = f"{_fmt_loc(loc)}: {e['msg']}, got {_short(inp)}{extra}"
        else:
            msg = f"{_fmt_loc(loc)}: {e['msg']}"
        if first_field is None:
            first_field, first_hint = _fmt_loc(loc), hint
        msgs.append(msg)
    more = f" (and {len(errs) - 3} more)" if len(errs) > 3 else ""
    return FileFormatError(f"{where}" + "; ".join(msgs) + more, path=path, field=first_field, suggestion=first_hint)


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


def _parse(text: str, where: str, path: str | None) -> ProblemFile:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{where}not valid TOML: {exc} (is the file truncated, or a quote or bracket "
                              "missing?)", path=path) from None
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
        raise _translate(exc, where, path) from None
    except RecursionError:
        raise FileFormatError(f"{where}the file is nested too deeply", path=path) from None


# --------------------------------------------------------------------------------------------
# Building arrays
# --------------------------------------------------------------------------------------------

@dataclass
class _Ctx:
    """Where we are: the file (for messages), its folder (for matrix files) and the names in scope."""

    path: str | None
    base: Path
    names: dict[str, float]
    depth: int = 0

    @property
    def prefix(self) -> str:
        return f"{self.path}: " if self.path else ""

    def where(self, loc: str) -> str:
        return f"{self.prefix}{loc}"

    def fail(self, loc: str, msg: str, error: type[Exception] = FileFormatError) -> Exception:
        text = f"{self.where(loc)}: {msg}"
        if error is FileFormatError:
            return FileFormatError(text, path=self.path, field=loc)
        exc = error(text)
        setattr(exc, "path", self.path)
        setattr(exc, "field", loc)
        return exc


def _scalar(v: Any, loc: str, ctx: _Ctx) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ctx.fail(loc, f"expected a number, got {_kind(v)} {_short(v)}")
    if isinstance(v, str):
        return evaluate_expression(v, ctx.names, ctx.where(loc))
    try:
        return float(v)
    except OverflowError:
        raise ctx.fail(loc, f"the integer {_short(v)} is too large for a float") from None


def _load_matrix_file(name: str, key: str | None, loc: str, ctx: _Ctx) -> np.ndarray:
    p = Path(name)
    if not p.is_absolute():
        p = ctx.base / p
    rel = f"(looked for {p}; paths are relative to the folder of the file)"
    if not p.is_file():
        raise ctx.fail(loc, f"matrix file {name!r} not found {rel}")
    suffix = p.suffix.lower()
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise ctx.fail(loc, f"matrix file {name!r} is larger than {MAX_FILE_BYTES >> 20} MB")
        if suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                keys = list(z.files)
                if key is None:
                    if len(keys) != 1:
                        raise ctx.fail(loc, f"{name!r} holds the arrays {keys}; say which with "
                                            f"{{ file = {json.dumps(name)}, key = \"...\" }}")
                    key = keys[0]
                if key not in keys:
                    raise ctx.fail(loc, f"{name!r} has no array {key!r}; it holds {keys}")
                arr = z[key]
        elif suffix in (".csv", ".txt"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                arr = np.loadtxt(p, delimiter="," if suffix == ".csv" else None, comments="#", dtype=float, ndmin=1)
        else:
            raise ctx.fail(loc, f"matrix file {name!r}: use .npy, .npz, .csv or .txt")
    except SdlcsError:
        raise
    except Exception as exc:  # numpy raises many kinds for corrupt files
        detail = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        raise ctx.fail(loc, f"cannot read matrix file {name!r}: {detail}") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "iuf":
        kind = getattr(arr, "dtype", type(arr))
        raise ctx.fail(loc, f"matrix file {name!r} holds {kind} values; it must hold real numbers")
    if arr.ndim > 2:
        raise ctx.fail(loc, f"matrix file {name!r} holds a {arr.ndim}-D array of shape {arr.shape}; give a matrix "
                            "or a vector", ShapeError)
    return np.atleast_1d(np.asarray(arr, dtype=float))


def _raw_array(spec: Any, loc: str, ctx: _Ctx) -> np.ndarray:
    """The array a matrix field describes, before its shape is checked (0-, 1- or 2-D)."""
    if isinstance(spec, bool):
        raise ctx.fail(loc, "expected a matrix, got a boolean")
    if isinstance(spec, (int, float)):
        return np.array(_scalar(spec, loc, ctx))
    if isinstance(spec, str):
        if spec.strip().lower().endswith(MATRIX_SUFFIXES):
            return _load_matrix_file(spec.strip(), None, loc, ctx)
        return np.array(_scalar(spec, loc, ctx))
    if isinstance(spec, dict):
        if "file" in spec:
            return _load_matrix_file(str(spec["file"]), spec.get("key"), loc, ctx)
        v = _raw_array(spec.get("diag"), f"{loc}.diag", ctx)
        if v.ndim > 1:
            raise ctx.fail(f"{loc}.diag", f"expected a list of numbers, got a {v.shape[0]}×{v.shape[1]} matrix",
                           ShapeError)
        return np.diag(np.atleast_1d(v))
    if isinstance(spec, list):
        if not spec:
            return np.zeros((0,))
        if all(not isinstance(e, list) for e in spec):
            return np.array([_scalar(e, f"{loc}[{i + 1}]", ctx) for i, e in enumerate(spec)], dtype=float)
        if not all(isinstance(e, list) for e in spec):
            raise ctx.fail(loc, "mixes numbers and rows; write a matrix as a list of rows [[...], [...]]", ShapeError)
        lengths = [len(r) for r in spec]
        if len(set(lengths)) != 1:
            i = next(i for i, n in enumerate(lengths) if n != lengths[0])
            raise ctx.fail(loc, f"rows have different lengths: row 1 has {lengths[0]} entries, row {i + 1} has "
                                f"{lengths[i]}", ShapeError)
        out = np.empty((len(spec), lengths[0]))
        for i, r in enumerate(spec):
            for j, e in enumerate(r):
                if isinstance(e, list):
                    raise ctx.fail(loc, "is nested deeper than a matrix (a list of rows of numbers)", ShapeError)
                out[i, j] = _scalar(e, f"{loc}[{i + 1},{j + 1}]", ctx)
        return out
    raise ctx.fail(loc, f"expected a matrix, got {_kind(spec)}")


def _names_desc(names: Sequence[str], what: str) -> str:
    shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
    return f"one per {what}: {shown}" if names else f"no {what}s"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _shape_desc(arr: np.ndarray) -> str:
    if arr.ndim == 0:
        return "a number"
    if arr.ndim == 1:
        return f"a list of {arr.shape[0]} numbers"
    return f"a {arr.shape[0]}×{arr.shape[1]} matrix"


def _entry(loc: str, idx: tuple[int, ...], axes: Sequence[Sequence[str]]) -> str:
    return f"{loc}[{', '.join(str(axes[d][i]) for d, i in enumerate(idx))}]"


def _check_entries(arr: np.ndarray, loc: str, ctx: _Ctx, axes: Sequence[Sequence[str]], error: type[Exception],
                   allow_inf: bool = False) -> None:
    """Every entry finite (or ±inf where ``allow_inf``) and at most :data:`MAX_MAGNITUDE` in size."""
    bad = np.isnan(arr) | (np.abs(np.nan_to_num(arr, posinf=0.0, neginf=0.0)) > MAX_MAGNITUDE)
    if not allow_inf:
        bad |= np.isinf(arr)
    if not bad.any():
        return
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    label = _entry(loc, idx, axes) if arr.ndim and axes else loc
    v = arr[idx]
    if np.isnan(v):
        why = "every entry must be a number" + (" or ±inf" if allow_inf else " (no NaN)")
    elif np.isinf(v):
        why = "every entry must be a finite number (no ±inf)"
    else:
        why = f"entries larger than {MAX_MAGNITUDE:g} in size are refused (check the units)"
    raise ctx.fail(label, f"is {float(v)!r}; {why}", error)


def _matrix(spec: Any, loc: str, ctx: _Ctx, rows: Sequence[str], cols: Sequence[str], rwhat: str, cwhat: str, *,
            identity: bool = False, error: type[Exception] = ShapeError, raw: np.ndarray | None = None) -> np.ndarray:
    """A (len(rows), len(cols)) matrix; a number means c·I if ``identity`` else every entry."""
    r, c = len(rows), len(cols)
    arr = _raw_array(spec, loc, ctx) if raw is None else raw
    if arr.ndim == 0:
        arr = float(arr) * np.eye(r) if identity else np.full((r, c), float(arr))
    elif arr.ndim == 1:
        if identity and arr.size == r:
            arr = np.diag(arr)
        elif (r == 1 or c == 1) and arr.size == r * c:
            arr = arr.reshape(r, c)
    if arr.shape != (r, c):
        alt = " (or a number c for c·I, or a list for the diagonal)" if identity else ""
        raise ctx.fail(loc, f"must be {r}×{c}{alt}: {_plural(r, 'row')} ({_names_desc(rows, rwhat)}) and "
                            f"{_plural(c, 'column')} ({_names_desc(cols, cwhat)}); got {_shape_desc(arr)}", error)
    _check_entries(arr, loc, ctx, (rows, cols), error if error is not ShapeError else ModelError)
    return arr


def _vector(spec: Any, loc: str, ctx: _Ctx, names: Sequence[str], what: str, *, error: type[Exception] = ShapeError,
            allow_inf: bool = False, keep_scalar: bool = False) -> np.ndarray | float:
    arr = _raw_array(spec, loc, ctx)
    if arr.ndim == 0:
        val = float(arr)
        _check_entries(np.array(val), loc, ctx, (), error if error is not ShapeError else ModelError, allow_inf)
        return val if keep_scalar else np.full(len(names), val)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.shape != (len(names),):
        raise ctx.fail(loc, f"must be a list of {len(names)} numbers ({_names_desc(names, what)}) or one number; got "
                            f"{_shape_desc(arr)}", error)
    _check_entries(arr, loc, ctx, (names,), error if error is not ShapeError else ModelError, allow_inf)
    return arr


def _psd(arr: np.ndarray, loc: str, ctx: _Ctx, names: Sequence[str], error: type[Exception],
         definite: bool = False) -> None:
    """Symmetric and positive semidefinite (definite), with the entries named."""
    if not arr.size:
        return
    if not np.any(arr):
        if definite:
            raise ctx.fail(loc, "must be positive definite (eq. (14): R = R' > 0), but it is zero; give every "
                                "input a positive weight", error)
        return
    scale = float(np.abs(arr).max())
    asym = np.abs(arr / scale - arr.T / scale)
    if float(asym.max()) > 1e-9:
        i, j = (int(v) for v in np.unravel_index(np.argmax(asym), arr.shape))
        raise ctx.fail(loc, f"must be symmetric, but {_entry(loc, (i, j), (names, names))} = {float(arr[i, j])!r} and "
                            f"{_entry(loc, (j, i), (names, names))} = {float(arr[j, i])!r}; a covariance or weight is "
                            "symmetric (use (M + M')/2 or fix the entry)", error)
    s = arr / scale
    try:
        lam = float(np.linalg.eigvalsh(0.5 * (s + s.T)).min()) * scale
    except np.linalg.LinAlgError:
        raise ctx.fail(loc, "its eigenvalues cannot be computed; check the entries", error) from None
    lam = 0.0 if abs(lam) <= 1e-14 * scale else lam
    if lam < -1e-10 * scale:
        raise ctx.fail(loc, f"must be positive semidefinite, but its smallest eigenvalue is {lam:.3g}; a covariance or "
                            "cost weight cannot have negative eigenvalues (check the signs of the off-diagonal "
                            "entries)", error)
    if definite and lam <= 0.0:
        raise ctx.fail(loc, f"must be positive definite (eq. (14): R = R' > 0), but its smallest eigenvalue is "
                            f"{lam:.3g}; give every input a positive weight", error)


def _nonneg(arr: np.ndarray, loc: str, ctx: _Ctx, axes: Sequence[Sequence[str]]) -> None:
    if (arr < 0).any():
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise ctx.fail(_entry(loc, idx, axes), f"is {float(arr[idx])!r}, negative; a standard deviation is >= 0",
                       ModelError)


@contextmanager
def _located(ctx: _Ctx, loc: str | None = None) -> Iterator[None]:
    """Prefix the file (and the field ``loc``) to errors raised by the model classes."""
    try:
        yield
    except SdlcsError as exc:
        prefix = f"{ctx.where(loc)}: " if loc else ctx.prefix
        if prefix and not str(exc).startswith(prefix):
            exc.args = (f"{prefix}{exc}", *exc.args[1:])
        if getattr(exc, "path", None) is None:
            setattr(exc, "path", ctx.path)
        if loc and getattr(exc, "field", None) is None:
            setattr(exc, "field", loc)
        raise


# --------------------------------------------------------------------------------------------
# The parts of a file
# --------------------------------------------------------------------------------------------

_NAME_RE = re.compile(r"^[^\W\d]\w*$")


def _parameters(raw: Mapping[str, Any], overrides: Mapping[str, Any], ctx: _Ctx) -> dict[str, float]:
    unknown = [k for k in overrides if k not in raw]
    if unknown:
        k = unknown[0]
        hint = _suggest(k, list(raw))
        known = f"; the file's parameters are {', '.join(raw)}" if raw else "; the file has no [parameters]"
        raise ctx.fail("parameters", f"no parameter {k!r} to override{hint or known}", FileFormatError)
    out: dict[str, float] = {}
    for k, v in raw.items():
        loc = f"parameters.{k}"
        if not _NAME_RE.match(k) or k in _RESERVED:
            raise ctx.fail(loc, f"{k!r} cannot be a parameter name: use letters, digits and _ (not starting with a "
                                f"digit), and none of {', '.join(sorted(_RESERVED))}")
        if k in overrides:
            ov = overrides[k]
            if isinstance(ov, bool) or not isinstance(ov, (int, float, str)):
                raise ctx.fail(loc, f"the override must be a number, got {_kind(ov)} {_short(ov)}", TaskError)
            v = ov
        sub = _Ctx(ctx.path, ctx.base, dict(out))
        val = _scalar(v, loc, sub)
        out[k] = val
    return out


def _names(given: list[str] | None, n: int | None, loc: str, prefix: str, ctx: _Ctx) -> list[str] | None:
    if given is None:
        return None if n is None else [f"{prefix}{i + 1}" for i in range(n)]
    for i, s in enumerate(given):
        if not s.strip() or any(ch in s for ch in ",[]"):
            raise ctx.fail(f"{loc}#{i + 1}", f"{s!r} is not a usable name: it must be non-empty and must not contain "
                                             "',', '[' or ']'", ModelError)
    dup = [s for s in given if given.count(s) > 1]
    if dup:
        raise ctx.fail(loc, f"the name {dup[0]!r} appears twice; names must be unique", ModelError)
    return list(given)


def _resolve(tok: str, names: Sequence[str], prefix: str, what: str, loc: str, ctx: _Ctx) -> int:
    tok = tok.strip()
    if tok in names:
        return list(names).index(tok)
    m = re.fullmatch(rf"(?:{prefix})?([+-]?\d+)", tok)
    if m:
        k = int(m.group(1))
        if 1 <= k <= len(names):
            return k - 1
        raise ctx.fail(loc, f"{tok!r}: there is no {what} {k}; {what}s are numbered 1..{len(names)}", ModelError)
    hint = _suggest(tok, names)
    raise ctx.fail(loc, f"no {what} named {tok!r}{hint or ''}; the {what}s are {', '.join(names)} (or {prefix}1.."
                        f"{prefix}{len(names)})", ModelError)


_ENTRY_RE = re.compile(r"^\s*(Cc|C|F|h)\s*\[([^\[\]]*)\]\s*$")


def _shared(groups: list[list[str]], ctx: _Ctx, states: Sequence[str], contacts: Sequence[str]) -> list[list[tuple]]:
    out = []
    for gi, group in enumerate(groups):
        entries = []
        for ei, text in enumerate(group):
            loc = f"system.uncertainty.shared#{gi + 1}#{ei + 1}"
            m = _ENTRY_RE.match(text)
            if not m:
                raise ctx.fail(loc, f"{text!r} is not an entry; write \"F[1,1]\", \"C[x2, wall]\" or \"h[2]\" "
                                    "(1-based indices or names)", ModelError)
            mat = "C" if m.group(1) == "Cc" else m.group(1)
            toks = m.group(2).split(",")
            axes = {"C": [(states, "x", "state"), (contacts, "lambda", "contact")],
                    "F": [(contacts, "lambda", "contact")] * 2, "h": [(contacts, "lambda", "contact")]}[mat]
            if len(toks) != len(axes):
                raise ctx.fail(loc, f"{text!r}: {mat} needs {len(axes)} index(es)", ModelError)
            idx = tuple(_resolve(t, ax[0], ax[1], ax[2], loc, ctx) for t, ax in zip(toks, axes))
            entries.append((mat, *idx))
        out.append(entries)
    return out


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
    """

    system: SDLCS
    task: Task | None
    path: str | None = None
    dt: float | None = None
    parameters: dict[str, float] = field(default_factory=dict)
    reproduce: dict[str, Any] = field(default_factory=dict)
    name: str = ""
    description: str = ""

    def __repr__(self) -> str:
        task = "no task" if self.task is None else f"N={self.task.N}, Δ={self.task.delta:g}"
        return f"Problem({self.system!r}, {task}, path={self.path!r})"


_DISCRETE = ("A", "B", "C", "g")
_CONTINUOUS = ("Ac", "Bc", "Cc", "gc")


def _build_system(sm: SystemModel, ctx: _Ctx, default_name: str) -> tuple[SDLCS, float | None]:
    if sm.file is not None:
        others = [k for k in sm.model_fields_set if k != "file"]
        if others:
            raise ctx.fail("system", f"with file = {sm.file!r} the [system] table takes the system from that file and "
                                     f"has no other keys; remove {', '.join(sorted(others))}")
        if ctx.depth >= 4:
            raise ctx.fail("system.file", "files include each other too deeply (a cycle?)")
        p = Path(sm.file)
        p = p if p.is_absolute() else ctx.base / p
        prob = _load_path(p, {}, depth=ctx.depth + 1, need_system=True)
        return prob.system, prob.dt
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
        dt = _scalar(sm.dt, "system.dt", ctx)
        if not (math.isfinite(dt) and dt > 0):
            raise ctx.fail("system.dt", f"must be a positive time step in seconds, got {dt!r}", ModelError)
    if continuous and dt is None:
        raise ctx.fail("system.dt", "continuous-time matrices (Ac, Bc, Cc) need the time step dt "
                                    "(A = I + dt·Ac, B = dt·Bc, C = dt·Cc, g = dt·gc)", FileFormatError)
    u = sm.uncertainty or UncertaintyModel()
    # sizes: from the names, else from A, B, C
    rawA = _raw_array(getattr(sm, nA), f"system.{nA}", ctx)
    rawB = _raw_array(getattr(sm, nB), f"system.{nB}", ctx)
    rawC = _raw_array(getattr(sm, nC), f"system.{nC}", ctx)
    nx = len(sm.states) if sm.states is not None else (rawA.shape[0] if rawA.ndim == 2 else None)
    if nx is None:
        raise ctx.fail(f"system.{nA}", f"cannot tell the number of states from {_shape_desc(rawA)}: give {nA} as a "
                                       "full nx×nx matrix or list the states", ShapeError)
    if nx == 0:
        raise ctx.fail("system", "needs at least one state", ModelError)
    nu = len(sm.inputs) if sm.inputs is not None else (
        rawB.shape[1] if rawB.ndim == 2 else 1 if rawB.ndim == 1 and rawB.size == nx else None)
    if nu is None:
        raise ctx.fail(f"system.{nB}", f"cannot tell the number of inputs from {_shape_desc(rawB)}: give {nB} as an "
                                       f"{nx}×nu matrix or list the inputs", ShapeError)
    if nu == 0:
        raise ctx.fail("system", "needs at least one input (there is nothing to plan without one)", ModelError)
    nc = len(sm.contacts) if sm.contacts is not None else (
        rawC.shape[1] if rawC.ndim == 2 else 1 if rawC.ndim == 1 and rawC.size == nx else None)
    if nc is None:
        raise ctx.fail(f"system.{nC}", f"cannot tell the number of contacts from {_shape_desc(rawC)}: give {nC} as an "
                                       f"{nx}×nc matrix or list the contacts", ShapeError)
    if nc == 0:
        raise ctx.fail("system", "needs at least one contact (an LCS without contacts is a linear system)", ModelError)
    X = _names(sm.states, nx, "system.states", "x", ctx)
    U = _names(sm.inputs, nu, "system.inputs", "u", ctx)
    L = _names(sm.contacts, nc, "system.contacts", "lambda", ctx)
    assert X is not None and U is not None and L is not None
    if sm.states is None and rawA.ndim == 2 and rawA.shape[0] != rawA.shape[1]:
        raise ctx.fail(f"system.{nA}", f"must be square (nx×nx), got {_shape_desc(rawA)}; {nA} maps x_k to x_(k+1)",
                       ShapeError)
    A = _matrix(None, f"system.{nA}", ctx, X, X, "state", "state", raw=rawA)
    B = _matrix(None, f"system.{nB}", ctx, X, U, "state", "input", raw=rawB)
    C = _matrix(None, f"system.{nC}", ctx, X, L, "state", "contact", raw=rawC)
    g = _vector(0.0 if getattr(sm, ng) is None else getattr(sm, ng), f"system.{ng}", ctx, X, "state")
    D = _matrix(sm.D, "system.D", ctx, L, X, "contact", "state")
    E = _matrix(0.0 if sm.E is None else sm.E, "system.E", ctx, L, U, "contact", "input")
    F = _matrix(sm.F, "system.F", ctx, L, L, "contact", "contact")
    h = _vector(0.0 if sm.h is None else sm.h, "system.h", ctx, L, "contact")
    loc = "system.uncertainty"
    kw: dict[str, Any] = {}
    for nm, names, what in (("W", X, "state"), ("V", L, "contact")):
        spec = getattr(u, nm)
        if spec is not None:
            arr = _matrix(spec, f"{loc}.{nm}", ctx, names, names, what, what, identity=True)
            _psd(arr, f"{loc}.{nm}", ctx, names, ModelError)
            kw[nm] = arr
    if u.std_C is not None and u.std_Cc is not None:
        raise ctx.fail(loc, "give std_C (discrete C) or std_Cc (continuous Cc, scaled by dt), not both", ModelError)
    if u.std_Cc is not None and not continuous:
        raise ctx.fail(f"{loc}.std_Cc", "is the std of the continuous-time Cc; with discrete A, B, C use std_C",
                       ModelError)
    std_Cc = None
    for nm, spec in (("std_C", u.std_C), ("std_Cc", u.std_Cc)):
        if spec is not None:
            arr = _matrix(spec, f"{loc}.{nm}", ctx, X, L, "state", "contact")
            _nonneg(arr, f"{loc}.{nm}", ctx, (X, L))
            if nm == "std_C":
                kw["std_C"] = arr
            else:
                std_Cc = arr
    if u.std_F is not None:
        arr = _matrix(u.std_F, f"{loc}.std_F", ctx, L, L, "contact", "contact")
        _nonneg(arr, f"{loc}.std_F", ctx, (L, L))
        kw["std_F"] = arr
    if u.std_h is not None:
        arr = np.asarray(_vector(u.std_h, f"{loc}.std_h", ctx, L, "contact"))
        _nonneg(arr, f"{loc}.std_h", ctx, (L,))
        kw["std_h"] = arr
    if u.shared:
        kw["shared"] = _shared(u.shared, ctx, X, L)
    name = sm.name or default_name
    with _located(ctx):
        if continuous:
            assert dt is not None
            system = SDLCS.from_continuous(A, B, C, g, D, E, F, h, dt, std_Cc=std_Cc, state_names=X, input_names=U,
                                           contact_names=L, name=name, **kw)
        else:
            system = SDLCS(A=A, B=B, C=C, g=g, D=D, E=E, F=F, h=h, state_names=X, input_names=U, contact_names=L,
                           name=name, **kw)
    return system, dt


def _int_expr(text: str, loc: str, names: Mapping[str, float]) -> int:
    v = evaluate_expression(text, names, loc)
    if not math.isfinite(v) or not float(v).is_integer():
        raise FileFormatError(f"{loc}: {text!r} is {v!r}, not a whole step number", field=loc)
    return int(v)


def _steps(spec: Any, N: int, loc: str, ctx: _Ctx) -> list[int]:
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


def _share(spec: Any, N: int, loc: str, ctx: _Ctx) -> float:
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


def _build_task(tm: TaskModel, system: SDLCS, ctx: _Ctx) -> Task:
    X, U, L = list(system.state_names), list(system.input_names), list(system.contact_names)
    N = tm.N
    if N < 1:
        raise ctx.fail("task.N", f"the horizon N must be at least 1, got {N}; an empty horizon has nothing to plan",
                       TaskError)
    if N > MAX_HORIZON:
        raise ctx.fail("task.N", f"N = {N} is more than {MAX_HORIZON} steps; no MIQP of that size can be solved",
                       TaskError)
    x0 = _vector(tm.x0, "task.x0", ctx, X, "state", error=TaskError)
    S0 = None
    if tm.Sigma0 is not None:
        S0 = _matrix(tm.Sigma0, "task.Sigma0", ctx, X, X, "state", "state", identity=True, error=TaskError)
        _psd(S0, "task.Sigma0", ctx, X, TaskError)
    Q = _matrix(0.0 if tm.Q is None else tm.Q, "task.Q", ctx, X, X, "state", "state", identity=True, error=TaskError)
    _psd(Q, "task.Q", ctx, X, TaskError)
    R = _matrix(tm.R, "task.R", ctx, U, U, "input", "input", identity=True, error=TaskError)
    _psd(R, "task.R", ctx, U, TaskError, definite=True)
    scal = {nm: _scalar(getattr(tm, nm), f"task.{nm}", ctx) for nm in ("delta", "eps", "M")}
    lam_u = _vector(tm.lambda_u, "task.lambda_u", ctx, L, "contact", error=TaskError, keep_scalar=True)
    lam_wc = None if tm.lambda_wc is None else _vector(tm.lambda_wc, "task.lambda_wc", ctx, L, "contact",
                                                       error=TaskError, keep_scalar=True)
    u_min = _vector(tm.u_min, "task.u_min", ctx, U, "input", error=TaskError, allow_inf=True, keep_scalar=True)
    u_max = _vector(tm.u_max, "task.u_max", ctx, U, "input", error=TaskError, allow_inf=True, keep_scalar=True)
    lu = np.broadcast_to(np.asarray(lam_u, dtype=float), (len(L),))
    if math.isfinite(scal["M"]) and np.any(lu > scal["M"]):
        i = int(np.argmax(lu > scal["M"]))
        raise ctx.fail("task.M", f"M = {scal['M']:g} is smaller than lambda_u[{L[i]}] = {lu[i]:g}; M is the big-M of "
                                 "eq. (14g) and must bound λ: raise M or lower lambda_u", TaskError)
    comp_share = None if tm.comp_share is None else _scalar(tm.comp_share, "task.comp_share", ctx)
    # chance constraints
    rows: list[dict[str, Any]] = []
    for ci, c in enumerate(tm.constraints):
        loc = f"task.constraints#{ci + 1}"
        if (c.row is None) == (c.a is None):
            raise ctx.fail(loc, "give either row = \"<state>\" (a state by name, or x1, x2, ...) or a general "
                                "a = [...]", TaskError)
        if c.row is not None:
            a = np.zeros(len(X))
            a[_resolve(c.row, X, "x", "state", f"{loc}.row", ctx)] = 1.0
        elif isinstance(c.a, dict):
            a = np.zeros(len(X))
            for k, v in c.a.items():
                a[_resolve(k, X, "x", "state", f"{loc}.a", ctx)] = _scalar(v, f"{loc}.a.{k}", ctx)
        else:
            a = np.asarray(_vector(c.a, f"{loc}.a", ctx, X, "state", error=TaskError))
        if c.b is not None and c.le is not None:
            raise ctx.fail(loc, "give le or b (they mean the same: a'x <= b), not both", TaskError)
        hi_spec = c.le if c.le is not None else c.b
        hi = None if hi_spec is None else _scalar(hi_spec, f"{loc}.{'le' if c.le is not None else 'b'}", ctx)
        lo = None if c.ge is None else _scalar(c.ge, f"{loc}.ge", ctx)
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
        with _located(ctx, r["loc"]):
            cons.append(ChanceConstraint(r["a"], lo=r["lo"], hi=r["hi"], steps=r["steps"], share=r["share"],
                                         name=r["name"]))
    with _located(ctx):
        task = Task(N=N, x0=x0, Q=Q, R=R, delta=scal["delta"], eps=scal["eps"], M=scal["M"], lambda_u=lam_u,
                    lambda_wc=lam_wc, u_min=u_min, u_max=u_max, constraints=tuple(cons), Sigma0=S0,
                    psi_model=tm.psi_model, comp_share=comp_share)
        task.check_against(system)
    return task


def _build(pf: ProblemFile, ctx: _Ctx, overrides: Mapping[str, Any], default_name: str, need_system: bool,
           system: SDLCS | None = None) -> Problem:
    params = _parameters(pf.parameters, overrides, ctx)
    ctx = _Ctx(ctx.path, ctx.base, params, ctx.depth)
    dt = None
    if system is None:
        if pf.system is None:
            raise ctx.fail("system", "the file has no [system] table; describe the system there, or point to "
                                     "another file with [system] file = \"robot.toml\"")
        system, dt = _build_system(pf.system, ctx, pf.name or default_name)
    task = None
    if pf.task is not None:
        assert system is not None
        task = _build_task(pf.task, system, ctx)
    rep = {} if pf.reproduce is None else pf.reproduce.model_dump(exclude_none=True)
    assert system is not None
    return Problem(system=system, task=task, path=ctx.path, dt=dt, parameters=params, reproduce=rep,
                   name=pf.name or system.name, description=pf.description or "")


def _load_path(path: Path, overrides: Mapping[str, Any], *, depth: int = 0, need_system: bool = False,
               system: SDLCS | None = None) -> Problem:
    text = _read_text(path)
    where = f"{path}: "
    pf = _parse(text, where, str(path))
    ctx = _Ctx(str(path), path.parent, {}, depth)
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


def load(path: str | Path, **parameters: Any) -> Problem:
    """Read a system/task file.

    Parameters
    ----------
    path : str or Path
        A TOML file; matrix files it names are found relative to its folder.
    **parameters
        Overrides of the file's ``[parameters]`` (e.g. ``m_p=0.2``).

    Returns
    -------
    Problem
        The system, the task (None for a system-only file) and the file's extras.

    Raises
    ------
    FileFormatError
        Missing or unreadable file, invalid TOML, unknown or missing fields, bad expressions.
    ModelError, ShapeError, TaskError
        A value the system or the task rejects, with the file and field in the message.
    """
    return _load_path(Path(path), parameters)


def loads(text: str, *, base: str | Path = ".", name: str = "system", **parameters: Any) -> Problem:
    """Like :func:`load` for the text of a file; matrix files are found relative to ``base``."""
    pf = _parse(text, "", None)
    ctx = _Ctx(None, Path(base), {})
    return _build(pf, ctx, parameters, name, False)


def load_system(path: str | Path, **parameters: Any) -> SDLCS:
    """The :class:`~sdlcs.model.system.SDLCS` of a file's ``[system]`` (see :func:`load`)."""
    return _load_path(Path(path), parameters, need_system=True).system


def load_task(path: str | Path, system: SDLCS | None = None, **parameters: Any) -> Task:
    """The :class:`~sdlcs.model.task.Task` of a file's ``[task]``.

    Parameters
    ----------
    path : str or Path
    system : SDLCS, optional
        The system the task is for (state names in the constraints refer to it).  Default:
        the file's own ``[system]``.
    **parameters
        Overrides of ``[parameters]``.
    """
    prob = _load_path(Path(path), parameters, system=system)
    if prob.task is None:
        raise FileFormatError(f"{path}: the file has no [task] table; add one with at least N, x0 and R",
                              path=str(path), field="task")
    return prob.task


def parameter_names(path: str | Path) -> tuple[str, ...]:
    """The names in a file's ``[parameters]`` (the keys ``--set`` may override)."""
    p = Path(path)
    return tuple(_parse(_read_text(p), f"{p}: ", str(p)).parameters)


def load_preset(path: str | Path, delta: float | None = None, **parameters: Any) -> "Preset":
    """A :class:`~sdlcs.presets.Preset` from a file, for ``sdlcs reproduce --systems FILE``.

    The preset's ``name`` is the resolved path, so ``get_preset(preset.name)`` reads it again
    (worker processes do).  ``table_deltas`` come from ``[reproduce] deltas`` (default: the
    task's Δ), paper rates from ``[reproduce.paper_rates]`` (default: none, shown as —).
    """
    from sdlcs.model.preset import Preset

    p = Path(path)
    prob = _load_path(p, parameters)
    if prob.task is None:
        raise FileFormatError(f"{path}: the file has no [task] table; a preset needs one", path=str(path), field="task")
    task = prob.task if delta is None else _with_delta(prob.task, delta, str(path))
    rep = prob.reproduce
    deltas = tuple(rep.get("deltas") or (task.delta,))
    betas = tuple(rep.get("erm_betas") or (1e3, 1e4, 1e5))
    rates = rep.get("paper_rates") or {}
    ctx = _Ctx(str(p), p.parent, prob.parameters)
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


def _with_delta(task: Task, delta: Any, where: str) -> Task:
    try:
        return task.with_delta(delta)
    except SdlcsError as exc:
        exc.args = (f"{where}: {exc}", *exc.args[1:])
        raise


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, np.ndarray):
        return _toml_value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_matrix(arr: np.ndarray) -> str:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim < 2:
        return _toml_value(arr)
    return "[\n" + "".join(f"    {_toml_value(r)},\n" for r in arr) + "]"


def dumps(system: SDLCS, task: Task | None = None, *, dt: float | None = None, name: str | None = None) -> str:
    """Write a system (and a task) as the text of a file in discrete-time form.

    ``loads(dumps(system, task))`` builds the same matrices bit for bit (floats are written
    with ``repr``).
    """
    X, L = list(system.state_names), list(system.contact_names)
    out = ["# written by sdlcs", f"format = {FILE_FORMAT}", ""]
    if name:
        out += [f"name = {_toml_value(name)}", ""]
    out += ["[system]", f"name = {_toml_value(system.name)}", f"states = {_toml_value(list(X))}",
            f"inputs = {_toml_value(list(system.input_names))}", f"contacts = {_toml_value(list(L))}"]
    if dt is not None:
        out.append(f"dt = {_toml_value(float(dt))}")
    for nm in ("A", "B", "C", "g", "D", "E", "F", "h"):
        out.append(f"{nm} = {_toml_matrix(getattr(system, nm))}")
    out += ["", "[system.uncertainty]"]
    for nm in ("W", "V", "std_C", "std_F", "std_h"):
        arr = getattr(system, nm)
        if np.any(arr != 0):
            out.append(f"{nm} = {_toml_matrix(arr)}")
    if system.shared:
        def ent(e: tuple) -> str:
            return f"{e[0]}[{','.join(str(i + 1) for i in e[1:])}]"
        out.append(f"shared = {_toml_value([[ent(e) for e in g] for g in system.shared])}")
    if task is not None:
        out += ["", "[task]", f"N = {task.N}", f"x0 = {_toml_value(task.x0)}", f"Sigma0 = {_toml_matrix(task.Sigma0)}",
                f"Q = {_toml_matrix(task.Q)}", f"R = {_toml_matrix(task.R)}", f"delta = {_toml_value(task.delta)}",
                f"eps = {_toml_value(task.eps)}", f"M = {_toml_value(task.M)}"]
        for nm in ("lambda_u", "lambda_wc", "u_min", "u_max"):
            v = getattr(task, nm)
            if v is not None:
                out.append(f"{nm} = {_toml_value(np.asarray(v, dtype=float) if np.ndim(v) else float(v))}")
        out.append(f"psi_model = {_toml_value(task.psi_model)}")
        if task.comp_share is not None:
            out.append(f"comp_share = {_toml_value(task.comp_share)}")
        for c in task.constraints:
            out += ["", "[[task.constraints]]", f"name = {_toml_value(c.name)}", f"a = {_toml_value(c.a)}"]
            if c.hi is not None:
                out.append(f"le = {_toml_value(c.hi)}")
            if c.lo is not None:
                out.append(f"ge = {_toml_value(c.lo)}")
            out += [f"steps = {_toml_value(list(c.steps))}", f"share = {_toml_value(c.share)}"]
    return "\n".join(out) + "\n"
