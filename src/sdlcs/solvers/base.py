"""The backend protocol, solver settings and results, and the registry of backends.

The registry's order is the preference order.  Every backend translates its solver's
statuses into :class:`Termination` and its exceptions into :mod:`sdlcs.errors` classes.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import sys
import tempfile
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, Iterator, Protocol

import numpy as np

from sdlcs.errors import ModelTypeError, SolverNotAvailableError, TaskError
from sdlcs.model.validate import check_seed

__all__ = ["solver_output", "SEARCH_OPTIONS", "solver_parameters", "MAX_THREADS", "MAX_TIME_LIMIT", "Termination", "SolverSettings", "SolverResult", "Backend", "BACKENDS", "get_backend",
           "available_backends", "load_backend", "relative_gap"]


log = logging.getLogger(__name__)

#: The most threads a solver may be given (SCIP's own limit); more is refused, not clamped.
MAX_THREADS = 64
#: The longest time limit, in seconds (about 30 years; SCIP refuses more than 1e20).
MAX_TIME_LIMIT = 1e9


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
        Wall-clock seconds in (0, :data:`MAX_TIME_LIMIT`]; None for no limit (``inf`` and
        NaN are refused: leave it out instead).
    mip_gap : float
        Relative gap |obj − bound| / |obj| at which to stop, in [0, 1).
    threads : int
        Threads the solver may use, 1 to :data:`MAX_THREADS` (SCIP is single-threaded and
        records it only).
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
        t = self.time_limit
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating))):
            raise ModelTypeError(f"time limit: must be a number of seconds, got {t!r}")
        if t is not None and not (0 < t <= MAX_TIME_LIMIT):
            raise TaskError(f"time limit: must be positive seconds, at most {MAX_TIME_LIMIT:g}, got {t!r}; "
                            "leave it out for no limit")
        g = self.mip_gap
        if isinstance(g, bool) or not isinstance(g, (int, float, np.integer, np.floating)) or not (0 <= g < 1):
            raise TaskError(f"mip gap: must be a number in [0, 1), got {g!r}")
        n = self.threads
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise ModelTypeError(f"threads: must be an integer in [1, {MAX_THREADS}], got {n!r}")
        if not 1 <= n <= MAX_THREADS:
            raise TaskError(f"threads: must be an integer in [1, {MAX_THREADS}], got {n!r}")
        check_seed(self.seed, "solver seed")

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


#: Options of sdlcs's own search rules around the MIQP solver (the SCIP backend's restart,
#: racing roots, first short search, refined-solve parameters and heuristics, the continued search's heuristics, rollout heuristic; the harness's statistics
#: flag), not parameters of any solver: every backend drops them before it passes
#: ``settings.options`` on.
SEARCH_OPTIONS = ("sdlcs/restart_gap", "sdlcs/race_roots", "sdlcs/search_nodes", "sdlcs/refined_params",
                  "sdlcs/refined_heuristics", "sdlcs/continue_heuristics", "sdlcs/rollout_tries", "sdlcs/statistics",
                  "sdlcs/refined_lp_budget")


def solver_parameters(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` without :data:`SEARCH_OPTIONS` (a new dict)."""
    return {k: v for k, v in options.items() if k not in SEARCH_OPTIONS}


@contextlib.contextmanager
def solver_output(verbose: bool, name: str = "solver") -> Iterator[None]:
    """Keep what native solver code prints out of the command's output.

    Solver libraries write to the process's file descriptors 1 and 2 directly, past
    Python's ``sys.stdout``; SoPlex, for one, prints "Cannot set feasibility tolerance to
    small value 1e-11 without GMP" on stderr even when SCIP's own output is hidden.

    - ``verbose=False``: descriptors 1 and 2 go to a temporary file for the block; what was
      written there is logged at DEBUG level (``--log-level DEBUG`` shows it).
    - ``verbose=True``: descriptor 1 goes to descriptor 2 for the block, so the solver's log
      is shown on stderr and stdout keeps only the command's own output (one JSON object
      with ``--json``).

    Where the descriptors cannot be redirected (no real descriptors, as under some
    embedding hosts) the block runs as it is.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:
        yield
        return
    sink = None
    try:
        if verbose:
            os.dup2(2, 1)
        else:
            sink = tempfile.TemporaryFile()
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
        yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        if sink is not None:
            sink.seek(0)
            text = sink.read(1 << 16).decode("utf-8", "replace").strip()
            sink.close()
            if text:
                log.debug("%s output: %s", name, text.replace("\n", " | "))
