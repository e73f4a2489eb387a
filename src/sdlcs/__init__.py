"""sdlcs: chance-constrained trajectory optimization for stochastic discrete-time linear
complementarity systems (Shirai, Jha, Raghunathan, Romeres, ACC 2023).

The data flow is one line: :class:`SDLCS` + :class:`Task` -> :func:`compile` -> solver
backend -> :class:`Plan` -> Monte Carlo evaluation -> report.  In Python it reads like the
paper::

    system = sdlcs.load_system("my_robot.toml")     # or sdlcs.SDLCS.from_continuous(...)
    task = sdlcs.load_task("my_robot.toml")         # or sdlcs.Task(...)
    plan = sdlcs.solve(system, task, delta=0.1)
    ev = sdlcs.evaluate(plan, samples=10_000)
    sdlcs.plot(plan, ev)

:func:`evaluate`, :func:`plot` and the file functions are imported on first use.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

__version__ = "0.1.0"

from .errors import *  # noqa: F401,F403,E402
from .system import SDLCS  # noqa: E402
from .task import ChanceConstraint, Task  # noqa: E402
from .plan import Plan  # noqa: E402
from .solvers.base import SolverSettings, Termination  # noqa: E402
from .api import compile, solve  # noqa: E402,A004
from .systems import get_preset  # noqa: E402

logging.getLogger(__name__).addHandler(logging.NullHandler())

#: Names imported on first use: name -> module.
_LAZY = {
    "evaluate": "sdlcs.montecarlo", "Evaluation": "sdlcs.montecarlo",
    "plot": "sdlcs.plotting",
    "load": "sdlcs.files", "loads": "sdlcs.files", "load_system": "sdlcs.files", "load_task": "sdlcs.files",
    "load_preset": "sdlcs.files", "dumps": "sdlcs.files", "json_schema": "sdlcs.files",
    "FileFormatError": "sdlcs.files", "Problem": "sdlcs.files",
}

__all__ = ["SDLCS", "Task", "ChanceConstraint", "Plan", "SolverSettings", "Termination", "compile", "solve",
           "get_preset", "__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'sdlcs' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
