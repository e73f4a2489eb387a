"""Tests of :mod:`sdlcs.evaluation.lcp`: Siconos' LCP suite, random P / copositive-plus problems,
non-uniqueness reporting, determinism under batch splitting and honest failure."""

from __future__ import annotations

import os
from fractions import Fraction
from itertools import product
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from sdlcs.errors import ModelError, ModelTypeError, SdlcsError, ShapeError
from sdlcs.evaluation.lcp import LCPBatchResult, LCPSolver, LCPStatus, solve_lcp, solve_lcp_batch

TOL = 1e-9
BOX = np.array([[0.0, -1.0, -1.0], [1.0, 1.0, -1.0], [1.0, -1.0, 1.0]])


# ----------------------------------------------------------------------------- helpers

def _data_dir() -> Path | None:
    env = os.environ.get("SDLCS_LCP_TESTDATA")
    path = Path(env) if env else Path(__file__).resolve().parent / "data" / "siconos_lcp"
    return path if path.is_dir() else None


def _load_dense(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Read a Siconos LCP file; None unless its storage type is 0 (dense, column-major)."""
    lines = path.read_text().splitlines()
    n = int(lines[0].split()[0])
    if int(lines[1].split()[0]) != 0:
        return None
    vals: list[float] = []
    for tok in " ".join(lines[5:]).split():
        if len(vals) == n * n + n:
            break
        vals.append(float(tok))  # the comment starts only after the n*n + n numbers
    assert len(vals) == n * n + n, f"{path.name}: expected {n * n + n} numbers, found {len(vals)}"
    M = np.array(vals[: n * n]).reshape((n, n), order="F")
    return M, np.array(vals[n * n:])


def _dense_files() -> list[Path]:
    d = _data_dir()
    if d is None:
        return []
    return [p for p in sorted(d.glob("*.dat")) if _load_dense(p) is not None]


def _check_certificate(F: np.ndarray, q: np.ndarray, lam: np.ndarray, tol: float = TOL) -> None:
    """Independent check of a returned solution (same scaled rule as the module docstring)."""
    assert np.isfinite(lam).all()
    w = F @ lam + q
    s_lam = max(1.0, np.abs(lam).max())
    s_w = max(1.0, np.abs(q).max(), np.abs(F).max() * np.abs(lam).max())
    assert lam.min() >= -tol * s_lam
    assert w.min() >= -tol * s_w
    assert np.abs(lam * w).max() <= tol * s_lam * s_w


def _face_feasible(F: np.ndarray, q: np.ndarray, B: tuple[int, ...]) -> bool | None:
    """LP: is there lam >= 0 supported on B with (F lam + q)_B = 0, (F lam + q)_N >= 0?"""
    n = q.size
    B_ = np.array(B, dtype=int)
    N_ = np.array([i for i in range(n) if i not in B], dtype=int)
    if B_.size == 0:
        return bool(q.min() >= -1e-9 * max(1.0, np.abs(q).max()))
    res = linprog(np.zeros(B_.size), A_eq=F[np.ix_(B_, B_)], b_eq=-q[B_],
                  A_ub=-F[np.ix_(N_, B_)] if N_.size else None, b_ub=q[N_] if N_.size else None,
                  bounds=(0, None), method="highs")
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    return None


def _brute_force_has_solution(F: np.ndarray, q: np.ndarray) -> bool:
    """Exhaustive: one LP per complementary face (2^n of them)."""
    n = q.size
    found = False
    for bits in product((0, 1), repeat=n):
        B = tuple(i for i in range(n) if bits[i])
        r = _face_feasible(F, q, B)
        assert r is not None, "brute force LP inconclusive"
        found |= r
    return found


def _exact_solve(A: list[list[Fraction]], b: list[Fraction]) -> list[Fraction] | None:
    """x with A x = b in exact rational arithmetic (Gauss-Jordan); None if A is singular."""
    k = len(b)
    M = [row[:] + [b[i]] for i, row in enumerate(A)]
    for c in range(k):
        piv = next((r for r in range(c, k) if M[r][c] != 0), None)
        if piv is None:
            return None
        M[c], M[piv] = M[piv], M[c]
        inv = 1 / M[c][c]
        M[c] = [v * inv for v in M[c]]
        for r in range(k):
            if r != c and M[r][c] != 0:
                f = M[r][c]
                M[r] = [a - f * bb for a, bb in zip(M[r], M[c])]
    return [M[i][k] for i in range(k)]


def _brute_force_vertices(F: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
    """Every distinct basic solution of LCP(F, q), found in exact rational arithmetic.

    The oracle is independent of the library and of any tolerance: F and q are read as the
    rationals their floats are, and for every basis B with a nonsingular F_BB (exactly:
    a zero pivot in exact elimination) lam_B = -F_BB^-1 q_B is a solution when lam_B >= 0
    and w_N = (F lam + q)_N >= 0 hold exactly (w_B = 0 by construction).  For a P-matrix
    every block is nonsingular, so the unique solution is always found.  The results are
    rounded to floats only at the end.
    """
    n = q.size
    Fq = [[Fraction(float(v)) for v in row] for row in F]
    qq = [Fraction(float(v)) for v in q]
    sols: list[tuple[Fraction, ...]] = []
    for bits in product((0, 1), repeat=n):
        B = [i for i in range(n) if bits[i]]
        lam = [Fraction(0)] * n
        if B:
            x = _exact_solve([[Fq[i][j] for j in B] for i in B], [-qq[i] for i in B])
            if x is None:
                continue
            for i, v in zip(B, x):
                lam[i] = v
        if min(lam) < 0:
            continue
        w = [sum((Fq[i][j] * lam[j] for j in range(n) if lam[j] != 0), Fraction(0)) + qq[i] for i in range(n)]
        if min(w) < 0:
            continue
        t = tuple(lam)
        if t not in sols:
            sols.append(t)
    return [np.array([float(v) for v in t]) for t in sols]


def _fields(res: LCPBatchResult) -> dict[str, np.ndarray]:
    return {k: getattr(res, k) for k in ("lam", "w", "status", "basis", "n_solutions", "ambiguous_Clam",
                                         "degenerate", "lam_min", "w_min", "comp_max", "lam_scale",
                                         "w_scale", "solver", "iterations")}


def _assert_bit_identical(a: LCPBatchResult, b: LCPBatchResult) -> None:
    fa, fb = _fields(a), _fields(b)
    for k in fa:
        assert fa[k].dtype == fb[k].dtype, k
        assert fa[k].shape == fb[k].shape, k
        assert fa[k].tobytes() == fb[k].tobytes(), f"field {k} differs"


def _concat(parts: list[LCPBatchResult]) -> LCPBatchResult:
    kw = {k: np.concatenate([getattr(p, k) for p in parts]) for k in _fields(parts[0])}
    return LCPBatchResult(tol=parts[0].tol, method=parts[0].method, **kw)


# ----------------------------------------------------------------------------- Siconos suite

FILES = _dense_files()
SKIP_DATA = pytest.mark.skipif(
    not FILES, reason="Siconos LCP test data not found: tests/data/siconos_lcp is missing and "
                      "SDLCS_LCP_TESTDATA is not set")

def test_siconos_suite_is_present() -> None:
    """The suite ships with the tests, so it must never be skipped silently."""
    assert len(FILES) >= 15, f"only {len(FILES)} dense Siconos problems found in {_data_dir()}"


#: Problems known to be solvable (everything in the suite except the perturbed isolated solution).
UNSOLVABLE = {"lcp_Pang_isolated_sol_perturbed.dat"}

#: Solvable problems on which Lemke's method ends on a secondary ray (FAILED: no solution
#: and no proof of none), and why that is Lemke's documented limit, not a defect: Lemke is
#: guaranteed only for copositive-plus matrices (and P-matrices).  lcp_CPS_3 is a
#: nonnegative matrix with a zero diagonal: copositive, but z = e1 has z'Mz = 0 while
#: (M + M')z != 0, so it is not copositive-plus.  Enumeration and "auto" solve it (checked
#: below), which is why "auto" never relies on Lemke alone.
LEMKE_RAY = {"lcp_CPS_3.dat"}


@SKIP_DATA
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
@pytest.mark.parametrize("method", ["auto", "enum", "lemke"])
def test_siconos_problem(path: Path, method: str) -> None:
    M, q = _load_dense(path)  # type: ignore[misc]
    n = q.size
    if method == "enum" and n > 12:
        pytest.skip(f"n={n}: too large for enumeration")
    res = solve_lcp(M, q, method=method)
    # every method decides every problem, except Lemke on the problems declared in LEMKE_RAY
    if method == "lemke" and path.name in LEMKE_RAY:
        expected = LCPStatus.FAILED
        assert (M >= 0).all() and any(M[i, i] == 0 and np.any(M[:, i] + M[i, :]) for i in range(n))
    else:
        expected = LCPStatus.NO_SOLUTION if path.name in UNSOLVABLE else LCPStatus.SOLVED
    assert res.status is expected, f"{path.name} ({method}): {res.status.name}"
    if res.status is LCPStatus.SOLVED:
        _check_certificate(M, q, res.lam)
        assert res.certificate.passed
        assert res.n_solutions >= 1
        np.testing.assert_allclose(res.w, M @ res.lam + q, rtol=0, atol=1e-12 * max(1.0, np.abs(q).max()))
    else:
        assert np.isnan(res.lam).all() and np.isnan(res.w).all()
        assert not res.certificate.passed
    if res.status is LCPStatus.NO_SOLUTION:
        if res.farkas is not None:  # Lemke's proof: y >= 0, M'y <= 0, q'y < 0
            y = res.farkas
            assert (y >= 0).all() and (M.T @ y).max() <= 1e-9 * np.abs(M).max() * y.sum() and q @ y < 0
        if n <= 12:
            assert not _brute_force_has_solution(M, q), "NO_SOLUTION claimed but brute force finds a solution"


@SKIP_DATA
def test_siconos_brute_force_agrees_small() -> None:
    """For every small problem, 'auto' is SOLVED exactly when brute force finds a solution."""
    for path in FILES:
        M, q = _load_dense(path)  # type: ignore[misc]
        if q.size > 9:
            continue
        res = solve_lcp(M, q)
        assert (res.status is LCPStatus.SOLVED) == _brute_force_has_solution(M, q), path.name


@SKIP_DATA
def test_siconos_continuum_cps1() -> None:
    """lcp_CPS_1 has the continuum z1 + z2 = 1: two vertices, the lower basis index wins the tie."""
    d = _data_dir()
    assert d is not None
    M, q = _load_dense(d / "lcp_CPS_1.dat")  # type: ignore[misc]
    res = solve_lcp(M, q)
    assert res.status is LCPStatus.SOLVED and res.n_solutions == 2 and res.degenerate
    np.testing.assert_array_equal(res.lam, [1.0, 0.0])
    assert res.basis == 1 and res.ambiguous_Clam


# ----------------------------------------------------------------------------- hypothesis

_floats = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def p_lcp(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    n = draw(st.integers(1, 6))
    L = np.array(draw(st.lists(_floats, min_size=n * n, max_size=n * n))).reshape(n, n)
    d = np.array(draw(st.lists(st.floats(0.1, 3.0), min_size=n, max_size=n)))
    if draw(st.booleans()):
        F = L @ L.T + np.diag(d)  # symmetric positive definite
    else:
        F = L.copy()  # row diagonally dominant with positive diagonal
        np.fill_diagonal(F, 0.0)
        F += np.diag(np.abs(F).sum(axis=1) + d)
    S = draw(st.integers(1, 5))
    q = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=S * n, max_size=S * n))).reshape(S, n)
    return F, q


#: A P-matrix that an earlier, tolerance-based oracle could not solve (its near-singular
#: blocks were dropped): F = L L' + 0.1 I with L all 2.0, n = 6, q all -3; lam = 3/144.1 each.
_NEAR_SINGULAR_P = (np.full((6, 6), 24.0) + 0.1 * np.eye(6), np.full((1, 6), -3.0))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p_lcp())
@example(_NEAR_SINGULAR_P)
@example((np.full((6, 6), 2.0) - 2.0 * np.eye(6) + 10.1 * np.eye(6), np.full((1, 6), -3.0)))
def test_p_matrix_against_brute_force(data: tuple[np.ndarray, np.ndarray]) -> None:
    F, Q = data
    batch = solve_lcp_batch(F, Q, method="enum")
    lem = solve_lcp_batch(F, Q, method="lemke")
    for s, q in enumerate(Q):
        sols = _brute_force_vertices(F, q)
        assert len(sols) == 1, "a P-matrix LCP has exactly one solution"
        if F is _NEAR_SINGULAR_P[0]:
            np.testing.assert_allclose(sols[0], np.full(6, 3 / 144.1), rtol=1e-12)
        assert batch.status[s] == LCPStatus.SOLVED
        _check_certificate(F, q, batch.lam[s])
        np.testing.assert_allclose(batch.lam[s], sols[0], rtol=1e-7, atol=1e-8)
        assert batch.n_solutions[s] == 1 and not batch.ambiguous_Clam[s]
        # PD / diagonally dominant F: Lemke is guaranteed too (copositive-plus or P)
        assert lem.status[s] == LCPStatus.SOLVED
        _check_certificate(F, q, lem.lam[s])
        np.testing.assert_allclose(lem.lam[s], sols[0], rtol=1e-7, atol=1e-8)
        # single solve == the batch row, bit for bit
        one = solve_lcp(F, q, method="enum")
        assert one.lam.tobytes() == batch.lam[s].tobytes() and one.basis == batch.basis[s]
        # warm start from the returned basis gives the same answer after one test
        warm = solve_lcp(F, q, method="enum", warm=one.basis)
        np.testing.assert_array_equal(warm.lam, one.lam)
        assert warm.iterations == 1


@st.composite
def copositive_plus_lcp(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, str]:
    n = draw(st.integers(1, 7))
    kind = draw(st.sampled_from(["psd+skew", "positive"]))
    if kind == "psd+skew":
        r = draw(st.integers(0, n))  # rank of the PSD part: may be singular
        A = np.array(draw(st.lists(_floats, min_size=n * r, max_size=n * r))).reshape(n, r)
        K = np.array(draw(st.lists(_floats, min_size=n * n, max_size=n * n))).reshape(n, n)
        F = A @ A.T + (K - K.T)
        # feasible q: q = w0 - F z0 with z0, w0 >= 0 (so Lemke must succeed)
        z0 = np.array(draw(st.lists(st.floats(0.0, 2.0), min_size=n, max_size=n)))
        w0 = np.array(draw(st.lists(st.floats(0.0, 2.0), min_size=n, max_size=n)))
        q = w0 - F @ z0
    else:  # strictly positive matrix: strictly copositive, every q is solvable
        F = np.array(draw(st.lists(st.floats(0.1, 3.0), min_size=n * n, max_size=n * n))).reshape(n, n)
        q = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=n, max_size=n)))
    return F, q, kind


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(copositive_plus_lcp())
def test_lemke_copositive_plus(data: tuple[np.ndarray, np.ndarray, str]) -> None:
    F, q, kind = data
    res = solve_lcp(F, q, method="lemke")
    assert res.status is LCPStatus.SOLVED, f"{kind}: Lemke must solve a feasible copositive-plus LCP"
    _check_certificate(F, q, res.lam)
    # enumeration agrees that it is solvable and its choice is certified too
    en = solve_lcp(F, q, method="enum")
    assert en.status is LCPStatus.SOLVED
    _check_certificate(F, q, en.lam)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(0, 2**31 - 1))
def test_general_matrices_never_lie(n: int, seed: int) -> None:
    """Arbitrary F: whatever comes back is certified, and NO_SOLUTION is true (brute force)."""
    rng = np.random.default_rng(seed)
    F = rng.integers(-2, 3, (n, n)).astype(float)
    Q = rng.integers(-2, 3, (4, n)).astype(float)
    for method in ("enum", "lemke", "auto"):
        res = solve_lcp_batch(F, Q, method=method)
        for s in range(len(res)):
            if res.status[s] == LCPStatus.SOLVED:
                _check_certificate(F, Q[s], res.lam[s])
            else:
                assert np.isnan(res.lam[s]).all()
                if res.status[s] == LCPStatus.NO_SOLUTION:
                    assert not _brute_force_has_solution(F, Q[s])
            if method != "lemke" and res.status[s] != LCPStatus.SOLVED:
                assert res.status[s] == LCPStatus.NO_SOLUTION  # enumeration + LP decides every case
                assert not _brute_force_has_solution(F, Q[s])


# ----------------------------------------------------------------------------- non-uniqueness

def _box_q(v: float) -> np.ndarray:
    return np.array([0.981, v, -v])


def test_sliding_box_sticking_two_solutions() -> None:
    q = _box_q(0.3)
    sols = _brute_force_vertices(BOX, q)
    assert len(sols) == 2
    res = solve_lcp(BOX, q, C=[[0.0, 1.0, -1.0]])
    assert res.status is LCPStatus.SOLVED and res.n_solutions == 2 and res.degenerate
    # rule: minimum total force; the two differ in the friction split only, not in lam+ - lam-
    np.testing.assert_allclose(res.lam, [0.0, 0.0, 0.3], atol=1e-15)
    assert res.basis == 0b100
    assert not res.ambiguous_Clam
    assert solve_lcp(BOX, q, C=[[0.0, 1.0, 1.0]]).ambiguous_Clam  # total friction differs
    assert solve_lcp(BOX, q).ambiguous_Clam  # no C: ambiguous iff several solutions
    # prefer both friction components active: the other vertex (found by the full basis)
    pr = solve_lcp(BOX, q, prefer=[False, True, True])
    np.testing.assert_allclose(pr.lam, [0.0, 0.3405, 0.6405], atol=1e-12)
    assert pr.basis == 0b111 and pr.n_solutions == 2
    # a preference matching neither exactly: the closest active set wins
    pr2 = solve_lcp(BOX, q, prefer=[True, False, True])  # distance 1 to {2}, 2 to {1, 2}
    np.testing.assert_array_equal(pr2.lam, res.lam)
    # deterministic and warm-independent
    for warm in (None, 0, 3, 7):
        again = solve_lcp(BOX, q, warm=warm)
        assert again.lam.tobytes() == res.lam.tobytes() and again.basis == res.basis


def test_sliding_box_sliding_unique() -> None:
    for v, lam in ((1.3, [0.319, 0.0, 0.981]), (-1.3, [0.319, 0.981, 0.0])):
        q = _box_q(v)
        res = solve_lcp(BOX, q, C=[[0.0, 1.0, -1.0]])
        assert res.status is LCPStatus.SOLVED and res.n_solutions == 1 and not res.ambiguous_Clam
        np.testing.assert_allclose(res.lam, lam, atol=1e-12)
        assert len(_brute_force_vertices(BOX, q)) == 1


def test_sliding_box_batch_counts_match_brute_force() -> None:
    rng = np.random.default_rng(1)
    v = rng.normal(0.0, 1.0, 200)
    v[:3] = [0.0, 0.981, -0.981]  # the degenerate corners
    Q = np.stack([_box_q(x) for x in v])
    C = np.array([[0.0, 1.0, -1.0], [0.0, 1.0, 1.0]])
    res = solve_lcp_batch(BOX, Q, C=C)
    assert (res.status == LCPStatus.SOLVED).all()
    for s in range(len(v)):
        sols = _brute_force_vertices(BOX, Q[s])
        assert res.n_solutions[s] == len(sols), (v[s], sols)
        cl = np.array([C @ x for x in sols])
        assert res.ambiguous_Clam[s] == bool((np.ptp(cl, axis=0) > 1e-9).any())
        best = min(sols, key=lambda x: x.sum())
        np.testing.assert_allclose(res.lam[s], best, atol=1e-12)
    sticking = np.abs(v) < 0.981
    assert (res.n_solutions[sticking] == 2).all() and (res.n_solutions[np.abs(v) > 0.981] == 1).all()
    counts = res.counts()
    assert counts["SOLVED"] == len(v) and counts["multiple_solutions"] == int(np.count_nonzero(res.n_solutions > 1))


# ----------------------------------------------------------------------------- determinism

def _split(F: np.ndarray, Q: np.ndarray, size: int, **kw: object) -> LCPBatchResult:
    parts = []
    for a in range(0, len(Q), size):
        sub = {k: (v[a:a + size] if isinstance(v, np.ndarray) and v.shape[:1] == (len(Q),) else v)
               for k, v in kw.items()}
        Fp = F[a:a + size] if F.ndim == 3 else F
        parts.append(solve_lcp_batch(Fp, Q[a:a + size], **sub))  # type: ignore[arg-type]
    return _concat(parts)


@pytest.mark.parametrize("case", ["box", "p5", "perF", "lemke", "nonp5"])
def test_batch_split_bit_identical(case: str) -> None:
    rng = np.random.default_rng(7)
    S = 1000
    kw: dict[str, object] = {}
    if case == "box":
        v = rng.normal(0.0, 1.0, S)
        F, Q = BOX, np.column_stack([np.full(S, 0.981), v, -v])
        kw = {"C": np.array([[0.0, 1.0, -1.0]]), "prefer": rng.random((S, 3)) < 0.5}
    elif case in ("p5", "lemke"):
        L = np.eye(5) + 0.3 * np.tril(rng.normal(size=(5, 5)), -1)
        F = L @ L.T
        Q = rng.normal(0.0, 1.0, (S, 5))
        kw = {"warm": rng.integers(-1, 32, S)}
        if case == "lemke":
            kw["method"] = "lemke"
    elif case == "perF":
        F = BOX[None] + 0.05 * rng.normal(size=(S, 3, 3))
        F[::3] = F[0]  # some repeated matrices (structure reuse)
        F[1::3] = F[1]
        Q = rng.normal(0.0, 1.0, (S, 3))
    else:
        F = rng.integers(-1, 2, (5, 5)).astype(float)
        Q = rng.integers(-2, 3, (S, 5)).astype(float)  # many degenerate ties
        kw = {"C": rng.normal(size=(2, 5))}
    whole = solve_lcp_batch(F, Q, **kw)  # type: ignore[arg-type]
    _assert_bit_identical(whole, _split(F, Q, 7, **kw))
    if case == "nonp5":  # ~200 of the 1000 samples are decided by LP: the checks below on the first 150
        S, Q = 150, Q[:150]
        whole = solve_lcp_batch(F, Q, **kw)  # type: ignore[arg-type]
    _assert_bit_identical(whole, solve_lcp_batch(F, Q, **kw))  # type: ignore[arg-type]
    if F.ndim == 2 and case != "lemke":
        # per-sample copies of a shared F take the per-sample path: same bits
        Fs = np.repeat(F[None], S, axis=0)
        Fs[0, 0, 0] = np.nextafter(Fs[0, 0, 0], np.inf)  # defeat the "all equal" shortcut
        a = solve_lcp_batch(Fs[1:], Q[1:], **{k: (v[1:] if isinstance(v, np.ndarray) and v.shape[:1] == (S,) else v)
                                                for k, v in kw.items()})  # type: ignore[arg-type]
        b = solve_lcp_batch(Fs, Q, **kw)  # type: ignore[arg-type]
        for k, arr in _fields(a).items():
            assert arr.tobytes() == _fields(b)[k][1:].tobytes(), k


# ----------------------------------------------------------------------------- honesty

@pytest.mark.parametrize("method", ["auto", "enum", "lemke"])
def test_no_solution(method: str) -> None:
    res = solve_lcp([[-1.0]], [-1.0], method=method)  # w = -lam - 1 < 0 for every lam >= 0
    assert res.status is LCPStatus.NO_SOLUTION and not res.solved
    assert np.isnan(res.lam).all() and np.isnan(res.w).all() and res.basis == -1
    if method == "lemke":
        assert res.farkas is not None and res.farkas[0] > 0
    # a 2x2 infeasible one: w1 = -lam1 - lam2 - 1
    F = np.array([[-1.0, -1.0], [0.0, 1.0]])
    q = np.array([-1.0, 0.5])
    r2 = solve_lcp(F, q, method=method)
    assert r2.status is LCPStatus.NO_SOLUTION and np.isnan(r2.lam).all()
    assert not _brute_force_has_solution(F, q)


def test_iteration_cap_is_failed_not_solved() -> None:
    n = 6
    M = np.eye(n) + 2.0 * np.triu(np.ones((n, n)), 1)  # Murty: 2^n pivots
    q = -np.array([126.0, 124, 120, 112, 96, 64])
    res = solve_lcp(M, q, method="lemke", max_iter=10)
    assert res.status is LCPStatus.FAILED and np.isnan(res.lam).all()
    assert solve_lcp(M, q, method="lemke").status is LCPStatus.SOLVED


def test_p_matrix_never_no_solution_and_batch_mixed_status() -> None:
    F = np.array([[-1.0]])
    Q = np.array([[-1.0], [1.0], [0.0]])
    res = solve_lcp_batch(F, Q)
    assert list(res.status) == [LCPStatus.NO_SOLUTION, LCPStatus.SOLVED, LCPStatus.SOLVED]
    assert res.status.dtype == np.int8 and res.solved.tolist() == [False, True, True]
    assert res.result(0).status is LCPStatus.NO_SOLUTION and res.result(1).certificate.passed
    assert res.counts()["NO_SOLUTION"] == 1


def test_solver_field_and_lp_fallback() -> None:
    """lcp_Pang_isolated_sol_perturbed-like: degenerate blocks, decided by LP."""
    F = np.array([[0.0, -1.0, -1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    q = np.array([-1e-4, -1.0, 1.0])
    res = solve_lcp(F, q, method="enum")
    assert res.status is LCPStatus.NO_SOLUTION and res.solver is LCPSolver.LP


# ----------------------------------------------------------------------------- validation

def test_input_validation() -> None:
    F = np.eye(2)
    with pytest.raises(ShapeError, match="q must have shape"):
        solve_lcp_batch(F, np.zeros(2))
    with pytest.raises(ShapeError, match="F is 2 x 2 but q has n = 3"):
        solve_lcp_batch(F, np.zeros((4, 3)))
    with pytest.raises(ShapeError, match="F has 3 samples but q has 4"):
        solve_lcp_batch(np.zeros((3, 2, 2)), np.zeros((4, 2)))
    with pytest.raises(ShapeError, match="square"):
        solve_lcp(np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ModelError, match="non-finite"):
        solve_lcp_batch(F, np.array([[0.0, np.nan]]))
    with pytest.raises(ModelError, match="method must be"):
        solve_lcp(F, np.zeros(2), method="pgs")
    with pytest.raises(ModelError, match="tol"):
        solve_lcp(F, np.zeros(2), tol=0.0)
    with pytest.raises(ModelError, match="warm basis indices"):
        solve_lcp(F, np.zeros(2), warm=4)
    with pytest.raises(ShapeError, match="prefer"):
        solve_lcp_batch(F, np.zeros((3, 2)), prefer=np.ones((2, 2), bool))
    with pytest.raises(ShapeError, match="C must have shape"):
        solve_lcp(F, np.zeros(2), C=np.ones((1, 3)))
    with pytest.raises(ModelTypeError):
        solve_lcp(F, "0 0")  # type: ignore[arg-type]
    with pytest.raises(ModelError, match="n <= 16"):
        solve_lcp(np.eye(17), np.zeros(17), method="enum")
    with pytest.raises(SdlcsError):
        solve_lcp(F, np.zeros(3))
    assert len(solve_lcp_batch(F, np.zeros((0, 2)))) == 0
