"""System and task files: an SDLCS and its planning task described in TOML.

A file has up to five parts (``docs/files.md`` is the full reference)::

    format = 1                      # optional: the version of this file format
    [parameters]                    # optional named numbers, usable in expressions
    [system]                        # the SDLCS, eq. (3): continuous (Ac, Bc, Cc, gc + dt) or discrete (A, B, C, g)
    [system.uncertainty]            # W, V, std_C / std_Cc, std_F, std_h and shared draws
    [task]                          # N, x0, Sigma0, Q, R, input box, lambda_u, lambda_wc, M, eps, delta, psi_model
    [[task.constraints]]            # the linear state chance constraints, eq. (9)
    [reproduce]                     # optional: the table of ``sdlcs reproduce`` for this system

The structure (field names, types, required fields) is checked by pydantic models, from
which :func:`json_schema` exports a JSON Schema for editors.  The numbers (shapes, finite
entries, symmetric and semidefinite covariances, non-negative stds) are checked while the
matrices are built, with messages that name the file, the field and, where states,
inputs and contacts are named, the entry by its names.  Every error is one of the classes
of :mod:`sdlcs.errors` or :class:`FileFormatError`; see ``docs/errors.md``.

The package is split by what each part does; this module only gathers the public names:

- :mod:`~sdlcs.io.files.expressions`: arithmetic expressions of the ``[parameters]``;
- :mod:`~sdlcs.io.files.schema`: the pydantic models of the structure and the JSON Schema;
- :mod:`~sdlcs.io.files.messages`: :class:`FileFormatError`, suggestions, and one-line
  messages for pydantic's errors;
- :mod:`~sdlcs.io.files.arrays`: arrays from what a file writes (lists, numbers, diagonals,
  matrix files), shaped and checked with entries named;
- :mod:`~sdlcs.io.files.loader`: reading a file into a :class:`Problem`;
- :mod:`~sdlcs.io.files.writer`: :func:`dumps`, a system and task written as a file.
"""

from __future__ import annotations

# evaluate_expression, ProblemFile and the limits are importable from here too, as before the
# split, but are not part of __all__
from sdlcs.io.files.arrays import MATRIX_SUFFIXES, MAX_FILE_BYTES, MAX_MAGNITUDE  # noqa: F401
from sdlcs.io.files.expressions import MAX_EXPRESSION, evaluate_expression  # noqa: F401
from sdlcs.io.files.loader import (Problem, is_problem_file, load, load_preset, load_system, load_task, loads,
                                   parameter_names)
from sdlcs.io.files.messages import FileFormatError
from sdlcs.io.files.schema import FILE_FORMAT, MAX_HORIZON, ProblemFile, json_schema  # noqa: F401
from sdlcs.io.files.writer import dumps

__all__ = ["FileFormatError", "Problem", "FILE_FORMAT", "load", "loads", "load_system", "load_task", "load_preset",
           "parameter_names", "is_problem_file", "json_schema", "dumps"]

