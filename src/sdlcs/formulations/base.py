"""The interface every method implements: ``compile(system, task, **options) -> Compiled``.

Each method (MIQPCC, deterministic, its consistent variant, ERM, NLP-CCC) is a compiler listed
in :data:`METHODS` under its name.  The result holds a solver-neutral problem and everything
needed to turn a solver's point back into a :class:`~sdlcs.plan.Plan`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Protocol


from sdlcs.errors import TaskError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.formulations.common import Margins

__all__ = ["Compiled", "Compiler", "Method", "METHODS", "get_method", "get_compiler"]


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
        A :class:`~sdlcs.solvers.miqp.MIQP` or an NLP description.
    system, task : SDLCS, Task
    margins : Margins
    build_time : float
        Seconds spent compiling.
    options : dict
        The method's options, recorded in the plan's provenance.
    info : dict
        Extra method-specific data (precheck results, ...).
    finish : callable(compiled, point) -> (Task, Margins), optional
        For a model whose margins are decisions (the joint risk allocation,
        :mod:`sdlcs.formulations.allocation`): the task and margins a solver point is verified
        against and its plan carries.  None: ``task`` and ``margins``.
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
    finish: Any = None

    def plan_margins(self, point: Any) -> tuple[Task, Margins]:
        """The task and margins of the solver point ``point`` (``finish``, or the compiled ones)."""
        if self.finish is None:
            return self.task, self.margins
        return self.finish(self, point)


class Compiler(Protocol):
    """A method: builds a :class:`Compiled` from a system and a task."""

    def __call__(self, system: SDLCS, task: Task, **options: Any) -> Compiled: ...


@dataclass(frozen=True)
class Method:
    """An entry of :data:`METHODS`.

    Attributes
    ----------
    compiler : str
        ``"module:function"`` of the compiler, imported on first use.
    kind : {"miqp", "nlp"}
        The kind of problem it builds (which backends can solve it).
    initial_plan : bool
        Whether its option ``init="deterministic"`` (the default) asks for the deterministic
        MIQP plan of the same task as the initial guess; the API layer
        (:func:`sdlcs.api.compile`) solves it and passes it in, so that no compiler calls a
        solve.
    """

    compiler: str
    kind: str
    initial_plan: bool = False

    def load(self) -> Compiler:
        """The compiler function."""
        mod, fn = self.compiler.split(":")
        return getattr(importlib.import_module(mod), fn)


#: name -> method, the registry of compilers (explicit, like :data:`sdlcs.solvers.base.BACKENDS`).
METHODS: dict[str, Method] = {
    "miqpcc": Method("sdlcs.formulations.miqpcc:compile_miqpcc", "miqp"),
    "deterministic": Method("sdlcs.formulations.miqpcc:compile_deterministic", "miqp"),
    "miqpcc-consistent": Method("sdlcs.formulations.consistent:compile_consistent", "miqp"),
    "elastic": Method("sdlcs.formulations.elastic:compile_elastic", "miqp"),
    "erm": Method("sdlcs.formulations.erm:compile_erm", "nlp", initial_plan=True),
    "ccc-nlp": Method("sdlcs.formulations.ccc_nlp:compile_ccc_nlp", "nlp", initial_plan=True),
}


def get_method(name: str) -> Method:
    """The registry entry of ``name``, or a :class:`TaskError` listing the known ones."""
    if name not in METHODS:
        raise TaskError(f"unknown method {name!r}; choose one of {sorted(METHODS)}")
    return METHODS[name]


def get_compiler(name: str) -> Compiler:
    """The compiler of ``name`` (:func:`get_method`)."""
    return get_method(name).load()
