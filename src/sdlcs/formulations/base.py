"""The interface every method implements: ``compile(system, task, **options) -> Compiled``.

Each method (MIQPCC, deterministic, its consistent variant, ERM, NLP-CCC) is a compiler listed
in :data:`METHODS` under its name.  The result holds a solver-neutral problem and everything
needed to turn a solver's point back into a :class:`~sdlcs.plan.Plan`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol


from sdlcs.errors import TaskError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.formulations.common import Margins

__all__ = ["Compiled", "Compiler", "PointMargins", "Method", "METHODS", "get_method", "get_compiler"]


class PointMargins(NamedTuple):
    """What one solver point is verified against, and what its plan carries.

    Attributes
    ----------
    task : Task
        The task the plan carries (a joint allocation's own split, or the compiled task).
    margins : Margins
        The margins the plan carries.
    check : Margins
        The margins the point is verified against: ``margins``, or those loosened by an
        elastic point's slack (:mod:`sdlcs.formulations.elastic`).
    info : dict
        Added to the plan's ``info`` (an elastic point's slack).
    """

    task: Task
    margins: Margins
    check: Margins
    info: dict[str, Any]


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
    finish : callable(compiled, point) -> PointMargins, optional
        The one verification hook of a model whose margins depend on the point: the joint
        risk allocation (:mod:`sdlcs.formulations.allocation`: the point's own shares) and
        the elastic model (:mod:`sdlcs.formulations.elastic`: the rows loosened by the point's
        slack).  None: ``task`` and ``margins`` for every point.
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

    def point_margins(self, point: Any) -> PointMargins:
        """What the solver point ``point`` is verified against and its plan carries (``finish``)."""
        if self.finish is None:
            return PointMargins(self.task, self.margins, self.margins, {})
        return self.finish(self, point)

    def plan_margins(self, point: Any) -> tuple[Task, Margins]:
        """The task and margins the plan of the solver point ``point`` carries."""
        pm = self.point_margins(point)
        return pm.task, pm.margins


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
