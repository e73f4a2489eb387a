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

from sdlcs._version import __version__  # noqa: E402
from sdlcs.errors import *  # noqa: F401,F403,E402
from sdlcs.model.system import SDLCS  # noqa: E402
from sdlcs.model.task import ChanceConstraint, Task  # noqa: E402
from sdlcs.plan import Plan  # noqa: E402
from sdlcs.solvers.base import SolverSettings, Termination  # noqa: E402
from sdlcs.api import compile, solve  # noqa: E402,A004
from sdlcs.presets import get_preset  # noqa: E402

logging.getLogger(__name__).addHandler(logging.NullHandler())

#: Names imported on first use: name -> module.
_LAZY = {
    "evaluate": "sdlcs.evaluation.montecarlo", "Evaluation": "sdlcs.evaluation.montecarlo",
    "plot": "sdlcs.report.plotting",
    "load": "sdlcs.io.files", "loads": "sdlcs.io.files", "load_system": "sdlcs.io.files", "load_task": "sdlcs.io.files",
    "load_preset": "sdlcs.io.files", "dumps": "sdlcs.io.files", "json_schema": "sdlcs.io.files",
    "FileFormatError": "sdlcs.io.files", "Problem": "sdlcs.io.files",
    "MPC": "sdlcs.control.mpc", "closed_loop": "sdlcs.control.closedloop",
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
