"""The compiler writes the same model on every machine (issue 18, round 10).

OpenBLAS picks a CPU kernel per machine, and the kernels round differently in the last bits.
Before round 10 that changed the compiled model: the convex-hull cuts of the sliding box's
friction block vanished under one kernel (Qhull's precision checks failed on its principal
axes), and every kernel gave the box and the dual manipulators other rows, so other trees.

- the hull rows are exact (an LP oracle: support values over the rows equal those over the
  points), do not depend on the order of the points, and survive a bad scaling;
- :func:`snap_outward` only loosens, by at most its grid, and absorbs last-bit noise;
- the blocks' input factorisation L = G W takes W from the system's own rows and G from an
  elimination in a fixed order (round 12: an SVD's W has LAPACK's signs and last bits), and the
  lifted rows are summed in a fixed order;
- the compiled first and refined models are bit-identical under every OpenBLAS kernel this
  CPU can run (in subprocesses with ``OPENBLAS_CORETYPE``).
"""

from __future__ import annotations

import itertools
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import linprog

import sdlcs
from sdlcs.formulations import common as cm
from sdlcs.formulations import strengthen as st
from sdlcs.io.machine import openblas_core, openblas_kernels


def _mode_hulls(name: str, delta: float) -> list[np.ndarray]:
    """The vertex sets of the mode hulls that the compiler builds for ``name`` at ``delta``."""
    p = sdlcs.get_preset(name)
    s, task = p.system, p.task.with_delta(delta)
    m = cm.prepare(s, task)
    b = st.lp_bounds(s, task, m, st.reachability_bounds(s, task, m, cm.precheck(s, task, m)))
    lev = st.mode_levels(task, m)
    out = []
    for B in st.contact_blocks(s):
        G, _ = st.block_input(s, B)
        for k in (0, task.N // 2):
            lo = {key: lev[key][k, B] for key in ("lo_c", "hi_c", "lo_f")}
            modes = [z for z in itertools.product((0, 1), repeat=B.size)
                     if all(b.contact_ok[k, i] if z[j] else b.free_ok[k, i] for j, i in enumerate(B))]
            P = st._mode_vertices(G, s.F[np.ix_(B, B)], s.h[B], lo, b.lam_hi[k, B], b.y_hi_free[k, B], modes)
            if P.shape[0]:
                out.append(P)
    return out


def _assert_exact_hull(P: np.ndarray, A: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> None:
    """{p : A p <= b} is conv(P): valid at every point, every row supports P, and the support
    value in random directions (an LP on HiGHS over the rows alone) is the largest over P."""
    assert A.shape[0] > 0
    slack = b[None, :] - P @ A.T
    scale = 1.0 + np.abs(b)
    assert slack.min() >= -1e-12 * scale.max()                     # valid
    assert np.all(slack.min(axis=0) <= 1e-7 * scale)               # each row touches P
    for _ in range(30):
        c = rng.standard_normal(P.shape[1])
        res = linprog(-c, A_ub=A, b_ub=b, bounds=[(None, None)] * P.shape[1], method="highs")
        assert res.status == 0, res.message
        top = float((P @ c).max())
        # (the rows are looser than conv(P) by ~1e-6 at most: the normal of a facet that Qhull
        # merged from simplices is tilted by ~1e-8, and the right-hand side covers every point)
        assert top - 1e-9 <= -res.fun <= top + 1e-5 * (1.0 + abs(top))


@pytest.mark.parametrize("name,delta", [("sliding_box", 0.5), ("dual_manipulators", 0.3)])
def test_hull_rows_are_exactly_the_hull(name, delta):
    rng = np.random.default_rng(7)
    for P in _mode_hulls(name, delta):
        A, b = st._hull_inequalities(P)
        _assert_exact_hull(P, A, b, rng)


def test_hull_survives_bad_scaling_and_a_lower_dimension():
    """Coordinates scaled by 1e-3 .. 1e3 and a dependent coordinate added: still the exact hull,
    the affine dependency as two rows."""
    rng = np.random.default_rng(3)
    P = _mode_hulls("sliding_box", 0.5)[-1]
    scale = np.logspace(-3, 3, P.shape[1])
    Q = P * scale
    A, b = st._hull_inequalities(Q)
    _assert_exact_hull(Q, A, b, rng)
    R = np.hstack([P, (2.0 * P[:, 0] - P[:, 1] + 3.0)[:, None]])   # an exact affine dependency
    A, b = st._hull_inequalities(R)
    _assert_exact_hull(R, A, b, rng)
    dep = np.abs(A[:, -1]) > 0
    assert dep.sum() == 2                                           # p_7 = 2 p_0 - p_1 + 3, both ways


def test_hull_rows_do_not_depend_on_the_order_of_the_points():
    for P in _mode_hulls("dual_manipulators", 0.3) + _mode_hulls("sliding_box", 0.01):
        A, b = st._hull_inequalities(P)
        perm = np.random.default_rng(11).permutation(P.shape[0])
        A2, b2 = st._hull_inequalities(P[perm])
        assert np.array_equal(A, A2) and np.array_equal(b, b2)


def test_snap_outward_loosens_by_at_most_the_grid_and_absorbs_last_bits():
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.standard_normal(2000) * 10.0 ** rng.integers(-8, 8, 2000), [0.0, -0.0, 1.0, -1.0]])
    up, down = cm.snap_outward(x, up=True), cm.snap_outward(x, up=False)
    grid = np.ldexp(1.0, np.frexp(1.0 + np.abs(x))[1] - 36)
    assert np.all(up >= x) and np.all(up - x <= grid)
    assert np.all(down <= x) and np.all(x - down <= grid)
    # a value a few ulps away lands on the same grid point almost always (odds ~2^-14 per value here)
    near = x + 4 * np.spacing(x)
    assert np.mean(cm.snap_outward(near, up=True) == up) >= 0.99
    special = np.array([np.inf, -np.inf, np.nan])
    out = cm.snap_outward(special, up=True)
    assert out[0] == np.inf and out[1] == -np.inf and np.isnan(out[2])


def _block_L(s, B):
    others = np.setdiff1d(np.arange(s.nc), B)
    return np.hstack([s.D[B], s.E[B], s.F[np.ix_(B, others)]])


def test_block_input_is_the_systems_own_rows():
    systems = [sdlcs.get_preset(n).system for n in ("sliding_box", "dual_manipulators")]
    systems.append(sdlcs.load_system(os.path.join(os.path.dirname(__file__), "..", "benchmarks", "systems",
                                                   "two_boxes.toml")))
    n_blocks = 0
    for s in systems:
        for B in st.contact_blocks(s):
            L = _block_L(s, B)
            G, W = st.block_input(s, B)
            n_blocks += 1
            assert G.shape == (B.size, W.shape[0]) and W.shape[0] == np.linalg.matrix_rank(L)
            for w in W:                                   # each row of W is a row of L, bit for bit
                assert any(np.array_equal(w, row) for row in L)
            assert np.array_equal(G @ W, L)               # exact on these blocks (G holds 0 and ±1)
    assert n_blocks == 4


def test_block_factorisation_of_a_dependent_block_without_lapack_products():
    rng = np.random.default_rng(3)
    W0 = rng.standard_normal((2, 6))
    C = np.array([[1.0, 0.0], [0.5, -2.0], [0.0, 1.0], [3.0, 1.0]])
    L = C @ W0                                            # rank 2, rows 2 and 4 dependent
    rows = st._independent(L, axis=0)
    assert rows == [0, 1]
    W = L[rows]
    cols = st._independent(W, axis=1)
    G = st._solve_left(W[:, cols], L[np.ix_([2, 3], cols)])
    ref = np.linalg.lstsq(W.T, L[[2, 3]].T, rcond=None)[0].T
    np.testing.assert_allclose(G, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(G @ W, L[[2, 3]], rtol=0, atol=1e-12)
    a = rng.standard_normal((5, 2))
    assert np.array_equal(st.ordered_product(a, W), a[:, :1] * W[0] + a[:, 1:] * W[1])
    np.testing.assert_allclose(st.ordered_product(a, W), a @ W, rtol=1e-14, atol=1e-14)
    assert st._independent(np.zeros((3, 4)), axis=0) == []


def _block_system(L):
    """A stand-in with the fields block_input reads: the block is contacts 0..|B|-1, and L is
    laid out as [D_B, E_B, F_B,others] with one state, one input and the other contacts."""
    from types import SimpleNamespace

    nb, n = L.shape
    no = n - 2
    F = np.zeros((nb + no, nb + no))
    F[:nb, nb:] = L[:, 2:]
    return SimpleNamespace(nc=nb + no, D=np.vstack([L[:, :1], np.zeros((no, 1))]),
                           E=np.vstack([L[:, 1:2], np.zeros((no, 1))]), F=F), np.arange(nb)


@pytest.mark.parametrize("case", ["rank0", "rank2of4", "full", "dependent-first-row"])
def test_block_input_factorises_every_rank(case):
    rng = np.random.default_rng(7)
    W0 = rng.standard_normal((3, 6))
    L = {"rank0": np.zeros((3, 6)),
         "rank2of4": np.array([[0.0] * 6, list(W0[0]), list(W0[1]), list(2.0 * W0[0] - 0.5 * W0[1])]),
         "full": W0,
         "dependent-first-row": np.vstack([W0[:2], -3.0 * W0[1]])}[case]
    s, B = _block_system(L)
    G, W = st.block_input(s, B)
    r = np.linalg.matrix_rank(L)
    assert G is not None and G.shape == (L.shape[0], r) and W.shape == (r, 6)
    assert np.abs(st.ordered_product(G, W) - L).max(initial=0.0) <= 1e-14 * max(np.abs(L).max(), 1.0)
    if r:
        assert np.linalg.matrix_rank(G) == r          # _mode_vertices needs full column rank


def test_block_input_refuses_a_nearly_rank_deficient_block():
    # the rows pass the rank test against L's scale, but W has no well-conditioned columns
    L = np.zeros((2, 21))
    L[0, 0] = 1.0
    L[1, 2:] = 5e-11
    s, B = _block_system(L)
    G, _ = st.block_input(s, B)
    assert G is None


_DUMP = r"""
import pickle, sys
import numpy as np
import sdlcs
from sdlcs.io.machine import openblas_core
from sdlcs.api import compile as compile_
from sdlcs.solvers.base import SolverSettings
from sdlcs.solvers.scip import ScipBackend

out = {"arch": openblas_core()}
for name, delta in [("sliding_box", 0.5), ("dual_manipulators", 0.3), ("cartpole", 0.1)]:
    p = sdlcs.get_preset(name)
    pr = compile_(p.system, p.task.with_delta(delta), "miqpcc").problem
    arrays = [pr.A_in.toarray(), pr.b_in, pr.lb, pr.ub]
    if name == "dual_manipulators":          # the restart's refined model, from the root's point
        m, v = ScipBackend().build(pr, SolverSettings(mip_gap=1e-6, threads=1, seed=0))
        m.setParam("limits/nodes", 1)
        m.optimize()
        x = np.array([m.getSolVal(m.getBestSol(), vj) for vj in v])
        x[pr.integer] = np.round(x[pr.integer])
        new = pr.refine(x)
        arrays += [x, new.A_in.toarray(), new.b_in, new.lb, new.ub, new.start]
    out[name] = arrays
pickle.dump(out, sys.stdout.buffer)
"""


def test_same_model_under_every_openblas_kernel():
    if not openblas_core():
        pytest.skip("numpy is not linked against OpenBLAS")
    kernels = openblas_kernels()
    dumps = {}
    for k in kernels:
        env = {**os.environ, "OPENBLAS_CORETYPE": k}
        r = subprocess.run([sys.executable, "-c", _DUMP], capture_output=True, env=env, timeout=120)
        assert r.returncode == 0, r.stderr.decode()[-2000:]
        dumps[k] = pickle.loads(r.stdout)
    archs = {tuple(d["arch"]) for d in dumps.values()}
    if len(archs) < 2:
        pytest.skip(f"OpenBLAS ran one kernel only ({archs}); OPENBLAS_CORETYPE had no effect here")
    first = dumps[kernels[0]]
    for k in kernels[1:]:
        for name in ("sliding_box", "dual_manipulators", "cartpole"):
            for i, (a, b) in enumerate(zip(first[name], dumps[k][name])):
                a, b = np.asarray(a), np.asarray(b)
                assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), \
                    f"{name}: array {i} differs between OpenBLAS kernels {kernels[0]} and {k}"
