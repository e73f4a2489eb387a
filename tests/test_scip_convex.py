"""SCIP is told that the objective is convex (issue 18): ``convex_objective`` decides when the
epigraph rows of ½ v'Pv are convex (P positive semidefinite), the backend then sets
``CONVEX_PARAMS``, and on ``examples/block_wall.toml`` this is what lets SCIP prove the 1e-6
gap in a handful of nodes instead of branching spatially on the continuous inputs.

The reference optimum of block_wall is Gurobi's (paper formulation, gap 1e-9, one node):
an oracle independent of SCIP and of the parameter under test.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.solvers.base import SolverSettings, Termination
from sdlcs.solvers.scip import CONVEX_PARAMS, ScipBackend, branching_counts, convex_objective

ROOT = Path(__file__).resolve().parent.parent
#: Gurobi 12 on the paper's formulation of examples/block_wall.toml at its own Δ = 0.1
BLOCK_WALL_OPTIMUM = 0.2088613846464043
ASSUME = "constraints/nonlinear/assumeconvex"


# ------------------------------------------------------------------ convex_objective


@pytest.mark.parametrize("P, convex", [
    (sp.csc_matrix((4, 4)), True),                                        # no quadratic term
    (sp.diags([0.0, 2.0, 0.01, 0.0]), True),                              # diagonal, some zero
    (sp.diags([1.0, -1e-3, 1.0]), False),                                 # one negative weight
    (sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 2.0]])), True),            # eigenvalues 1, 3
    (sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]])), True),            # singular PSD: 0, 2
    (sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]])), False),           # eigenvalues -1, 3
    (sp.csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]])), False),           # bilinear only: -1, 1
])
def test_convex_objective_is_positive_semidefiniteness(P, convex):
    assert convex_objective(P) is convex


def test_convex_objective_looks_only_at_the_touched_block():
    # a 2x2 indefinite block inside a large zero matrix is found; the PSD block is accepted
    bad = sp.lil_matrix((200, 200))
    bad[10, 10], bad[10, 150], bad[150, 10], bad[150, 150] = 1.0, 3.0, 3.0, 1.0
    assert not convex_objective(bad.tocsc())
    good = bad.copy()
    good[10, 150] = good[150, 10] = 0.5
    assert convex_objective(good.tocsc())


def test_convex_objective_of_every_preset_is_true():
    for name in ("cartpole", "sliding_box", "dual_manipulators"):
        p = sdlcs.get_preset(name)
        assert convex_objective(compile_(p.system, p.task, "miqpcc").problem.P), name


# ------------------------------------------------------------------ the backend sets it


def _block_wall():
    p = sdlcs.get_preset(str(ROOT / "examples" / "block_wall.toml"))
    return compile_(p.system, p.task, "miqpcc")


def test_the_backend_assumes_convexity_only_for_a_psd_objective():
    c = _block_wall()
    backend = ScipBackend()
    model, _ = backend.build(c.problem, SolverSettings())
    assert all(model.getParam(k) == v for k, v in CONVEX_PARAMS.items())
    n = c.problem.n
    P = sp.lil_matrix((n, n))
    P[0, 0], P[0, 1], P[1, 0], P[1, 1] = 1.0, 2.0, 2.0, 1.0               # indefinite
    model, _ = backend.build(dataclasses.replace(c.problem, P=P.tocsc(), refine=None), SolverSettings())
    assert model.getParam(ASSUME) is False
    # not on a formulation without the strengthened rows (measured slower there)
    p = sdlcs.get_preset(str(ROOT / "examples" / "block_wall.toml"))
    paper = compile_(p.system, p.task, "miqpcc", formulation="paper")
    model, _ = backend.build(paper.problem, SolverSettings())
    assert model.getParam(ASSUME) is False
    # an explicit option still wins (the harness's "default-convex" variant)
    model, _ = backend.build(c.problem, SolverSettings(options={ASSUME: False}))
    assert model.getParam(ASSUME) is False


def test_branching_counts_reads_scips_statistics():
    c = _block_wall()
    s = SolverSettings(options={"limits/nodes": 10, ASSUME: False, "sdlcs/statistics": True})
    r = ScipBackend().solve(c.problem, s)
    b = r.info["branchings"]
    assert set(b) == {"lp", "external", "pseudo"}
    # a tree of 10 nodes is made of at least 4 branchings (each makes 2 children), here on the
    # continuous variables of the epigraph rows
    assert r.nodes == 10 and b["external"] >= 4
    assert "branchings" not in ScipBackend().solve(c.problem, SolverSettings(options={"limits/nodes": 1})).info


@pytest.mark.parametrize("seed", range(5))
def test_block_wall_is_proved_in_few_nodes_only_with_the_convexity(seed):
    """With the parameter every seed proves the 1e-6 gap within 25 nodes (3-5 measured) and
    reaches Gurobi's optimum; without it no seed does (28 841-178 000 nodes measured, 40+ of
    the first 50 branchings on continuous variables)."""
    c = _block_wall()
    settings = SolverSettings(mip_gap=1e-6, seed=seed, options={"limits/nodes": 25})
    r = ScipBackend().solve(c.problem, settings)
    assert r.termination is Termination.OPTIMAL and r.nodes <= 25
    plan = plan_from_result(c, r, settings)                                # verified like any plan
    assert abs(plan.objective - BLOCK_WALL_OPTIMUM) <= 1e-6 * BLOCK_WALL_OPTIMUM
    off = ScipBackend().solve(c.problem, settings.replace(options={"limits/nodes": 25, ASSUME: False}))
    assert off.termination is not Termination.OPTIMAL and off.gap > 1e-6
