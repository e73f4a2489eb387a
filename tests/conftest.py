"""Shared fixtures: the presets and cached reference solves; the hypothesis profile.

Property tests are derandomized: hypothesis draws the same examples on every run (in CI
and locally), so what a test covers does not change from run to run, and no example
database is written.  ``HYPOTHESIS_PROFILE=explore`` draws new random examples (to hunt
for failures; a failure found that way becomes an explicit ``@example`` of its test).
"""

from __future__ import annotations

import functools
import os

import pytest

try:
    from hypothesis import settings
except ImportError:  # the property tests skip themselves
    settings = None
if settings is not None:
    settings.register_profile("derandomized", derandomize=True, database=None, print_blob=True)
    settings.register_profile("explore", derandomize=False, database=None, print_blob=True)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "derandomized"))

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.solvers.base import SolverSettings, get_backend


@functools.lru_cache(maxsize=None)
def reference_solve(system: str, delta: float | None, solver: str = "scip"):
    """Solve a preset once per test session (delta None = deterministic)."""
    p = sdlcs.get_preset(system)
    method = "deterministic" if delta is None else "miqpcc"
    task = p.task if delta is None else p.task.with_delta(delta)
    c = compile_(p.system, task, method)
    r = get_backend(solver, kind="miqp").solve(c.problem, SolverSettings(mip_gap=1e-6))
    return c, r


@pytest.fixture(scope="session")
def solved():
    return reference_solve
