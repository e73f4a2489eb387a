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

Every public name is imported on first use (``sdlcs.__all__`` lists them).
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

from sdlcs._version import __version__
from sdlcs.errors import *  # noqa: F401,F403

logging.getLogger(__name__).addHandler(logging.NullHandler())

#: The public names, imported on first use (name -> module), so that ``import sdlcs`` and
#: ``import sdlcs.cli`` take milliseconds: the command line parses its arguments (and can
#: be interrupted cleanly) before numpy, scipy and the solvers load.
_LAZY = {
    "SDLCS": "sdlcs.model.system", "Task": "sdlcs.model.task", "ChanceConstraint": "sdlcs.model.task",
    "Plan": "sdlcs.plan", "SolverSettings": "sdlcs.solvers.base", "Termination": "sdlcs.solvers.base",
    "compile": "sdlcs.api", "solve": "sdlcs.api", "get_preset": "sdlcs.presets",
    "evaluate": "sdlcs.evaluation.montecarlo", "Evaluation": "sdlcs.evaluation.montecarlo",
    "plot": "sdlcs.report.plotting",
    "load": "sdlcs.io.files", "loads": "sdlcs.io.files", "load_system": "sdlcs.io.files", "load_task": "sdlcs.io.files",
    "load_preset": "sdlcs.io.files", "dumps": "sdlcs.io.files", "json_schema": "sdlcs.io.files",
    "FileFormatError": "sdlcs.io.files", "Problem": "sdlcs.io.files",
    "MPC": "sdlcs.control.mpc", "closed_loop": "sdlcs.control.closedloop",
}

#: Subpackages and modules reachable as attributes (``sdlcs.api``, ``sdlcs.model``...), as
#: after an eager import.
_SUBMODULES = ("api", "plan", "verify", "cli", "errors", "model", "solvers", "formulations", "evaluation", "control",
               "io", "presets", "report")

__all__ = ["SDLCS", "Task", "ChanceConstraint", "Plan", "SolverSettings", "Termination", "compile", "solve",
           "get_preset", "__version__", *[k for k in _LAZY if k not in (
               "SDLCS", "Task", "ChanceConstraint", "Plan", "SolverSettings", "Termination", "compile", "solve",
               "get_preset")]]


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is not None:
        value = getattr(importlib.import_module(mod), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module 'sdlcs' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))
