"""The errors of system files: :class:`FileFormatError`, and one-line messages for pydantic's errors.

Everything here is about *saying* what is wrong with a file: the error class with its
``path``, ``field`` and ``suggestion``, the "did you mean" suggestions (with synonyms such
as ``epsilon`` for ``eps``), short descriptions of values (``"an integer"``, ``"a table"``),
and :func:`translate`, which turns a pydantic ``ValidationError`` into one
:class:`FileFormatError` whose message names the field the way the file spells it
(``task.constraints#2.steps``).  It knows nothing of the file format itself: the models
are passed in.
"""

from __future__ import annotations

import difflib
import typing
from typing import Any, Literal, Sequence

from pydantic import BaseModel, ValidationError
from pydantic_core import PydanticCustomError

from sdlcs.errors import SdlcsError

__all__ = ["FileFormatError", "SYNONYMS", "suggest", "kind", "short", "custom_error", "translate"]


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


#: Names people write for a field (or a table) and the field they mean.
SYNONYMS = {"epsilon": "eps", "ε": "eps", "Δ": "delta", "Delta": "delta", "horizon": "N", "T": "N",
            "sigma0": "Sigma0", "Σ0": "Sigma0", "cov0": "Sigma0", "λ_u": "lambda_u", "lambda_max": "lambda_u",
            "λ_wc": "lambda_wc", "lo": "ge", "lower": "ge", "min": "ge", "hi": "le", "upper": "le", "max": "le",
            "noise": "uncertainty", "ψ": "psi_model", "psi": "psi_model", "bigM": "M", "big_M": "M",
            "constraint": "constraints", "chance_constraints": "constraints", "params": "parameters",
            "umin": "u_min", "umax": "u_max", "state_names": "states", "input_names": "inputs",
            "contact_names": "contacts", "step": "steps", "risk": "share", "version": "format"}

#: The ``type`` of the pydantic errors that :func:`custom_error` makes (their message is used as it is).
CUSTOM_ERROR_TYPE = "sdlcs"


def suggest(key: str, known: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest known name, or ``""``."""
    known = list(known)
    if not known:
        return ""
    target = SYNONYMS.get(key)
    if target in known:
        return f"; did you mean {target!r}?"
    lower = {k.lower(): k for k in known}
    if key.lower() in lower:
        return f"; did you mean {lower[key.lower()]!r}?"
    close = difflib.get_close_matches(key.lower(), list(lower), n=1, cutoff=0.6)
    if close:
        return f"; did you mean {lower[close[0]]!r}?"
    return ""


def kind(v: Any) -> str:
    """What a TOML value is, for messages: ``"an integer"``, ``"a table"``, ..."""
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), f"a {type(v).__name__} value")


def short(v: Any) -> str:
    """``repr(v)``, cut to 40 characters."""
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def custom_error(msg: str) -> PydanticCustomError:
    """A pydantic error whose message :func:`translate` shows as it is (for ``BeforeValidator`` checks)."""
    return PydanticCustomError(CUSTOM_ERROR_TYPE, "{msg}", {"msg": msg})


def _model_at(root: type[BaseModel], loc: Sequence[Any]) -> type[BaseModel] | None:
    model: type[BaseModel] | None = root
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


def _literal_choices(root: type[BaseModel], loc: Sequence[Any]) -> list[str]:
    """The allowed strings of the ``Literal`` field at ``loc`` (empty if it is none)."""
    model = _model_at(root, loc[:-1]) if loc else None
    f = model.model_fields.get(str(loc[-1])) if model is not None else None
    out: list[str] = []

    def walk(ann: Any) -> None:
        if typing.get_origin(ann) is Literal:
            out.extend(str(a) for a in typing.get_args(ann))
        else:
            for arg in typing.get_args(ann):
                walk(arg)

    if f is not None:
        walk(f.annotation)
    return out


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


def translate(exc: ValidationError, root: type[BaseModel], where: str, path: str | None) -> FileFormatError:
    """One :class:`FileFormatError` for the (first three) errors of validating a file against ``root``.

    Parameters
    ----------
    exc : pydantic.ValidationError
    root : type of BaseModel
        The model the file was validated against (for the known fields of a table).
    where : str
        A prefix of the message, e.g. ``"robot.toml: "``.
    path : str or None
        The file, for the ``path`` attribute.
    """
    errs = exc.errors(include_url=False)
    msgs: list[str] = []
    first_field, first_hint = None, None
    for e in errs[:3]:
        loc = tuple(e["loc"])
        t = e["type"]
        hint = None
        if t == "extra_forbidden":
            key = str(loc[-1])
            model = _model_at(root, loc[:-1])
            known = list(model.model_fields) if model is not None else []
            hint = suggest(key, known)
            where_ = _fmt_loc(loc[:-1])
            section = "at the top level" if not loc[:-1] else f"in [{where_}]"
            msg = (f"{_fmt_loc(loc)}: unknown field {key!r} {section}{hint or ''}"
                   + ("" if hint else f" (the fields are: {', '.join(known)})" if known else ""))
            hint = hint[len("; did you mean "):-1].strip("'") if hint else None
        elif t == "missing":
            msg = f"{_fmt_loc(loc)}: required field is missing"
        elif t == CUSTOM_ERROR_TYPE:
            msg = f"{_fmt_loc(loc)}: {e['ctx']['msg']}"
        elif t in _EXPECTED:
            msg = f"{_fmt_loc(loc)}: expected {_EXPECTED[t]}, got {kind(e.get('input'))} {short(e.get('input'))}"
        elif t == "literal_error":
            inp = e.get("input")
            extra = suggest(str(inp), _literal_choices(root, loc)) if isinstance(inp, str) else ""
            msg = f"{_fmt_loc(loc)}: {e['msg']}, got {short(inp)}{extra}"
        else:
            msg = f"{_fmt_loc(loc)}: {e['msg']}"
        if first_field is None:
            first_field, first_hint = _fmt_loc(loc), hint
        msgs.append(msg)
    more = f" (and {len(errs) - 3} more)" if len(errs) > 3 else ""
    return FileFormatError(f"{where}" + "; ".join(msgs) + more, path=path, field=first_field, suggestion=first_hint)

