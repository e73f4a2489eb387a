"""The exception hierarchy of :mod:`sdlcs`.

Every error that the library raises on purpose is a subclass of :class:`SdlcsError` and of
the builtin that fits it best (a bad shape is a ``ValueError``, a wrong type a
``TypeError``), so callers can catch either.  Messages say what was wrong, where, and how to
fix it.  Solver exceptions never leak: backends translate them into these classes.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "SdlcsError",
    "ModelError",
    "ShapeError",
    "ModelTypeError",
    "TaskError",
    "InfeasibleTaskError",
    "SolverNotAvailableError",
    "DrakeNotAvailableError",
    "SolverLicenseError",
    "SolverError",
    "NoPlanError",
    "VerificationError",
    "PlanFileError",
    "OutputError",
]


class SdlcsError(Exception):
    """Base class of every error raised on purpose by :mod:`sdlcs`."""

    #: Exit code the command line uses for this class of error.
    exit_code: int = 2


class ModelError(SdlcsError, ValueError):
    """An SDLCS (system) value is invalid: wrong shape, non-finite entry, bad covariance."""


class ShapeError(ModelError):
    """An array has the wrong shape.  The message names the array, both shapes and the fix."""


class ModelTypeError(SdlcsError, TypeError):
    """An argument has the wrong type (for example a string where a matrix is expected)."""


class TaskError(SdlcsError, ValueError):
    """A task (horizon, costs, limits, chance constraints, Δ, ε, M) is invalid."""


class InfeasibleTaskError(SdlcsError, ValueError):
    """The task cannot be met, shown before any solver runs (Lemma IV.1 precheck).

    Attributes
    ----------
    details : list of dict
        One entry per offending (k, i) with the keys ``k``, ``i``, ``psi``, ``eps`` and
        ``delta_min`` (the smallest Δ that would give that pair a feasible mode).
    delta_min : float
        The smallest Δ for which every (k, i) has at least one feasible mode.
    """

    exit_code = 1

    def __init__(self, message: str, details: list[dict[str, Any]] | None = None,
                 delta_min: float | None = None) -> None:
        super().__init__(message)
        self.details = details or []
        self.delta_min = delta_min


class SolverNotAvailableError(SdlcsError, ImportError):
    """A requested solver backend is not installed.  The message says which pip install fixes it."""


class DrakeNotAvailableError(SdlcsError, ImportError):
    """pydrake is not installed (a Drake model or replay was asked for); the message says which pip install fixes it."""


class SolverLicenseError(SdlcsError, RuntimeError):
    """The solver refused the model because of its licence (e.g. Gurobi's size-limited pip licence)."""

    exit_code = 1


class SolverError(SdlcsError, RuntimeError):
    """The solver failed in a way that is not infeasibility, a time limit or a licence."""

    exit_code = 1


class NoPlanError(SdlcsError, RuntimeError):
    """A solve ended without a verified plan (infeasible, time limit without incumbent, error).

    Attributes
    ----------
    result : SolverResult or None
        The backend's result, with its termination, bound and timings.
    """

    exit_code = 1

    def __init__(self, message: str, result: Any = None) -> None:
        super().__init__(message)
        self.result = result


class VerificationError(SdlcsError, RuntimeError):
    """A point returned by a solver failed re-verification against the model."""

    exit_code = 1


class PlanFileError(SdlcsError, ValueError):
    """A plan or evaluation file is missing, corrupt, or from an incompatible version."""


class OutputError(SdlcsError, OSError):
    """An output cannot or may not be written: it exists (without ``--force``), it is one of
    the command's inputs, or its folder does not accept files.  Raised before any work."""
