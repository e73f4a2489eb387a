"""The backend protocol, solver settings and results, and the registry of backends.

The registry's order is the preference order.  Every backend translates its solver's
statuses into :class:`Termination` and its exceptions into :mod:`sdlcs.errors` classes.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, Protocol

import numpy as np

from sdlcs.errors import SolverNotAvailableError, TaskError

__all__ = ["Termination", "SolverSettings", "SolverResult", "Backend", "BACKENDS", "get_backend",
           "available_backends", "load_backend", "relative_gap"]


class Termination(str, Enum):
    """How a solve ended (kept apart from whether a point was found)."""

    OPTIMAL = "optimal"                          #: proved optimal to the requested gap
    FEASIBLE = "feasible"                        #: incumbent with a gap above the requested one (e.g. time limit)
    INFEASIBLE = "infeasible"                    #: proved infeasible (or infeasible-or-unbounded)
    TIME_LIMIT_NO_INCUMBENT = "time_limit_no_incumbent"  #: limit reached with no feasible point
    ERROR = "error"                              #: numerical or other failure

    @property
    def has_plan(self) -> bool:
        """Whether this termination comes with a point."""
        return self in (Termination.OPTIMAL, Termination.FEASIBLE)


@dataclass(frozen=True)
class SolverSettings:
    """Settings every backend honours.

    Attributes
    ----------
    time_limit : float or None
        Wall-clock seconds; None for no limit.
    mip_gap : float
        Relative gap |obj − bound| / |obj| at which to stop.
    threads : int
        Threads the solver may use (SCIP is single-threaded and records it only).
    seed : int
        The solver's random seed (Gurobi's ``Seed``; on SCIP also the permutation of rows and
        columns and the LP seed, :func:`sdlcs.solvers.scip.seed_params`).  Branch and bound
        is sensitive to it: benchmarks report distributions over seeds.
    verbose : bool
        Show the solver's log.
    options : dict
        Raw solver parameters, passed through by name.
    """

    time_limit: float | None = None
    mip_gap: float = 1e-6
    threads: int = 1
    seed: int = 0
    verbose: bool = False
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.time_limit is not None and not (self.time_limit > 0):
            raise TaskError(f"time limit must be positive seconds, got {self.time_limit!r}")
        if not (0 <= self.mip_gap < 1):
            raise TaskError(f"mip gap must be in [0, 1), got {self.mip_gap!r}")
        if int(self.threads) < 1:
            raise TaskError(f"threads must be at least 1, got {self.threads!r}")

    def replace(self, **kw: Any) -> "SolverSettings":
        """A copy with some fields changed."""
        return replace(self, **kw)


def relative_gap(objective: float | None, bound: float | None) -> float:
    """|obj − bound| / max(|obj|, 1e-10), as Gurobi defines the MIP gap; inf without both."""
    if objective is None or bound is None or not np.isfinite(objective) or not np.isfinite(bound):
        return float("inf")
    return abs(objective - bound) / max(abs(objective), 1e-10)


@dataclass(frozen=True, eq=False)
class SolverResult:
    """What a backend returns.

    Attributes
    ----------
    termination : Termination
    x : ndarray or None
        The best point (flat variable vector), None without one.
    objective, bound, gap : float
        Incumbent objective (recomputed from the problem at ``x``), best bound, relative gap.
    nodes : int
        Branch-and-bound nodes (or iterations, for NLP backends).
    build_time, solve_time : float
        Seconds to build the solver's model and to solve it.
    solver, solver_version : str
    message : str
        The solver's own status text.
    info : dict
        Backend-specific extras (IPOPT iterations, complementarity residual, ...).
    """

    termination: Termination
    x: np.ndarray | None
    objective: float
    bound: float
    gap: float
    nodes: int
    build_time: float
    solve_time: float
    solver: str
    solver_version: str
    message: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def has_solution(self) -> bool:
        """Whether a point is present."""
        return self.x is not None and self.termination.has_plan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the point)."""
        def f(v: float) -> float | None:
            return None if v is None or not np.isfinite(v) else float(v)
        return {"termination": self.termination.value, "objective": f(self.objective), "bound": f(self.bound),
                "gap": f(self.gap), "nodes": int(self.nodes), "build_time": self.build_time,
                "solve_time": self.solve_time, "solver": self.solver, "solver_version": self.solver_version,
                "message": self.message}


class Backend(Protocol):
    """A solver backend."""

    name: str
    kinds: tuple[str, ...]
    install_hint: str

    def available(self) -> bool: ...

    def version(self) -> str: ...

    def solve(self, problem: Any, settings: SolverSettings) -> SolverResult: ...


#: name -> "module:Class", in preference order.
BACKENDS: dict[str, str] = {
    "scip": "sdlcs.solvers.scip:ScipBackend",
    "gurobi": "sdlcs.solvers.gurobi:GurobiBackend",
    "ipopt": "sdlcs.solvers.ipopt:IpoptBackend",
}


def load_backend(name: str) -> Backend:
    """The backend ``name`` of :data:`BACKENDS`, whether or not its solver is installed (see :func:`get_backend`)."""
    mod, cls = BACKENDS[name].split(":")
    return getattr(importlib.import_module(mod), cls)()


def get_backend(name: str, kind: str | None = None) -> Backend:
    """The backend ``name``, checked to be installed (and to solve ``kind`` problems).

    Raises
    ------
    TaskError
        Unknown name.
    SolverNotAvailableError
        Known but not installed; the message says which ``pip install`` fixes it.
    """
    if name not in BACKENDS:
        raise TaskError(f"unknown solver {name!r}; choose one of {', '.join(BACKENDS)}")
    b = load_backend(name)
    if kind is not None and kind not in b.kinds:
        ok = [n for n in BACKENDS if kind in load_backend(n).kinds]
        raise TaskError(f"solver {name!r} cannot solve {kind.upper()} problems; use one of {', '.join(ok)}")
    if not b.available():
        raise SolverNotAvailableError(f"solver {name!r} is not installed: {b.install_hint}")
    return b


def available_backends(kind: str | None = None) -> list[str]:
    """Names of the installed backends (for ``kind`` problems), in preference order."""
    out = []
    for n in BACKENDS:
        b = load_backend(n)
        if (kind is None or kind in b.kinds) and b.available():
            out.append(n)
    return out
