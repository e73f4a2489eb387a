"""Shared fixtures: the presets and cached reference solves."""

from __future__ import annotations

import functools

import pytest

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
