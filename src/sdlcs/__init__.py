"""sdlcs: chance-constrained trajectory optimization for stochastic discrete-time linear
complementarity systems (Shirai, Jha, Raghunathan, Romeres, ACC 2023).

The data flow is one line: :class:`SDLCS` + :class:`Task` -> :func:`compile` -> solver
backend -> :class:`Plan` -> Monte Carlo evaluation -> report.
"""

from __future__ import annotations

import logging

__version__ = "0.1.0"

from .errors import *  # noqa: F401,F403,E402
from .system import SDLCS  # noqa: E402
from .task import ChanceConstraint, Task  # noqa: E402
from .plan import Plan  # noqa: E402
from .solvers.base import SolverSettings, Termination  # noqa: E402
from .api import compile, solve  # noqa: E402,A004
from .systems import get_preset  # noqa: E402

logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["SDLCS", "Task", "ChanceConstraint", "Plan", "SolverSettings", "Termination", "compile", "solve",
           "get_preset", "__version__"]
