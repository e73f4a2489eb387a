"""Checks of a preset's keyword arguments (its *choices*), before anything is built from them.

A preset is a function of physical and task parameters (``N``, ``dt``, masses, stiffnesses,
bounds, noise levels).  They reach it from Python (``get_preset("cartpole", N=0)``) and
from ``sdlcs solve cartpole --set N=0``, where a JSON value may be of any type.  Each
preset checks every argument with these functions first, so a bad one is an
:class:`~sdlcs.errors.SdlcsError` that names the preset and the argument, not a
``ZeroDivisionError`` or a ``TypeError`` from the arithmetic that follows.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from sdlcs.errors import ModelTypeError, TaskError

__all__ = ["horizon", "number", "positive", "nonnegative", "bound", "option", "flag", "each", "common"]


def _shown(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _real(preset: str, name: str, v: Any, what: str) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ModelTypeError(f"preset {preset!r}: {name} must be {what}, got {type(v).__name__} {_shown(v)}")
    try:
        out = float(v)
    except OverflowError:
        raise TaskError(f"preset {preset!r}: {name} = {_shown(v)} is too large for a float") from None
    if math.isnan(out):
        raise TaskError(f"preset {preset!r}: {name} must be {what}, got nan")
    return out


def horizon(preset: str, v: Any, name: str = "N") -> int:
    """``v`` as a horizon: a whole number of steps, at least 1."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise ModelTypeError(f"preset {preset!r}: {name} must be a whole number of steps (an integer), got "
                             f"{type(v).__name__} {_shown(v)}")
    if v < 1:
        raise TaskError(f"preset {preset!r}: the horizon {name} must be at least 1, got {int(v)}; an empty horizon "
                        "has nothing to plan")
    return int(v)


def number(preset: str, name: str, v: Any) -> float:
    """``v`` as a finite number (any sign)."""
    out = _real(preset, name, v, "a finite number")
    if not math.isfinite(out):
        raise TaskError(f"preset {preset!r}: {name} must be a finite number, got {out!r}")
    return out


def positive(preset: str, name: str, v: Any) -> float:
    """``v`` as a finite number > 0 (a mass, a length, a stiffness, a time step, a weight)."""
    out = _real(preset, name, v, "a positive number")
    if not (math.isfinite(out) and out > 0):
        raise TaskError(f"preset {preset!r}: {name} must be a positive finite number, got {out!r}")
    return out


def nonnegative(preset: str, name: str, v: Any) -> float:
    """``v`` as a finite number >= 0 (a standard deviation, a friction coefficient)."""
    out = _real(preset, name, v, "a number >= 0")
    if not (math.isfinite(out) and out >= 0):
        raise TaskError(f"preset {preset!r}: {name} must be a finite number >= 0, got {out!r}")
    return out


def bound(preset: str, name: str, v: Any) -> float:
    """``v`` as a positive bound that may be ``inf`` (no bound), e.g. ``u_max``."""
    out = _real(preset, name, v, "a positive number or inf")
    if not out > 0:
        raise TaskError(f"preset {preset!r}: {name} must be positive (or inf for no bound), got {out!r}")
    return out


def option(preset: str, name: str, v: Any, choices: Sequence[str]) -> str:
    """``v`` as one of the strings ``choices``."""
    if not isinstance(v, str) or v not in choices:
        raise TaskError(f"preset {preset!r}: {name} must be one of {', '.join(map(repr, choices))}, got {_shown(v)}")
    return v


def flag(preset: str, name: str, v: Any) -> bool:
    """``v`` as a boolean (``true`` / ``false``)."""
    if not isinstance(v, (bool, np.bool_)):
        raise ModelTypeError(f"preset {preset!r}: {name} must be true or false, got {_shown(v)}")
    return bool(v)


def each(check: Callable[[str, str, Any], Any], preset: str, **values: Any) -> tuple[Any, ...]:
    """``check(preset, name, value)`` for every keyword, the results in the order given."""
    return tuple(check(preset, name, v) for name, v in values.items())


def common(preset: str, N: Any, u_max: Any, lambda_wc: Any, psi_model: Any) -> tuple[int, float, float, str]:
    """The choices every preset has: the horizon, the input bound, the worst-case λ and the ψ model."""
    from sdlcs.model.task import PSI_MODELS

    return (horizon(preset, N), bound(preset, "u_max", u_max), positive(preset, "lambda_wc", lambda_wc),
            option(preset, "psi_model", psi_model, PSI_MODELS))
