"""The interface every method implements: ``compile(system, task, **options) -> Compiled``.

Each method (MIQPCC, deterministic, ERM, NLP-CCC) is a compiler registered here under its
name.  The result holds a solver-neutral problem and everything needed to turn a solver's
point back into a :class:`~sdlcs.plan.Plan`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from ..errors import TaskError
from ..system import SDLCS
from ..task import Task
from .common import Margins

__all__ = ["Compiled", "Compiler", "register", "get_compiler", "METHODS"]


@dataclass(frozen=True, eq=False)
class Compiled:
    """A compiled problem.

    Attributes
    ----------
    method : str
        Name of the method that built it.
    kind : {"miqp", "nlp"}
        Which kind of backend can solve ``problem``.
    problem : Any
        A :class:`~sdlcs.miqp.MIQP` or an NLP description.
    system, task : SDLCS, Task
    margins : Margins
    build_time : float
        Seconds spent compiling.
    options : dict
        The method's options, recorded in the plan's provenance.
    info : dict
        Extra method-specific data (precheck results, ...).
    """

    method: str
    kind: str
    problem: Any
    system: SDLCS
    task: Task
    margins: Margins
    build_time: float
    options: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


class Compiler(Protocol):
    """A method: builds a :class:`Compiled` from a system and a task."""

    def __call__(self, system: SDLCS, task: Task, **options: Any) -> Compiled: ...


METHODS: dict[str, Compiler] = {}


def register(name: str) -> Callable[[Compiler], Compiler]:
    """Decorator that registers a compiler under ``name``."""
    def deco(fn: Compiler) -> Compiler:
        METHODS[name] = fn
        return fn
    return deco


def get_compiler(name: str) -> Compiler:
    """The compiler registered as ``name``, or a :class:`TaskError` listing the known ones."""
    from . import consistent, miqpcc  # noqa: F401  (registers)
    try:
        from . import erm, ccc_nlp  # noqa: F401
    except ImportError:  # pragma: no cover - optional baselines
        pass
    if name not in METHODS:
        raise TaskError(f"unknown method {name!r}; choose one of {sorted(METHODS)}")
    return METHODS[name]
