"""Every numba kernel of the evaluation: the certified LCP solvers and the fused Monte Carlo rollout.

Why one module
--------------
All kernels are ``njit(cache=True)``.  To decide whether a cached function is stale, numba
checks only the source file it is defined in (modification time and size): the kernels it
calls are compiled into it (inlined, or linked into its machine code) and the module-level
constants it reads are frozen into it, neither being recorded, so a cached caller in one
file silently keeps the old code of a callee, or the old value of a constant, edited in
another file (numba's documented cache limitations).  The LCP solver and the rollout kernel
share their pieces (the factorization of the principal blocks, the sign test, the choice
rule, the C λ range test, the status values), so all of them are defined here: editing any
of them invalidates the cache of every kernel that could contain it.
:mod:`sdlcs.evaluation.lcp` is the Python API (validation, results, the LP fallbacks) and
the specification of the solver; :mod:`sdlcs.evaluation.montecarlo` prepares the arrays of
:func:`rollout_kernel` and calls it.

Every kernel is single-threaded, without ``fastmath`` and without ``parallel``, so its
results are a function of its inputs, bit for bit.  The status values :data:`SOLVED`,
:data:`NO_SOLUTION`, :data:`FAILED` and the solver values :data:`SOLVER_ENUM`,
:data:`SOLVER_LEMKE`, :data:`SOLVER_LP` are defined here once; ``LCPStatus`` and
``LCPSolver`` of :mod:`sdlcs.evaluation.lcp` take their values from them.

The LCP kernels
---------------
The methods, the certificate, the statuses and the choice among several solutions are
specified in the docstring of :mod:`sdlcs.evaluation.lcp`; here is how they are built.

- :func:`basis_tables` lists the 2^n complementary bases (popcount, members, packed offsets
  of the block inverses).
- :func:`fill_structure` factors every principal block F_BB by complete-pivoting
  Gauss-Jordan (its kernel ``_factor_blocks``): the inverse of a nonsingular block, the left
  null vectors of a singular one, the condition numbers, and whether F is a P-matrix.
- :func:`enum_batch` enumerates over a batch with one F (factored once) or one F per sample
  (factored again only when the bits of F change): ``_enum_one`` tries the bases
  (``_try_basis``: ``lam_B = -F_BB^-1 q_B``, the sign test ``_sign_test``, then the
  certificate ``_certify_kernel``), removes duplicates, tracks the C λ range
  (``_c_extend``, ``_c_spread``) and applies the choice rule (``_better``).
- :func:`lemke_batch` runs Lemke's method (``_lemke_one``) with the re-solve of the final
  basis and the Farkas test of a secondary ray.
- Both batch kernels end with the same write-out, ``_store_certified``: for every sample
  the certificate of the returned point recomputed from the data, or NaN if unsolved.
- :func:`undecided_bases` lists the bases of one sample that enumeration could not decide,
  the LPs :mod:`sdlcs.evaluation.lcp` then solves.

Why numba: against a vectorised NumPy enumeration with the same precomputed inverses (the
"numpy enum" column of the speed table in :mod:`sdlcs.evaluation.lcp`) these kernels do
more work (counting, C λ, degeneracy, the scaled certificate) and are still on par at
n <= 3 (1.0-1.3x) and 3-10x faster at n = 5, and they need no (S, n) temporaries per basis.

The fused rollout kernel
------------------------
One call of :func:`rollout_kernel` rolls out a whole block of samples, :data:`LANES` of
them side by side ("lanes"; the inner loops run over the lanes, so that they vectorize).
Per sample it builds the sampled C, F and h and factors the principal blocks of F once
(at every step with ``per_step_params``; only the blocks that contain a sampled entry, the
others are factored once); then, step by step for all lanes, it forms ``q``, solves the
LCPs, advances the states; at the end it checks the state inequalities and adds the
trajectories to the block's partial sums.  Nothing of size (S, N, ...) is allocated
unless the trajectories are asked for.

The enumeration is that of the LCP kernels above, ported operation by operation so that
the results are bit-identical; the pieces that need no lanes are called as they are.
:func:`factor_all` and :func:`factor_lanes` are :func:`fill_structure` (block by block;
blocks of one and two members written out, larger ones by ``_factor_blocks``),
``_vec_basis`` is ``_try_basis`` (with its ``_sign_test``) and ``_certify_kernel`` for one
basis and all lanes, and the choice per lane is ``_enum_one`` (with its ``_better``,
``_c_extend`` and ``_c_spread``) with the certificate of :func:`enum_batch`: the same scaled
certificate and tolerances, the same statuses, for a P-matrix the same search order (the
previous step's basis as warm start, then the guess ``{i : q_i < 0}``, then basis-index
order), and for other matrices the full enumeration with duplicate removal,
``n_solutions``, ``ambiguous_Clam`` and the same choice rule (plan's active set by Hamming
distance, then smallest ``sum(λ)``, then lowest basis index).  What only speeds things
up: a basis is evaluated for all lanes when the first lane needs it (a P-matrix lane
usually needs only its warm basis), the certificate is skipped for a basis that no lane
passes the sign test of, the consistency test of singular blocks is only run when no
basis gives a solution (it only decides between FAILED and NO_SOLUTION), and the
certificate of the chosen point is kept from its enumeration instead of being recomputed
(same function, same input).

Samples the kernel does not decide are flagged ``fallback`` and left to the general path
(:func:`sdlcs.evaluation.montecarlo.rollout_block` with ``engine="reference"``): those where the
enumeration ends FAILED on a degenerate problem, which :mod:`sdlcs.evaluation.lcp` then decides by
one LP per basis.  A sample whose q or state becomes non-finite (a diverging rollout) is
unsolved and not rolled on: ``lam = 0`` and NaN states from then on, in both paths.

Arithmetic order: every matrix-vector product is a left-to-right sum over the columns,
``q = ((D x + E u) + h) - shift (+ Lv v)`` and ``x' = (((A x + B u) + C λ) + g) (+ Lw w)``;
the general path (:func:`sdlcs.evaluation.step.lcs_step` with
:func:`sdlcs.evaluation.step.matvec_lr`) uses the same order, so the two agree bit for bit.
Exact zeros of A, C, D, Lw, Lv, F and of the inequality rows are skipped, which for finite
data can only change the sign of a zero sum.

Random numbers: :func:`standard_normals` is NumPy's ``Generator(SFC64)`` normal stream,
compiled (see there).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from sdlcs.evaluation.jitcache import announce_compiles, ensure_cache_location

# before any @njit(cache=True): a cache folder that takes files, and one notice of a compile
announce_compiles(__name__, ensure_cache_location(__file__))

__all__ = [
    # constants
    "SOLVED", "NO_SOLUTION", "FAILED", "SOLVER_ENUM", "SOLVER_LEMKE", "SOLVER_LP", "RANK_TOL", "LANES",
    # the LCP kernels
    "basis_tables", "fill_structure", "enum_batch", "lemke_batch", "undecided_bases",
    # the fused rollout
    "rollout_kernel", "rollout_switches", "rollout_callees", "prepare_rollout", "sample_stats", "finish_sums", "factor_all", "factor_lanes", "dependent_blocks",
    "standard_normals",
    # re-verification
    "verify_kernel", "VERIFY_FAMILIES",
]

#: Status of one LCP (``LCPStatus`` of :mod:`sdlcs.evaluation.lcp`): certified solution,
#: proved to have none, neither.
SOLVED, NO_SOLUTION, FAILED = 0, 1, 2
#: The solver that decided a sample (``LCPSolver``): enumeration, Lemke, one LP per basis.
SOLVER_ENUM, SOLVER_LEMKE, SOLVER_LP = 0, 1, 2
#: Relative pivot threshold below which a principal block counts as singular.
RANK_TOL = 1e-12
# outcome of one basis: certified, cleanly rejected, undecided (round-off level)
_OK, _REJECT, _UNCLEAN = 0, 1, 2


@lru_cache(maxsize=None)
def basis_tables(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 2^n complementary bases of an n-contact LCP, as the kernels index them.

    Basis ``b`` is the set ``B = {i : bit i of b}`` (the contacts with lambda basic).  The
    arrays are read-only and cached per n.

    Parameters
    ----------
    n : int

    Returns
    -------
    kk : ndarray of int64, shape (2^n,)
        ``|B|`` of every basis.
    members : ndarray of int64, shape (2^n, n)
        The members of every basis in increasing order (then the others).
    off : ndarray of int64, shape (2^n + 1,)
        Packed offsets: block b's inverse (or null vectors) is stored at ``off[b]:off[b+1]``.
    """
    nb = 1 << n
    bits = (np.arange(nb, dtype=np.int64)[:, None] >> np.arange(n, dtype=np.int64)) & 1
    kk = bits.sum(axis=1).astype(np.int64)
    members = np.argsort(1 - bits, axis=1, kind="stable").astype(np.int64)
    off = np.zeros(nb + 1, dtype=np.int64)
    np.cumsum(kk * kk, out=off[1:])
    for a in (kk, members, off):
        a.setflags(write=False)
    return kk, np.ascontiguousarray(members), off


# =====================================================================================
# the LCP kernels (specification: the docstring of sdlcs.evaluation.lcp)
# =====================================================================================


@njit(cache=True)
def _factor_blocks(F, kk, members, off, rank_tol, lo, hi, inv, regular, nnull, cond, W, X,
                   cperm):  # pragma: no cover - numba
    """Factor the principal blocks F_BB, ``lo <= b < hi`` (b >= 1), by complete-pivoting Gauss-Jordan.

    The kernel of :func:`fill_structure`, shared with the fused rollout kernel
    (:func:`factor_all`, :func:`factor_lanes`) so that both do exactly the same operations.

    Parameters
    ----------
    F : ndarray, shape (n, n)
    kk, members, off : ndarray of int64
        The basis tables (:func:`basis_tables`).
    rank_tol : float
        A pivot ``<= rank_tol * max|F_BB|`` ends the elimination (rank r < |B|).
    lo, hi : int
        The bases to factor.
    inv, regular, nnull, cond : ndarray
        Receive, for each b: at ``inv[off[b]:]`` the inverse (row-major) of a nonsingular
        block or the ``nnull[b] = |B| - r`` left null vectors (max-norm 1) of a singular one;
        ``regular[b]``; ``cond[b]``, the infinity-norm condition number (inf if singular).
    W, X : ndarray, shape (n, n)
        Scratch.
    cperm : ndarray of int64, shape (n,)
        Scratch.

    Returns
    -------
    bool
        Whether every block is nonsingular with a positive determinant.
    """
    is_p = True
    for b in range(lo, hi):
        k = kk[b]
        amax = 0.0
        for a in range(k):
            ia = members[b, a]
            for c in range(k):
                v = F[ia, members[b, c]]
                W[a, c] = v
                X[a, c] = 1.0 if a == c else 0.0
                if abs(v) > amax:
                    amax = abs(v)
            cperm[a] = a
        thr = rank_tol * amax
        sgn = 1.0
        r = k
        for j in range(k):
            best = -1.0
            p = j
            pc = j
            for i in range(j, k):
                for c in range(j, k):
                    v = abs(W[i, c])
                    if v > best:
                        best = v
                        p = i
                        pc = c
            if best <= thr:
                r = j
                break
            if p != j:
                for c in range(k):
                    t = W[p, c]
                    W[p, c] = W[j, c]
                    W[j, c] = t
                    t = X[p, c]
                    X[p, c] = X[j, c]
                    X[j, c] = t
                sgn = -sgn
            if pc != j:
                for i in range(k):
                    t = W[i, pc]
                    W[i, pc] = W[i, j]
                    W[i, j] = t
                ti = cperm[pc]
                cperm[pc] = cperm[j]
                cperm[j] = ti
                sgn = -sgn
            piv = W[j, j]
            if piv < 0.0:
                sgn = -sgn
            for c in range(k):
                W[j, c] = W[j, c] / piv
                X[j, c] = X[j, c] / piv
            for i in range(k):
                if i != j:
                    f = W[i, j]
                    if f != 0.0:
                        for c in range(k):
                            W[i, c] -= f * W[j, c]
                            X[i, c] -= f * X[j, c]
        base = off[b]
        if r == k:
            regular[b] = True
            nnull[b] = 0
            if sgn < 0.0:
                is_p = False
            for j in range(k):
                row = cperm[j]
                for c in range(k):
                    inv[base + row * k + c] = X[j, c]
            na = 0.0
            ni = 0.0
            for a in range(k):
                sa = 0.0
                si = 0.0
                for c in range(k):
                    sa += abs(F[members[b, a], members[b, c]])
                    si += abs(inv[base + a * k + c])
                na = max(na, sa)
                ni = max(ni, si)
            cond[b] = na * ni
        else:
            cond[b] = np.inf
            regular[b] = False
            nnull[b] = k - r
            is_p = False
            for t2 in range(k - r):
                m = 0.0
                for c in range(k):
                    if abs(X[r + t2, c]) > m:
                        m = abs(X[r + t2, c])
                if m == 0.0:
                    m = 1.0
                for c in range(k):
                    inv[base + t2 * k + c] = X[r + t2, c] / m
    return is_p


@njit(cache=True)
def fill_structure(F, kk, members, off, rank_tol, inv, regular, nnull, cond, W, X, cperm):  # pragma: no cover - numba
    """Factor every principal block F_BB; return whether F is a P-matrix.

    Parameters
    ----------
    F : ndarray, shape (n, n)
    kk, members, off : ndarray of int64
        The basis tables (:func:`basis_tables`).
    rank_tol : float
        Relative pivot threshold (:data:`RANK_TOL`).
    inv : ndarray, shape (off[2^n],)
        Receives, for a nonsingular block b, its inverse row-major at ``inv[off[b]:]``; for
        a singular one (complete-pivoting rank < |B|) its ``nnull[b]`` left null vectors
        (max-norm 1).
    regular, nnull, cond : ndarray, shape (2^n,)
        Receive whether each block is nonsingular, its null-space dimension and its
        infinity-norm condition number (inf if singular).
    W, X : ndarray, shape (n, n)
        Scratch.
    cperm : ndarray of int64, shape (n,)
        Scratch.

    Returns
    -------
    bool
        Whether every principal minor is positive.  See ``_factor_blocks``.
    """
    regular[0] = True
    nnull[0] = 0
    cond[0] = 1.0
    return _factor_blocks(F, kk, members, off, rank_tol, 1, kk.shape[0], inv, regular, nnull, cond, W, X, cperm)


@njit(cache=True)
def _certify_kernel(F, fmax, sq, q, lam, tol, w):  # pragma: no cover - numba
    """Check a clipped ``lam`` against the data; fill ``w = F lam + q``.

    Returns (code, lam_min, w_min, comp_max, s_lam, s_w) with code _OK, _REJECT (a sign
    condition fails by more than tol) or _UNCLEAN (only complementarity fails).
    """
    n = q.shape[0]
    lmin = np.inf
    lmax = 0.0
    for i in range(n):
        v = lam[i]
        if v < lmin:
            lmin = v
        if abs(v) > lmax:
            lmax = abs(v)
    s_lam = max(1.0, lmax)
    s_w = max(sq, fmax * lmax)
    wmin = np.inf
    comp = 0.0
    finite = True
    for i in range(n):
        s = q[i]
        for j in range(n):
            s += F[i, j] * lam[j]
        w[i] = s
        if s < wmin:
            wmin = s
        c = abs(lam[i] * s)
        if c > comp:
            comp = c
        if not (np.isfinite(s) and np.isfinite(lam[i])):
            finite = False
    code = _OK
    if not finite or not (lmin >= -tol * s_lam and wmin >= -tol * s_w):
        code = _REJECT
    elif not (comp <= tol * s_lam * s_w):
        code = _UNCLEAN
    return code, lmin, wmin, comp, s_lam, s_w


@njit(cache=True, inline="always")
def _sign_test(vmin, vmax, cond_b, tol):  # pragma: no cover - numba
    """The sign test of :func:`_try_basis` on ``lam_B = -F_BB^-1 q_B``.

    ``vmin = min(0, min lam_B)``, ``vmax = max|lam_B|``, ``cond_b = cond(F_BB)``.  Returns
    (code, margin) with ``margin = max(tol, 1e3 eps cond_b)`` and code _OK, _REJECT (``vmin``
    below ``-margin`` times the scale) or _UNCLEAN (below ``-tol`` only).  Shared with
    the fused rollout kernel.
    """
    margin = max(tol, 2.3e-13 * cond_b)
    m1 = max(1.0, vmax)
    code = _OK
    if vmin < -tol * m1:
        code = _REJECT if vmin < -margin * m1 else _UNCLEAN
    return code, margin


@njit(cache=True)
def _try_basis(b, F, fmax, sq, kk, members, off, inv, cond, q, tol, lam, w):  # pragma: no cover - numba
    """Evaluate the regular basis b: lam_B = -F_BB^-1 q_B, lam_N = 0, then certify.

    A sign violation counts as a clean rejection (_REJECT) only if it exceeds
    ``max(tol, 1e3 eps cond(F_BB))`` times its scale, i.e. clearly more than the round-off of
    the block solve; smaller violations are _UNCLEAN (undecided).
    """
    n = q.shape[0]
    k = kk[b]
    base = off[b]
    for i in range(n):
        lam[i] = 0.0
    vmin = 0.0
    vmax = 0.0
    for a in range(k):
        s = 0.0
        rb = base + a * k
        for c in range(k):
            s += inv[rb + c] * q[members[b, c]]
        v = -s
        lam[members[b, a]] = v
        if v < vmin:
            vmin = v
        if abs(v) > vmax:
            vmax = abs(v)
    code, margin = _sign_test(vmin, vmax, cond[b], tol)
    if code != _OK:
        return code, 0.0, 0.0, 0.0, 0.0, 0.0
    for a in range(k):
        i = members[b, a]
        if lam[i] <= 0.0:
            lam[i] = 0.0
    code, lmin, wmin, comp, s_lam, s_w = _certify_kernel(F, fmax, sq, q, lam, tol, w)
    if code == _REJECT and wmin >= -margin * s_w:
        code = _UNCLEAN
    return code, lmin, wmin, comp, s_lam, s_w


@njit(cache=True)
def _consistent(b, kk, members, off, inv, nnull, q, ctol):  # pragma: no cover - numba
    """Whether q_B lies in the range of the singular block F_BB (to ctol)."""
    k = kk[b]
    base = off[b]
    for t in range(nnull[b]):
        s = 0.0
        for c in range(k):
            s += inv[base + t * k + c] * q[members[b, c]]
        if abs(s) > ctol:
            return False
    return True


@njit(cache=True, inline="always")
def _popcount(x):  # pragma: no cover - numba
    c = 0
    while x:
        x &= x - 1
        c += 1
    return c


@njit(cache=True, inline="always")
def _c_extend(s, sa, first, lo, hi, cscale):  # pragma: no cover - numba
    """Add a candidate's ``s = (C lam)_r`` to the range ``[lo, hi]`` of row r (``[s, s]`` if ``first``).

    ``sa = (|C| lam)_r``.  Returns the new ``(lo, hi, max(cscale, sa))``.  Shared with
    the fused rollout kernel.
    """
    if sa > cscale:
        cscale = sa
    if first:
        return s, s, cscale
    if s < lo:
        lo = s
    if s > hi:
        hi = s
    return lo, hi, cscale


@njit(cache=True, inline="always")
def _c_spread(clo, chi, m, cscale, tol):  # pragma: no cover - numba
    """Whether the candidates differ in C lam: ``chi[t] - clo[t] > tol * max(1, cscale)`` for a t < m."""
    lim = tol * max(1.0, cscale)
    for t in range(m):
        if chi[t] - clo[t] > lim:
            return True
    return False


@njit(cache=True, inline="always")
def _better(act, tot, prefer, best_act, best_sum, tol):  # pragma: no cover - numba
    """Whether a new distinct solution beats the chosen one, by the rule of :mod:`sdlcs.evaluation.lcp`.

    ``act``/``best_act`` are the active-set masks and ``tot``/``best_sum`` the ``sum(lam)`` of
    the new and the chosen solution: the active set nearer (Hamming) to the ``prefer`` mask
    (if >= 0) wins, then the clearly smaller sum; a tie keeps the chosen one (the lower basis
    index).  Shared with the fused rollout kernel.
    """
    if prefer >= 0:
        dn = _popcount(act ^ prefer)
        do = _popcount(best_act ^ prefer)
        if dn != do:
            return dn < do
    return tot < best_sum - tol * max(1.0, best_sum)


@njit(cache=True)
def _enum_one(F, fmax, is_p, kk, members, off, inv, regular, nnull, cond, q, warm, prefer, C, has_c, tol,
              lam, w, best_lam, cand, cslam, csum, cact, clo, chi):  # pragma: no cover - numba
    """Solve one LCP by basis enumeration; the chosen solution is left in ``best_lam``."""
    n = q.shape[0]
    nb = kk.shape[0]
    m = C.shape[0]
    sq = 1.0
    for i in range(n):
        if not np.isfinite(q[i]):
            return FAILED, -1, 0, False, False, 0  # never "proved" on non-finite data
        if abs(q[i]) > sq:
            sq = abs(q[i])
    undecided = False
    ntest = 0
    if is_p:
        guess = 0
        for i in range(n):
            if q[i] < 0.0:
                guess |= 1 << i
        for step in range(nb + 2):
            if step == 0:
                if warm < 0 or warm >= nb:
                    continue
                b = warm
            elif step == 1:
                if guess == warm:
                    continue
                b = guess
            else:
                b = step - 2
                if b == warm or b == guess:
                    continue
            ntest += 1
            code, lmin, wmin, comp, s_lam, s_w = _try_basis(b, F, fmax, sq, kk, members, off, inv, cond, q, tol, lam, w)
            if code == _OK:
                for i in range(n):
                    best_lam[i] = lam[i]
                return SOLVED, b, 1, False, False, ntest
            if code == _UNCLEAN:
                undecided = True
        # A P-matrix LCP always has a solution: never claim NO_SOLUTION here.
        return FAILED, -1, 0, False, True, ntest

    ncand = 0
    best = -1
    best_b = -1
    cscale = 0.0
    ctol = tol * sq
    for b in range(nb):
        ntest += 1
        if not regular[b]:
            if _consistent(b, kk, members, off, inv, nnull, q, ctol):
                undecided = True
            continue
        code, lmin, wmin, comp, s_lam, s_w = _try_basis(b, F, fmax, sq, kk, members, off, inv, cond, q, tol, lam, w)
        if code == _UNCLEAN:
            undecided = True
            continue
        if code != _OK:
            continue
        dup = False
        for j in range(ncand):
            d = 0.0
            for i in range(n):
                e = abs(lam[i] - cand[j, i])
                if e > d:
                    d = e
            if d <= tol * max(s_lam, cslam[j]):
                dup = True
                break
        if dup:
            continue
        tot = 0.0
        act = 0
        for i in range(n):
            cand[ncand, i] = lam[i]
            tot += lam[i]
            if lam[i] > tol * s_lam:
                act |= 1 << i
        cslam[ncand] = s_lam
        csum[ncand] = tot
        cact[ncand] = act
        if has_c:
            for r in range(m):
                s = 0.0
                sa = 0.0
                for i in range(n):
                    s += C[r, i] * lam[i]
                    sa += abs(C[r, i]) * lam[i]
                lo, hi, cscale = _c_extend(s, sa, ncand == 0, clo[r], chi[r], cscale)
                clo[r] = lo
                chi[r] = hi
        if best < 0 or _better(act, tot, prefer, cact[best], csum[best], tol):
            best = ncand
            best_b = b
        ncand += 1
    if ncand == 0:
        if undecided:
            return FAILED, -1, 0, False, True, ntest
        return NO_SOLUTION, -1, 0, False, False, ntest
    for i in range(n):
        best_lam[i] = cand[best, i]
    if has_c:
        amb = _c_spread(clo, chi, m, cscale, tol)
    else:
        amb = ncand > 1
    return SOLVED, best_b, ncand, amb, undecided, ntest


@njit(cache=True)
def _same_bits(Fb, a, b):  # pragma: no cover - numba
    n = Fb.shape[1]
    for i in range(n):
        for j in range(n):
            if Fb[a, i, j] != Fb[b, i, j]:
                return False
    return True


@njit(cache=True)
def _fmax(F):  # pragma: no cover - numba
    m = 0.0
    for i in range(F.shape[0]):
        for j in range(F.shape[1]):
            if abs(F[i, j]) > m:
                m = abs(F[i, j])
    return m


@njit(cache=True, inline="always")
def _scratch(n, nb, ninv):  # pragma: no cover - numba
    """Buffers of one structure and one sample: inv, regular, nnull, cond, W, X, cperm, lam, w."""
    return (np.empty(ninv), np.empty(nb, np.bool_), np.empty(nb, np.int64), np.empty(nb), np.empty((n, n)),
            np.empty((n, n)), np.empty(n, np.int64), np.empty(n), np.empty(n))


@njit(cache=True)
def _store_certified(F3, q, status, tol, w, lam_out, w_out, lmin_o, wmin_o, comp_o, slam_o,
                     sw_o):  # pragma: no cover - numba
    """The write-out of a batch, after the solves: certify the solved samples, NaN the others.

    The certificate of a sample whose status is :data:`SOLVED` is recomputed from the data
    (``_certify_kernel`` on F, q and its ``lam_out`` row), so what is returned is checked
    whatever the solver did; ``w_out`` and the certificate fields get its values.  Every
    field of any other sample is NaN.  ``w`` is scratch (n,).  The one write-out of
    :func:`enum_batch` and :func:`lemke_batch`; one pass for the batch because a call per
    sample (inlined or not) cost 10-20 % of their speed at n = 2.
    """
    n = q.shape[1]
    qs = np.empty(n)  # copies, not views: a view per sample costs its reference counting
    lam = np.empty(n)
    per = F3.shape[0] > 1
    Fs = F3[0]
    fmax = _fmax(Fs)
    for s in range(q.shape[0]):
        if status[s] == SOLVED:
            if per:
                Fs = F3[s]
                fmax = _fmax(Fs)
            sq = 1.0
            for i in range(n):
                qs[i] = q[s, i]
                lam[i] = lam_out[s, i]
                if abs(qs[i]) > sq:
                    sq = abs(qs[i])
            code, lmin, wmin, comp, s_lam, s_w = _certify_kernel(Fs, fmax, sq, qs, lam, tol, w)
            for i in range(n):
                w_out[s, i] = w[i]
            lmin_o[s] = lmin
            wmin_o[s] = wmin
            comp_o[s] = comp
            slam_o[s] = s_lam
            sw_o[s] = s_w
        else:
            for i in range(n):
                lam_out[s, i] = np.nan
                w_out[s, i] = np.nan
            lmin_o[s] = np.nan
            wmin_o[s] = np.nan
            comp_o[s] = np.nan
            slam_o[s] = np.nan
            sw_o[s] = np.nan


@njit(cache=True)
def enum_batch(F3, F3bits, kk, members, off, q, warm, prefer, C, has_c, tol, rank_tol,
                lam_out, w_out, status, basis, nsol, amb, degen, lmin_o, wmin_o, comp_o, slam_o, sw_o,
                iters):  # pragma: no cover - numba
    """Solve S LCPs by basis enumeration (the ``"enum"`` method of :mod:`sdlcs.evaluation.lcp`).

    Parameters
    ----------
    F3 : ndarray, shape (1, n, n) (shared) or (S, n, n)
    F3bits : ndarray of int64
        ``F3.view(np.int64)``: a sample reuses the factorization of the previous one while
        its F has the same bits.
    kk, members, off : ndarray of int64
        The basis tables (:func:`basis_tables`).
    q : ndarray, shape (S, n)
    warm, prefer : ndarray of int64, shape (S,)
        Basis index tried first and the preferred active set as a bit mask (-1: none).
    C : ndarray, shape (m, n)
        The map of the ``ambiguous_Clam`` test (used if ``has_c``).
    has_c : bool
    tol, rank_tol : float
        Certificate tolerance and :data:`RANK_TOL`.
    lam_out, w_out : ndarray, shape (S, n)
    status, basis, nsol, amb, degen, lmin_o, wmin_o, comp_o, slam_o, sw_o, iters : ndarray, shape (S,)
        Receive the fields of ``LCPBatchResult`` of the same names (``nsol`` =
        ``n_solutions``, ``amb`` = ``ambiguous_Clam``, ``degen`` = ``degenerate``, the
        certificate ``lam_min``, ``w_min``, ``comp_max``, ``lam_scale``, ``w_scale``, and
        ``iterations``); NaN rows and certificates where the status is not :data:`SOLVED`.
    """
    S = q.shape[0]
    n = q.shape[1]
    nb = kk.shape[0]
    m = C.shape[0]
    inv, regular, nnull, cond, W, X, cperm, lam, w = _scratch(n, nb, off[nb])
    best_lam = np.empty(n)
    cand = np.empty((nb, n))
    cslam = np.empty(nb)
    csum = np.empty(nb)
    cact = np.empty(nb, np.int64)
    clo = np.empty(max(m, 1))
    chi = np.empty(max(m, 1))
    per = F3.shape[0] > 1
    have = -1
    is_p = False
    fmax = 0.0
    for s in range(S):
        fi = s if per else 0
        if have < 0 or (fi != have and not _same_bits(F3bits, fi, have)):
            is_p = fill_structure(F3[fi], kk, members, off, rank_tol, inv, regular, nnull, cond, W, X, cperm)
            fmax = _fmax(F3[fi])
        have = fi
        Fs = F3[fi]
        qs = q[s]
        st, b, ns, am, dg, nt = _enum_one(Fs, fmax, is_p, kk, members, off, inv, regular, nnull, cond, qs,
                                          warm[s], prefer[s], C, has_c, tol,
                                          lam, w, best_lam, cand, cslam, csum, cact, clo, chi)
        status[s] = st
        basis[s] = b
        nsol[s] = ns
        amb[s] = am
        degen[s] = dg
        iters[s] = nt
        if st == SOLVED:
            for i in range(n):
                lam_out[s, i] = best_lam[i]
    _store_certified(F3, q, status, tol, w, lam_out, w_out, lmin_o, wmin_o, comp_o, slam_o, sw_o)


@njit(cache=True)
def undecided_bases(F, kk, members, off, rank_tol, q, tol):  # pragma: no cover - numba
    """The bases of one LCP that enumeration could not decide, for the LP fallback.

    Parameters
    ----------
    F : ndarray, shape (n, n)
    kk, members, off : ndarray of int64
        The basis tables (:func:`basis_tables`).
    rank_tol, tol : float
    q : ndarray, shape (n,)

    Returns
    -------
    undecided : ndarray of bool, shape (2^n,)
        Singular blocks consistent with q_B, and regular ones not cleanly rejected.
    is_p : bool
        Whether F is a P-matrix.
    """
    n = q.shape[0]
    nb = kk.shape[0]
    inv, regular, nnull, cond, W, X, cperm, lam, w = _scratch(n, nb, off[nb])
    is_p = fill_structure(F, kk, members, off, rank_tol, inv, regular, nnull, cond, W, X, cperm)
    fmax = _fmax(F)
    sq = 1.0
    for i in range(n):
        if abs(q[i]) > sq:
            sq = abs(q[i])
    out = np.zeros(nb, np.bool_)
    for b in range(nb):
        if regular[b]:
            code = _try_basis(b, F, fmax, sq, kk, members, off, inv, cond, q, tol, lam, w)[0]
            out[b] = code != _REJECT
        else:
            out[b] = _consistent(b, kk, members, off, inv, nnull, q, tol * sq)
    return out, is_p


@njit(cache=True)
def _solve_block(F, q, mask, A, rhs, out):  # pragma: no cover - numba
    """Solve F_BB lam_B = -q_B (B = bits of mask) by partial-pivoting elimination.

    Writes the clipped full vector into ``out`` (lam_N = 0); returns False if singular.
    """
    n = q.shape[0]
    k = 0
    idx = np.empty(n, np.int64)
    for i in range(n):
        out[i] = 0.0
        if (mask >> i) & 1:
            idx[k] = i
            k += 1
    amax = 0.0
    for a in range(k):
        rhs[a] = -q[idx[a]]
        for c in range(k):
            A[a, c] = F[idx[a], idx[c]]
            if abs(A[a, c]) > amax:
                amax = abs(A[a, c])
    if k == 0:
        return True
    if amax == 0.0:
        return False
    for j in range(k):
        p = j
        for i in range(j + 1, k):
            if abs(A[i, j]) > abs(A[p, j]):
                p = i
        if abs(A[p, j]) <= 1e-14 * amax:
            return False
        if p != j:
            for c in range(k):
                t = A[p, c]
                A[p, c] = A[j, c]
                A[j, c] = t
            t = rhs[p]
            rhs[p] = rhs[j]
            rhs[j] = t
        for i in range(j + 1, k):
            f = A[i, j] / A[j, j]
            if f != 0.0:
                for c in range(j, k):
                    A[i, c] -= f * A[j, c]
                rhs[i] -= f * rhs[j]
    for a in range(k - 1, -1, -1):
        s = rhs[a]
        for c in range(a + 1, k):
            s -= A[a, c] * out[idx[c]]
        v = s / A[a, a]
        out[idx[a]] = v
    for a in range(k):
        if out[idx[a]] <= 0.0:
            out[idx[a]] = 0.0
    return True


@njit(cache=True)
def _pivot(T, bv, r, e):  # pragma: no cover - numba
    n = T.shape[0]
    ncol = T.shape[1]
    p = T[r, e]
    for c in range(ncol):
        T[r, c] = T[r, c] / p
    bv[r] = bv[r] / p
    T[r, e] = 1.0
    for i in range(n):
        if i != r:
            f = T[i, e]
            if f != 0.0:
                for c in range(ncol):
                    T[i, c] -= f * T[r, c]
                bv[i] -= f * bv[r]
                T[i, e] = 0.0


@njit(cache=True)
def _lemke_one(F, fmax, q, warm, tol, max_iter, T, bv, basic, tied, lam, lam2, w, ray, A,
               rhs):  # pragma: no cover - numba
    """Lemke's method for one LCP.

    Returns (status, basis_mask, iterations, farkas_ok, code-values...) and leaves the
    solution in ``lam`` and, after a ray, the Farkas candidate in ``ray``.
    """
    n = q.shape[0]
    z0 = 2 * n
    sq = 1.0
    qmin = np.inf
    for i in range(n):
        ray[i] = np.nan
    for i in range(n):
        if not np.isfinite(q[i]):
            return FAILED, -1, 0
        if abs(q[i]) > sq:
            sq = abs(q[i])
        if q[i] < qmin:
            qmin = q[i]
    # warm basis, then the trivial solution
    if warm >= 0 and warm < (1 << n):
        if _solve_block(F, q, warm, A, rhs, lam):
            code = _certify_kernel(F, fmax, sq, q, lam, tol, w)[0]
            if code == _OK:
                return SOLVED, warm, 0
    for i in range(n):
        lam[i] = 0.0
    if qmin >= 0.0 or _certify_kernel(F, fmax, sq, q, lam, tol, w)[0] == _OK:
        return SOLVED, 0, 0
    # pivot on the problem scaled by 1/max|F| (same lam; w and z0 scaled), so that the
    # pivot and tie tolerances below are relative to the data
    alpha = fmax if fmax > 0.0 else 1.0
    ncol = 2 * n + 1
    for i in range(n):
        for c in range(ncol):
            T[i, c] = 0.0
        T[i, i] = 1.0
        for j in range(n):
            T[i, n + j] = -F[i, j] / alpha
        T[i, z0] = -1.0
        bv[i] = q[i] / alpha
        basic[i] = i
    r = 0
    for i in range(n):
        if q[i] <= q[r]:
            r = i  # ties: the largest index is lexicographically smallest
    _pivot(T, bv, r, z0)
    leaving = basic[r]
    basic[r] = z0
    e = n + leaving
    it = 1
    solved = False
    while it < max_iter:
        colmax = 0.0
        for i in range(n):
            if abs(T[i, e]) > colmax:
                colmax = abs(T[i, e])
        ptol = 1e-12 * max(1.0, colmax)
        theta = np.inf
        for i in range(n):
            if T[i, e] > ptol:
                rt = max(bv[i], 0.0) / T[i, e]
                if rt < theta:
                    theta = rt
        if theta == np.inf:
            break  # secondary ray
        ttol = 1e-10 * max(1.0, theta)
        nt = 0
        zrow = -1
        for i in range(n):
            if T[i, e] > ptol and max(bv[i], 0.0) / T[i, e] <= theta + ttol:
                tied[nt] = i
                nt += 1
                if basic[i] == z0:
                    zrow = i
        if zrow >= 0:
            r = zrow
        else:
            col = 0
            while nt > 1 and col < n:
                vmin = np.inf
                for t in range(nt):
                    i = tied[t]
                    v = T[i, col] / T[i, e]
                    if v < vmin:
                        vmin = v
                lim = vmin + 1e-10 * max(1.0, abs(vmin))
                nt2 = 0
                for t in range(nt):
                    i = tied[t]
                    if T[i, col] / T[i, e] <= lim:
                        tied[nt2] = i
                        nt2 += 1
                nt = nt2
                col += 1
            r = tied[0]
            if nt > 1:
                for t in range(1, nt):
                    if T[tied[t], e] > T[r, e]:
                        r = tied[t]
        _pivot(T, bv, r, e)
        leaving = basic[r]
        basic[r] = e
        it += 1
        if leaving == z0:
            solved = True
            break
        e = leaving + n if leaving < n else leaving - n
    if solved:
        mask = 0
        for i in range(n):
            lam2[i] = 0.0
        for i in range(n):
            if basic[i] >= n and basic[i] < 2 * n:
                j = basic[i] - n
                mask |= 1 << j
                lam2[j] = bv[i] if bv[i] > 0.0 else 0.0
        if _solve_block(F, q, mask, A, rhs, lam):
            if _certify_kernel(F, fmax, sq, q, lam, tol, w)[0] == _OK:
                return SOLVED, mask, it
        for i in range(n):
            lam[i] = lam2[i]
        if _certify_kernel(F, fmax, sq, q, lam, tol, w)[0] == _OK:
            return SOLVED, mask, it
        return FAILED, -1, it
    if it >= max_iter:
        return FAILED, -1, it
    # secondary ray in direction of the entering column e
    for i in range(n):
        ray[i] = 0.0
    if e >= n and e < 2 * n:
        ray[e - n] = 1.0
    for i in range(n):
        if basic[i] >= n and basic[i] < 2 * n:
            v = -T[i, e]
            ray[basic[i] - n] = v if v > 0.0 else 0.0
    ymax = 0.0
    for i in range(n):
        if ray[i] > ymax:
            ymax = ray[i]
    if ymax == 0.0:
        for i in range(n):
            ray[i] = np.nan
        return FAILED, -1, it
    y1 = 0.0
    qy = 0.0
    for i in range(n):
        ray[i] = ray[i] / ymax
        y1 += ray[i]
        qy += q[i] * ray[i]
    gmax = -np.inf
    for j in range(n):
        g = 0.0
        for i in range(n):
            g += F[i, j] * ray[i]
        if g > gmax:
            gmax = g
    if gmax <= tol * max(1.0, fmax) * y1 and qy < -tol * sq * y1:
        return NO_SOLUTION, -1, it
    for i in range(n):
        ray[i] = np.nan
    return FAILED, -1, it


@njit(cache=True)
def lemke_batch(F3, q, warm, tol, max_iter, lam_out, w_out, status, basis, iters, lmin_o, wmin_o, comp_o,
                 slam_o, sw_o, farkas):  # pragma: no cover - numba
    """Solve S LCPs by Lemke's method (the ``"lemke"`` method of :mod:`sdlcs.evaluation.lcp`).

    Parameters
    ----------
    F3 : ndarray, shape (1, n, n) (shared) or (S, n, n)
    q : ndarray, shape (S, n)
    warm : ndarray of int64, shape (S,)
        Basis index tried before pivoting (-1: none).
    tol : float
        Certificate tolerance.
    max_iter : int
        Pivot cap.
    lam_out, w_out : ndarray, shape (S, n)
    status, basis, iters, lmin_o, wmin_o, comp_o, slam_o, sw_o : ndarray, shape (S,)
        Receive the fields of ``LCPBatchResult`` of the same names (see :func:`enum_batch`).
    farkas : ndarray, shape (S, n)
        Receives the verified Farkas vector of a secondary ray, NaN elsewhere.
    """
    S = q.shape[0]
    n = q.shape[1]
    T = np.empty((n, 2 * n + 1))
    bv = np.empty(n)
    basic = np.empty(n, np.int64)
    tied = np.empty(n, np.int64)
    lam = np.empty(n)
    lam2 = np.empty(n)
    w = np.empty(n)
    ray = np.empty(n)
    A = np.empty((n, n))
    rhs = np.empty(n)
    per = F3.shape[0] > 1
    fmax = _fmax(F3[0])
    for s in range(S):
        fi = s if per else 0
        Fs = F3[fi]
        if per:
            fmax = _fmax(Fs)
        qs = q[s]
        st, b, it = _lemke_one(Fs, fmax, qs, warm[s], tol, max_iter, T, bv, basic, tied, lam, lam2, w, ray, A, rhs)
        status[s] = st
        basis[s] = b
        iters[s] = it
        for i in range(n):
            farkas[s, i] = ray[i]
        if st == SOLVED:
            for i in range(n):
                lam_out[s, i] = lam[i]
    _store_certified(F3, q, status, tol, w, lam_out, w_out, lmin_o, wmin_o, comp_o, slam_o, sw_o)


# =====================================================================================
# the fused Monte Carlo rollout
# =====================================================================================


def dependent_blocks(nc: int, f_entries: np.ndarray) -> np.ndarray:
    """Bases b >= 1 whose block F_BB contains one of the flat F indices ``f_entries``."""
    out = []
    for b in range(1, 1 << nc):
        for e in f_entries:
            i, j = divmod(int(e), nc)
            if (b >> i) & 1 and (b >> j) & 1:
                out.append(b)
                break
    return np.array(out, dtype=np.int64)


@njit(cache=True, inline="always")
def _gj2_step(piv, p0, p1, px0, px1, o0, o1, ox0, ox1, f):  # pragma: no cover - numba
    """One Gauss-Jordan step of a written-out 2 x 2 block (:func:`_factor`).

    The pivot row ``(p0, p1 | px0, px1)`` of W | X is divided by ``piv``, then, if
    ``f != 0``, ``f`` times it is subtracted from the other row ``(o0, o1 | ox0, ox1)``.
    Returns the new ``p0, p1, px0, px1, o0, o1, ox0, ox1``.
    """
    p0 = p0 / piv
    px0 = px0 / piv
    p1 = p1 / piv
    px1 = px1 / piv
    if f != 0.0:
        o0 -= f * p0
        ox0 -= f * px0
        o1 -= f * p1
        ox1 -= f * px1
    return p0, p1, px0, px1, o0, o1, ox0, ox1


@njit(cache=True, error_model="numpy")  # as factor_lanes, its caller for the marked lanes
def _factor(F, kk, members, off, rank_tol, todo, inv, regular, nnull, cond, pos, W, X, cperm):  # pragma: no cover
    """``fill_structure`` for the blocks in ``todo`` (all b >= 1); returns is_p over all blocks.

    ``pos[b]``: block b is nonsingular with a positive determinant.  Blocks of one and two
    members are written out (the same operations); larger ones are ``_factor_blocks``.
    """
    nb = kk.shape[0]
    for t in range(todo.shape[0]):
        b = todo[t]
        k = kk[b]
        if k == 1:  # the same operations as _factor_blocks, written out
            base = off[b]
            i0 = members[b, 0]
            v = F[i0, i0]
            if abs(v) <= rank_tol * abs(v):
                cond[b] = np.inf
                regular[b] = False
                nnull[b] = 1
                pos[b] = False
                inv[base] = 1.0
            else:
                regular[b] = True
                nnull[b] = 0
                pos[b] = not (v < 0.0)
                iv = 1.0 / v
                inv[base] = iv
                cond[b] = abs(v) * abs(iv)
        elif k == 2:  # the same operations as _factor_blocks, written out
            base = off[b]
            m0 = members[b, 0]
            m1 = members[b, 1]
            w00 = F[m0, m0]
            w01 = F[m0, m1]
            w10 = F[m1, m0]
            w11 = F[m1, m1]
            x00 = 1.0
            x01 = 0.0
            x10 = 0.0
            x11 = 1.0
            amax = 0.0
            if abs(w00) > amax:
                amax = abs(w00)
            if abs(w01) > amax:
                amax = abs(w01)
            if abs(w10) > amax:
                amax = abs(w10)
            if abs(w11) > amax:
                amax = abs(w11)
            cp0 = 0
            cp1 = 1
            thr = rank_tol * amax
            sgn = 1.0
            r = 2
            best = -1.0
            p = 0
            pc = 0
            if abs(w00) > best:
                best = abs(w00)
            if abs(w01) > best:
                best = abs(w01)
                pc = 1
            if abs(w10) > best:
                best = abs(w10)
                p = 1
                pc = 0
            if abs(w11) > best:
                best = abs(w11)
                p = 1
                pc = 1
            if best <= thr:
                r = 0
            else:
                if p != 0:
                    w00, w10 = w10, w00
                    w01, w11 = w11, w01
                    x00, x10 = x10, x00
                    x01, x11 = x11, x01
                    sgn = -sgn
                if pc != 0:
                    w00, w01 = w01, w00
                    w10, w11 = w11, w10
                    cp0, cp1 = cp1, cp0
                    sgn = -sgn
                if w00 < 0.0:
                    sgn = -sgn
                w00, w01, x00, x01, w10, w11, x10, x11 = _gj2_step(w00, w00, w01, x00, x01, w10, w11, x10, x11, w10)
                best = -1.0
                if abs(w11) > best:
                    best = abs(w11)
                if best <= thr:
                    r = 1
                else:
                    if w11 < 0.0:
                        sgn = -sgn
                    w10, w11, x10, x11, w00, w01, x00, x01 = _gj2_step(w11, w10, w11, x10, x11, w00, w01, x00, x01,
                                                                       w01)
            if r == 2:
                regular[b] = True
                nnull[b] = 0
                pos[b] = sgn > 0.0
                inv[base + cp0 * 2] = x00
                inv[base + cp0 * 2 + 1] = x01
                inv[base + cp1 * 2] = x10
                inv[base + cp1 * 2 + 1] = x11
                na = 0.0
                ni = 0.0
                na = max(na, (0.0 + abs(F[m0, m0])) + abs(F[m0, m1]))
                ni = max(ni, (0.0 + abs(inv[base])) + abs(inv[base + 1]))
                na = max(na, (0.0 + abs(F[m1, m0])) + abs(F[m1, m1]))
                ni = max(ni, (0.0 + abs(inv[base + 2])) + abs(inv[base + 3]))
                cond[b] = na * ni
            else:
                cond[b] = np.inf
                regular[b] = False
                nnull[b] = 2 - r
                pos[b] = False
                if r == 0:
                    inv[base] = 1.0
                    inv[base + 1] = 0.0
                    inv[base + 2] = 0.0
                    inv[base + 3] = 1.0
                else:
                    m = 0.0
                    if abs(x10) > m:
                        m = abs(x10)
                    if abs(x11) > m:
                        m = abs(x11)
                    if m == 0.0:
                        m = 1.0
                    inv[base] = x10 / m
                    inv[base + 1] = x11 / m
        else:
            pos[b] = _factor_blocks(F, kk, members, off, rank_tol, b, b + 1, inv, regular, nnull, cond, W, X, cperm)
    is_p = True
    for b in range(1, nb):
        if not pos[b]:
            is_p = False
    return is_p


@njit(cache=True, error_model="numpy")  # a marked lane may divide by zero: no exception
def factor_lanes(FS, nv, kk, members, off, rank_tol, todo, invS, condS, regS, nnullS, posS, ispS, fmaxS,
                  WL, XL, lw, li, cpl, Fs1, inv1, reg1, nnull1, cond1, pos1, W, X, cperm, todo1):  # pragma: no cover
    """:func:`_factor` of the blocks in ``todo`` for lanes 0..nv-1 side by side; then is_p and max|F| per lane.

    ``FS[i * nc + j, v]`` is lane v's F.  A block is eliminated for all lanes with the pivots
    that the first lane's complete pivoting picks; a lane whose own search picks another
    pivot (or another rank) is marked and factored again on its own by :func:`_factor`,
    so every lane gets exactly the operations of ``fill_structure``.  Scratch:
    ``WL``, ``XL`` (nc*nc, V), ``lw`` (8, V), ``li`` (2, V), ``cpl`` (nc,), and the one-lane
    buffers of :func:`_factor`.
    """
    nc = Fs1.shape[0]
    nb = kk.shape[0]
    amax = lw[0]
    sgn = lw[1]
    best = lw[2]
    piv = lw[3]
    thr = lw[4]
    fv = lw[5]
    na = lw[6]
    ni = lw[7]
    pidx = li[0]
    bad = li[1]
    for t in range(todo.shape[0]):
        b = todo[t]
        k = kk[b]
        base = off[b]
        for a in range(k):
            cpl[a] = a
            ia = members[b, a]
            for c in range(k):
                src = ia * nc + members[b, c]
                e = a * k + c
                one = 1.0 if a == c else 0.0
                for v in range(nv):
                    WL[e, v] = FS[src, v]
                    XL[e, v] = one
        for v in range(nv):
            amax[v] = 0.0
            sgn[v] = 1.0
            bad[v] = 0
        for e in range(k * k):
            for v in range(nv):
                x = abs(WL[e, v])
                amax[v] = x if x > amax[v] else amax[v]
        for v in range(nv):
            thr[v] = rank_tol * amax[v]
        r = k
        for j in range(k):
            for v in range(nv):
                best[v] = -1.0
                pidx[v] = j * k + j
            for i in range(j, k):
                for c in range(j, k):
                    e = i * k + c
                    for v in range(nv):
                        x = abs(WL[e, v])
                        gt = x > best[v]
                        best[v] = x if gt else best[v]
                        pidx[v] = e if gt else pidx[v]
            ref = -1
            for v in range(nv):
                if bad[v] == 0:
                    ref = v
                    break
            if ref < 0:
                break  # every lane is done again on its own
            if best[ref] <= thr[ref]:  # rank j
                for v in range(nv):
                    bad[v] = bad[v] if best[v] <= thr[v] else 1
                r = j
                break
            pe = pidx[ref]
            for v in range(nv):
                bad[v] = 1 if (best[v] <= thr[v] or pidx[v] != pe) else bad[v]
            p = pe // k
            pc = pe - p * k
            if p != j:
                for c in range(k):
                    e1 = p * k + c
                    e2 = j * k + c
                    for v in range(nv):
                        tw = WL[e1, v]
                        WL[e1, v] = WL[e2, v]
                        WL[e2, v] = tw
                        tx = XL[e1, v]
                        XL[e1, v] = XL[e2, v]
                        XL[e2, v] = tx
                for v in range(nv):
                    sgn[v] = -sgn[v]
            if pc != j:
                for i in range(k):
                    e1 = i * k + pc
                    e2 = i * k + j
                    for v in range(nv):
                        tw = WL[e1, v]
                        WL[e1, v] = WL[e2, v]
                        WL[e2, v] = tw
                ti = cpl[pc]
                cpl[pc] = cpl[j]
                cpl[j] = ti
                for v in range(nv):
                    sgn[v] = -sgn[v]
            ej = j * k + j
            for v in range(nv):
                pv = WL[ej, v]
                piv[v] = pv
                sgn[v] = -sgn[v] if pv < 0.0 else sgn[v]
            for c in range(k):
                e = j * k + c
                for v in range(nv):
                    WL[e, v] = WL[e, v] / piv[v]
                    XL[e, v] = XL[e, v] / piv[v]
            for i in range(k):
                if i != j:
                    ei = i * k + j
                    for v in range(nv):
                        fv[v] = WL[ei, v]
                    for c in range(k):
                        e = i * k + c
                        ejc = j * k + c
                        for v in range(nv):
                            f = fv[v]
                            nz = f != 0.0
                            WL[e, v] = WL[e, v] - f * WL[ejc, v] if nz else WL[e, v]
                            XL[e, v] = XL[e, v] - f * XL[ejc, v] if nz else XL[e, v]
        if r == k:
            for j in range(k):
                row = cpl[j]
                for c in range(k):
                    e = j * k + c
                    d = base + row * k + c
                    for v in range(nv):
                        invS[d, v] = XL[e, v]
            for v in range(nv):
                regS[b, v] = True
                nnullS[b, v] = 0
                posS[b, v] = sgn[v] > 0.0
                na[v] = 0.0
                ni[v] = 0.0
            for a in range(k):
                for v in range(nv):
                    amax[v] = 0.0  # row sums of |F_BB|
                    best[v] = 0.0  # ... and of |inv|
                ia = members[b, a]
                for c in range(k):
                    src = ia * nc + members[b, c]
                    d = base + a * k + c
                    for v in range(nv):
                        amax[v] += abs(FS[src, v])
                        best[v] += abs(invS[d, v])
                for v in range(nv):
                    na[v] = max(na[v], amax[v])
                    ni[v] = max(ni[v], best[v])
            for v in range(nv):
                condS[b, v] = na[v] * ni[v]
        else:
            for v in range(nv):
                condS[b, v] = np.inf
                regS[b, v] = False
                nnullS[b, v] = k - r
                posS[b, v] = False
            for t2 in range(k - r):
                for v in range(nv):
                    amax[v] = 0.0
                for c in range(k):
                    e = (r + t2) * k + c
                    for v in range(nv):
                        x = abs(XL[e, v])
                        amax[v] = x if x > amax[v] else amax[v]
                for v in range(nv):
                    amax[v] = 1.0 if amax[v] == 0.0 else amax[v]
                for c in range(k):
                    e = (r + t2) * k + c
                    d = base + t2 * k + c
                    for v in range(nv):
                        invS[d, v] = XL[e, v] / amax[v]
        for v in range(nv):  # the lanes that took another path: on their own
            if bad[v]:
                for i in range(nc):
                    for j in range(nc):
                        Fs1[i, j] = FS[i * nc + j, v]
                todo1[0] = b
                _factor(Fs1, kk, members, off, rank_tol, todo1, inv1, reg1, nnull1, cond1, pos1, W, X, cperm)
                for e in range(k * k):
                    invS[base + e, v] = inv1[base + e]
                condS[b, v] = cond1[b]
                regS[b, v] = reg1[b]
                nnullS[b, v] = nnull1[b]
                posS[b, v] = pos1[b]
    for v in range(nv):
        isp = True
        for b in range(1, nb):
            isp = isp & posS[b, v]
        ispS[v] = isp
        fm = 0.0
        for e in range(nc * nc):
            x = abs(FS[e, v])
            if x > fm:
                fm = x
        fmaxS[v] = fm


@njit(cache=True)
def factor_all(F, kk, members, off, rank_tol, inv, regular, nnull, cond, pos):  # pragma: no cover - numba
    """All blocks of F (what ``fill_structure`` does); returns is_p."""
    n = F.shape[0]
    nb = kk.shape[0]
    regular[0] = True
    nnull[0] = 0
    cond[0] = 1.0
    pos[0] = True
    todo = np.arange(1, nb)
    W = np.empty((n, n))
    X = np.empty((n, n))
    cperm = np.empty(n, np.int64)
    return _factor(F, kk, members, off, rank_tol, todo, inv, regular, nnull, cond, pos, W, X, cperm)


@njit(cache=True, inline="always")
def _set_params(F0, h0, C0, Fs, hs, Cs, tgt, idx, std, did, xi, s, p):  # pragma: no cover - numba
    """Fs, hs, Cs = nominal + xi[draw] * std on the uncertain entries (as ``RolloutModel.params``)."""
    nc = F0.shape[0]
    for e in range(tgt.shape[0]):
        v = xi[s, p, did[e]] * std[e]
        j = idx[e]
        t = tgt[e]
        if t == 1:
            Fs[j // nc, j % nc] = F0[j // nc, j % nc] + v
        elif t == 2:
            hs[j] = h0[j] + v
        else:
            Cs[j // nc, j % nc] = C0[j // nc, j % nc] + v


@njit(cache=True)
def sample_stats(xs, ia, ithr, istart, ilist, ip, ij, per_ineq, cen, sum_x, sum_d, sum_dd):  # pragma: no cover
    """Check one trajectory xs (N+1, nx) and add it to the partial sums.

    ``sum_x`` adds the states; ``sum_d`` their deviations from ``cen`` (N+1, nx; the plan's
    x̄) and ``sum_dd`` the products of the deviations, ``(x − cen)(x − cen)'``, so that a
    large mean costs no digits of a small spread.  ``sum_dd`` gets only its lower triangle
    (``j <= i``); :func:`finish_sums` mirrors it.
    ``ip``, ``ij``: CSR pattern of the inequality rows ``ia``.  Returns the first failure
    (step, inequality), (-1, -1) if none: the earliest step, then the first inequality in
    task order at that step.
    """
    nx = xs.shape[1]
    fk = -1
    fl = -1
    for k in range(xs.shape[0]):
        for t in range(istart[k], istart[k + 1]):
            l = ilist[t]
            val = 0.0
            for t2 in range(ip[l], ip[l + 1]):
                j = ij[t2]
                val += ia[l, j] * xs[k, j]
            if val > ithr[l]:
                per_ineq[l] += 1
                if fk < 0:
                    fk = k
                    fl = l
        for i in range(nx):
            xv = xs[k, i]
            sum_x[k, i] += xv
            dv = xv - cen[k, i]
            sum_d[k, i] += dv
            for j in range(i + 1):
                sum_dd[k, i, j] += dv * (xs[k, j] - cen[k, j])
    return fk, fl


@njit(cache=True)
def finish_sums(sum_dd):  # pragma: no cover - numba
    """Mirror the lower triangle of every sum_dd[k] into the upper one."""
    nx = sum_dd.shape[1]
    for k in range(sum_dd.shape[0]):
        for i in range(nx):
            for j in range(i):
                sum_dd[k, j, i] = sum_dd[k, i, j]


@njit(cache=True)
def _vec_basis(b, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS, pat_p, pat_j, tol,
               lamB, codeB, lminB, wminB, compB, slamB, wk, fin):  # pragma: no cover - numba
    """``_try_basis`` (and its certificate) of basis b for lanes 0..nv-1, operation by operation.

    Fills ``lamB[b]`` (clipped; meaningful where the code is _OK), ``codeB[b]`` and, where
    some lane passed the sign test, ``lminB``/``wminB``/``compB``/``slamB``.  ``wk`` is
    scratch (9 + nc, V), ``fin`` scratch (V,).  Returns the number of lanes that passed the sign
    test (0: nothing was certified, every code is _REJECT or _UNCLEAN).  Blocks of up to
    three members have their loops fused (the same operations, in the same order).
    """
    nc = qS.shape[0]
    inf = np.inf
    lt = wk[9:9 + nc]  # this basis' lam for all lanes (stays in the L1 cache); lamB[b] gets it if needed
    acc = wk[0]
    vmn = wk[1]
    vmx = wk[2]
    marg = wk[3]
    lmn = wk[4]
    lmx = wk[5]
    s_w = wk[6]
    wmn = wk[7]
    cmp_ = wk[8]
    kb = kk[b]
    base = off[b]
    for i in range(nc):
        if not (b >> i) & 1:
            for v in range(nv):
                lt[i, v] = 0.0
    nok = 0
    if kb == 0:
        for v in range(nv):
            codeB[b, v] = _OK
            marg[v] = max(tol, 2.3e-13 * condS[b, v])
        nok = nv
    elif kb == 1:  # the general loops below, fused (same operations)
        m0 = members[b, 0]
        for v in range(nv):
            acc0 = 0.0
            acc0 += invS[base, v] * qS[m0, v]
            val0 = -acc0
            lt[m0, v] = val0
            mn = val0 if val0 < 0.0 else 0.0
            a0 = abs(val0)
            mx = a0 if a0 > 0.0 else 0.0
            cd, mg = _sign_test(mn, mx, condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    elif kb == 2:
        m0 = members[b, 0]
        m1_ = members[b, 1]
        for v in range(nv):
            q0 = qS[m0, v]
            q1 = qS[m1_, v]
            acc0 = 0.0
            acc0 += invS[base, v] * q0
            acc0 += invS[base + 1, v] * q1
            acc1 = 0.0
            acc1 += invS[base + 2, v] * q0
            acc1 += invS[base + 3, v] * q1
            val0 = -acc0
            val1 = -acc1
            lt[m0, v] = val0
            lt[m1_, v] = val1
            mn = val0 if val0 < 0.0 else 0.0
            mn = val1 if val1 < mn else mn
            a0 = abs(val0)
            mx = a0 if a0 > 0.0 else 0.0
            a1 = abs(val1)
            mx = a1 if a1 > mx else mx
            cd, mg = _sign_test(mn, mx, condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    elif kb == 3:
        m0 = members[b, 0]
        m1_ = members[b, 1]
        m2 = members[b, 2]
        for v in range(nv):
            q0 = qS[m0, v]
            q1 = qS[m1_, v]
            q2 = qS[m2, v]
            acc0 = 0.0
            acc0 += invS[base, v] * q0
            acc0 += invS[base + 1, v] * q1
            acc0 += invS[base + 2, v] * q2
            acc1 = 0.0
            acc1 += invS[base + 3, v] * q0
            acc1 += invS[base + 4, v] * q1
            acc1 += invS[base + 5, v] * q2
            acc2 = 0.0
            acc2 += invS[base + 6, v] * q0
            acc2 += invS[base + 7, v] * q1
            acc2 += invS[base + 8, v] * q2
            val0 = -acc0
            val1 = -acc1
            val2 = -acc2
            lt[m0, v] = val0
            lt[m1_, v] = val1
            lt[m2, v] = val2
            mn = val0 if val0 < 0.0 else 0.0
            mn = val1 if val1 < mn else mn
            mn = val2 if val2 < mn else mn
            a0 = abs(val0)
            mx = a0 if a0 > 0.0 else 0.0
            a1 = abs(val1)
            mx = a1 if a1 > mx else mx
            a2 = abs(val2)
            mx = a2 if a2 > mx else mx
            cd, mg = _sign_test(mn, mx, condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    else:
        for v in range(nv):
            vmn[v] = 0.0
            vmx[v] = 0.0
        for a in range(kb):
            for v in range(nv):
                acc[v] = 0.0
            rb = base + a * kb
            for c in range(kb):
                col = members[b, c]
                for v in range(nv):
                    acc[v] += invS[rb + c, v] * qS[col, v]
            im = members[b, a]
            for v in range(nv):
                val = -acc[v]
                lt[im, v] = val
                vmn[v] = val if val < vmn[v] else vmn[v]
                av = abs(val)
                vmx[v] = av if av > vmx[v] else vmx[v]
        for v in range(nv):
            cd, mg = _sign_test(vmn[v], vmx[v], condS[b, v], tol)
            marg[v] = mg
            codeB[b, v] = cd
            nok += 1 if cd == _OK else 0
    if nok == 0:
        return 0  # no lane passes the sign test: nothing to certify (lamB[b] is not needed)
    for a in range(kb):
        im = members[b, a]
        for v in range(nv):
            tv = lt[im, v]
            lt[im, v] = 0.0 if tv <= 0.0 else tv
    # _certify_kernel
    for v in range(nv):
        lmn[v] = inf
        lmx[v] = 0.0
    for i in range(nc):
        for v in range(nv):
            tv = lt[i, v]
            lmn[v] = tv if tv < lmn[v] else lmn[v]
            at = abs(tv)
            lmx[v] = at if at > lmx[v] else lmx[v]
    for v in range(nv):
        slamB[b, v] = max(1.0, lmx[v])
        s_w[v] = max(sqS[v], fmaxS[v] * lmx[v])
        wmn[v] = inf
        cmp_[v] = 0.0
        fin[v] = True
    for i in range(nc):
        for v in range(nv):
            acc[v] = qS[i, v]
        for t in range(pat_p[6, i], pat_p[6, i + 1]):
            j = pat_j[t]
            for v in range(nv):
                acc[v] += FS[i * nc + j, v] * lt[j, v]
        for v in range(nv):
            sv = acc[v]
            lv = lt[i, v]
            wmn[v] = sv if sv < wmn[v] else wmn[v]
            cv = abs(lv * sv)
            cmp_[v] = cv if cv > cmp_[v] else cmp_[v]
            fin[v] = fin[v] & np.isfinite(sv) & np.isfinite(lv)
    for v in range(nv):
        sl = slamB[b, v]
        cd = codeB[b, v]
        if cd == _OK:
            if not fin[v] or not (lmn[v] >= -tol * sl and wmn[v] >= -tol * s_w[v]):
                cd = _REJECT
            elif not (cmp_[v] <= tol * sl * s_w[v]):
                cd = _UNCLEAN
            if cd == _REJECT and wmn[v] >= -marg[v] * s_w[v]:
                cd = _UNCLEAN
        codeB[b, v] = cd
        lminB[b, v] = lmn[v]
        wminB[b, v] = wmn[v]
        compB[b, v] = cmp_[v]
    for i in range(nc):
        for v in range(nv):
            lamB[b, i, v] = lt[i, v]
    return nok



#: Samples rolled out side by side (the lanes of the vector loops).  Fixed: the partial
#: sums of a block are added lane by lane, so this is part of the numbers of a seed.
LANES = 128
#: Width of the lane-wise partial sums (combined in a fixed order at the end of a block).
_PW = 4


@njit(cache=True)
def _step_lanes(nv, k, c0, A, Bu, C0, CS, g, Lw, wn, c_rand, pat_p, pat_j, traj, lamS, finq, dead, uns, fin, xa,
                xc, xw):  # pragma: no cover - numba
    """One step of lanes 0..nv-1 of :func:`rollout_kernel`: ``traj[k + 1]`` from ``traj[k]`` and λ.

    A kernel apart only so that a first run compiles it beside the rest (:func:`prepare_rollout`).
    """
    nc = lamS.shape[0]
    nx = traj.shape[1]
    rw = Lw.shape[1]
    # ---- x' = (((A x + B u) + C lam) + g) (+ Lw w), into traj[k + 1]
    for v in range(nv):
        fin[v] = finq[v] & (not dead[v])
    for i in range(nx):
        for v in range(nv):
            xa[v] = 0.0
            xc[v] = 0.0
        for t in range(pat_p[0, i], pat_p[0, i + 1]):
            j = pat_j[t]
            cf = A[i, j]
            for v in range(nv):
                xa[v] += cf * traj[k, j, v]
        for t in range(pat_p[2, i], pat_p[2, i + 1]):
            j = pat_j[t]
            if c_rand is not None:
                for v in range(nv):
                    xc[v] += CS[i * nc + j, v] * lamS[j, v]
            else:
                cf = C0[i, j]
                for v in range(nv):
                    xc[v] += cf * lamS[j, v]
        bu = Bu[k, i]
        gi = g[i]
        for v in range(nv):
            xa[v] = ((xa[v] + bu) + xc[v]) + gi
        if rw:
            for v in range(nv):
                xw[v] = 0.0
            for t in range(pat_p[3, i], pat_p[3, i + 1]):
                j = pat_j[t]
                cf = Lw[i, j]
                for v in range(nv):
                    xw[v] += cf * wn[k, c0 + v, j]
            for v in range(nv):
                xa[v] = xa[v] + xw[v]
        for v in range(nv):
            a = xa[v]
            traj[k + 1, i, v] = a
            fin[v] = fin[v] & np.isfinite(a)
    # a diverged lane is unsolved and not rolled on: its later states are NaN
    for v in range(nv):
        f = fin[v]
        uns[v] = uns[v] | (not f)
        dead[v] = dead[v] | (not f)
    for i in range(nx):
        for v in range(nv):
            traj[k + 1, i, v] = traj[k + 1, i, v] if fin[v] else np.nan


@njit(cache=True)
def _block_results(nv, c0, fbv, uns, nch, namb, lmin_s, wmin_s, comp_s, traj, live, fk, fl, xa, dev, psx, psd,
                   psdd, cen, ia, ithr, istart, ilist, pat_p, pat_j, store_x, x_out, fallback, unsolved,
                   choices, ambiguous, lam_min, w_min, comp_max, per_ineq, first_k, first_l,
                   bad):  # pragma: no cover - numba
    """The end of a block of :func:`rollout_kernel`: per-sample results, inequalities, partial sums.

    A kernel apart only so that a first run compiles it beside the rest (:func:`prepare_rollout`).
    """
    N = traj.shape[0] - 1
    nx = traj.shape[1]
    V = traj.shape[2]
    # ---- per-sample results, trajectories
    for v in range(nv):
        s = c0 + v
        fallback[s] = fbv[v]
        unsolved[s] = uns[v]
        choices[s] = nch[v]
        ambiguous[s] = namb[v]
        lam_min[s] = lmin_s[v]
        w_min[s] = wmin_s[v]
        comp_max[s] = comp_s[v]
    if store_x is not None:
        for v in range(nv):
            for k in range(N + 1):
                for i in range(nx):
                    x_out[c0 + v, k, i] = traj[k, i, v]
    # fallback samples and the unused lanes add nothing here
    for v in range(V):
        live[v] = 1.0
        if v >= nv or fbv[v]:
            live[v] = 0.0
            for k in range(N + 1):
                for i in range(nx):
                    traj[k, i, v] = 0.0
    # ---- the inequalities (first failure: earliest step, then task order)
    for v in range(nv):
        fk[v] = -1
        fl[v] = -1
    for k in range(N + 1):
        for t in range(istart[k], istart[k + 1]):
            l = ilist[t]
            for v in range(nv):
                xa[v] = 0.0
            for t2 in range(pat_p[5, l], pat_p[5, l + 1]):
                j = pat_j[t2]
                cf = ia[l, j]
                for v in range(nv):
                    xa[v] += cf * traj[k, j, v]
            th = ithr[l]
            cnt = 0
            for v in range(nv):
                viol = (xa[v] > th) & (not fbv[v])
                cnt += 1 if viol else 0
                first = viol & (fk[v] < 0)
                fk[v] = k if first else fk[v]
                fl[v] = l if first else fl[v]
            per_ineq[l] += cnt
    for v in range(nv):
        s = c0 + v
        if fbv[v]:
            first_k[s] = -1
            first_l[s] = -1
            bad[s] = False
        else:
            first_k[s] = fk[v]
            first_l[s] = fl[v]
            bad[s] = uns[v] or fk[v] >= 0
    # ---- partial sums, lane-wise (lane v adds into partial v % _PW)
    nvp = ((nv + _PW - 1) // _PW) * _PW
    for k in range(N + 1):
        for i in range(nx):
            for v in range(nvp):
                dev[i, v] = traj[k, i, v] - cen[k, i] * live[v]  # 0 for a lane that adds nothing
            for v0 in range(0, nvp, _PW):
                for l in range(_PW):
                    psx[k, i, l] += traj[k, i, v0 + l]
                    psd[k, i, l] += dev[i, v0 + l]
            for j in range(i + 1):
                for v0 in range(0, nvp, _PW):
                    for l in range(_PW):
                        psdd[k, i, j, l] += dev[i, v0 + l] * dev[j, v0 + l]


def rollout_switches(per_step: bool, f_rand: bool, c_rand: bool, store_x: bool,
                     store_lam: bool) -> tuple[bool | None, ...]:
    """The switches of :func:`rollout_kernel` as it takes them: ``True`` or ``None`` (off)."""
    return tuple(True if f else None for f in (per_step, f_rand, c_rand, store_x, store_lam))


@njit(cache=True, nogil=True)  # the executor threads of --jobs run while this process computes
def rollout_kernel(A, Bu, C0, g, D, Eu, F0, h0, x0, shift, prefer, Lw, Lv,
                   tgt, idx, std, did, per_step, f_rand, c_rand, dep, crows, xi, wn, vn,
                   kk, members, off, tol, rank_tol,
                   ia, ithr, istart, ilist, pat_p, pat_j,
                   store_x, x_out, store_lam, lam_out,
                   unsolved, choices, ambiguous, lam_min, w_min, comp_max, fallback,
                   per_ineq, first_k, first_l, bad, cen, sum_x, sum_d, sum_dd):  # pragma: no cover - numba
    """Roll out ``S = wn.shape[1]`` samples, :data:`LANES` at a time; see the module docstring.

    ``xi`` is (S, P, n_draws) with P = N (per-step parameters) or 1; ``wn`` (N, S, rw),
    ``vn`` (N, S, rv).  ``dep`` lists the blocks that contain a sampled F entry and
    ``crows`` the non-zero rows of C (the others add exactly nothing to the Cλ range test).
    ``pat_p[m]``, ``pat_j`` are the CSR patterns (row pointers, columns) of the matrices
    m = 0 A, 1 D, 2 C (with its sampled entries), 3 Lw, 4 Lv, 5 the inequality rows,
    6 F (with its sampled entries): the products skip exact zeros, which changes nothing
    but the sign of a zero sum for finite data (and a diverged sample is not rolled on).
    ``ilist[istart[k]:istart[k+1]]`` are the inequalities at step k in task order, ``ia``
    their rows and ``ithr`` their thresholds.  Per-sample outputs are written for every
    sample; the partial sums (``per_ineq``, ``sum_x``, and ``sum_d``, ``sum_dd``: the
    deviations from ``cen`` and the lower triangle of their products, as in
    :func:`sample_stats`) and
    ``first_k``/``first_l``/``bad`` only for samples that are not ``fallback``.

    Every sample is computed with exactly the scalar operations of the LCP kernels above; the
    lanes only change the order in which samples are visited (and of the partial sums).

    The switches ``per_step``, ``f_rand``, ``c_rand``, ``store_x`` and ``store_lam`` are
    ``True`` or ``None``, and ``vn`` is ``None`` without measurement noise (``Lv`` with no
    columns): a ``None`` is known from the types, so numba drops its branches before it
    types the body, and a run compiles only the variant it uses (the first run of a system
    whose F is not sampled never compiles :func:`factor_lanes`; see :func:`rollout_switches`).
    """
    V = LANES
    S = wn.shape[1]
    N = shift.shape[0]
    nx = A.shape[0]
    nc = F0.shape[0]
    nb = kk.shape[0]
    ninv = off[nb]
    inf = np.inf
    # ---- scalar structure scratch (one sample at a time)
    inv1 = np.empty(ninv)
    reg1 = np.empty(nb, np.bool_)
    nnull1 = np.empty(nb, np.int64)
    cond1 = np.empty(nb)
    pos1 = np.empty(nb, np.bool_)
    W = np.empty((nc, nc))
    X = np.empty((nc, nc))
    cperm = np.empty(nc, np.int64)
    Fs1 = F0.copy()
    hs1 = h0.copy()
    Cs1 = C0.copy()
    isp1 = factor_all(Fs1, kk, members, off, rank_tol, inv1, reg1, nnull1, cond1, pos1)
    fmax1 = _fmax(Fs1)
    # ---- per-lane data
    invS = np.empty((ninv, V))
    condS = np.empty((nb, V))
    regS = np.empty((nb, V), np.bool_)
    nnullS = np.empty((nb, V), np.int64)
    posS = np.empty((nb, V), np.bool_)
    WL = np.empty((nc * nc, V))
    XL = np.empty((nc * nc, V))
    lw = np.empty((8, V))
    li = np.empty((2, V), np.int64)
    cpl = np.empty(nc, np.int64)
    todo1 = np.empty(1, np.int64)
    ispS = np.empty(V, np.bool_)
    fmaxS = np.empty(V)
    FS = np.empty((nc * nc, V))
    hS = np.empty((nc, V))
    CS = np.empty((nx * nc, V))
    for v in range(V):
        for p in range(ninv):
            invS[p, v] = inv1[p]
        for b in range(nb):
            condS[b, v] = cond1[b]
            regS[b, v] = reg1[b]
            nnullS[b, v] = nnull1[b]
            posS[b, v] = pos1[b]
        ispS[v] = isp1
        fmaxS[v] = fmax1
        for i in range(nc):
            hS[i, v] = h0[i]
            for j in range(nc):
                FS[i * nc + j, v] = F0[i, j]
        for i in range(nx):
            for j in range(nc):
                CS[i * nc + j, v] = C0[i, j]
    qS = np.empty((nc, V))
    sqS = np.empty(V)
    finq = np.empty(V, np.bool_)
    lamS = np.zeros((nc, V))
    traj = np.zeros((N + 1, nx, V))
    warm = np.empty(V, np.int64)
    dead = np.empty(V, np.bool_)
    fbv = np.empty(V, np.bool_)
    uns = np.empty(V, np.bool_)
    nch = np.empty(V, np.int64)
    namb = np.empty(V, np.int64)
    lmin_s = np.empty(V)
    wmin_s = np.empty(V)
    comp_s = np.empty(V)
    fk = np.empty(V, np.int64)
    fl = np.empty(V, np.int64)
    # ---- per-basis work (all lanes)
    lamB = np.empty((nb, nc, V))
    codeB = np.empty((nb, V), np.int64)
    lminB = np.empty((nb, V))
    wminB = np.empty((nb, V))
    compB = np.empty((nb, V))
    slamB = np.empty((nb, V))
    done = np.zeros(nb, np.bool_)
    hand = np.zeros(V, np.bool_)
    nokB = np.zeros(nb, np.int64)
    actb = np.zeros(nb, np.int64)
    wk = np.empty((9 + nc, V))
    fin = np.empty(V, np.bool_)
    xa = np.empty(V)
    xc = np.empty(V)
    xw = np.empty(V)
    # ---- non-P candidates (one lane at a time)
    cslam = np.empty(nb)
    csum = np.empty(nb)
    cact = np.empty(nb, np.int64)
    cbas = np.empty(nb, np.int64)
    clo = np.empty(max(crows.shape[0], 1))
    chi = np.empty(max(crows.shape[0], 1))
    # ---- lane-wise partial sums
    psx = np.zeros((N + 1, nx, _PW))
    psd = np.zeros((N + 1, nx, _PW))
    psdd = np.zeros((N + 1, nx, nx, _PW))
    live = np.zeros(V)  # 1 for a lane that adds to the partial sums, 0 for an unused or fallback lane
    dev = np.empty((nx, V))
    for c0 in range(0, S, V):
        nv = min(V, S - c0)
        # ---- per-sample state
        for v in range(nv):
            for i in range(nx):
                traj[0, i, v] = x0[i]
            warm[v] = -1
            dead[v] = False
            fbv[v] = False
            uns[v] = False
            nch[v] = 0
            namb[v] = 0
            lmin_s[v] = inf
            wmin_s[v] = inf
            comp_s[v] = 0.0
        for k in range(N):
            if per_step is not None or k == 0:  # this step's (per_step_params) or the samples' parameters
                for v in range(nv):
                    _set_params(F0, h0, C0, Fs1, hs1, Cs1, tgt, idx, std, did, xi, c0 + v, k if per_step is not None else 0)
                    for i in range(nc):
                        hS[i, v] = hs1[i]
                        for j in range(nc):
                            FS[i * nc + j, v] = Fs1[i, j]
                    if c_rand is not None:
                        for i in range(nx):
                            for j in range(nc):
                                CS[i * nc + j, v] = Cs1[i, j]
                if f_rand is not None:
                    factor_lanes(FS, nv, kk, members, off, rank_tol, dep, invS, condS, regS, nnullS, posS, ispS,
                                  fmaxS, WL, XL, lw, li, cpl, Fs1, inv1, reg1, nnull1, cond1, pos1, W, X, cperm,
                                  todo1)
            # ---- q = ((D x + E u) + h) - shift (+ Lv v)
            for v in range(nv):
                sqS[v] = 1.0
                finq[v] = True
            for i in range(nc):
                for v in range(nv):
                    xa[v] = 0.0
                for t in range(pat_p[1, i], pat_p[1, i + 1]):
                    j = pat_j[t]
                    cf = D[i, j]
                    for v in range(nv):
                        xa[v] += cf * traj[k, j, v]
                eu = Eu[k, i]
                sh = shift[k, i]
                for v in range(nv):
                    xa[v] = ((xa[v] + eu) + hS[i, v]) - sh
                if vn is not None:
                    for v in range(nv):
                        xw[v] = 0.0
                    for t in range(pat_p[4, i], pat_p[4, i + 1]):
                        j = pat_j[t]
                        cf = Lv[i, j]
                        for v in range(nv):
                            xw[v] += cf * vn[k, c0 + v, j]
                    for v in range(nv):
                        xa[v] = xa[v] + xw[v]
                for v in range(nv):
                    a = xa[v]
                    qS[i, v] = a
                    finq[v] = finq[v] & np.isfinite(a)
                    aa = abs(a)
                    sqS[v] = aa if aa > sqS[v] else sqS[v]
            # ---- the bases are tried for all lanes at once, when a lane first needs them
            for b in range(nb):
                done[b] = False
            nact = -1  # bases some lane passed the sign test of (for the other matrices), not yet listed
            # ---- P-matrix lanes whose warm basis (the first lane's) certifies: all at once
            wu = -1
            for v in range(nv):
                if not (dead[v] or fbv[v]) and finq[v] and ispS[v]:
                    wu = warm[v]
                    break
            if wu >= 0 and wu < nb:
                if not done[wu]:
                    nokB[wu] = _vec_basis(wu, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                          pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB, wk, fin)
                    done[wu] = True
                for v in range(nv):
                    hv = ((not dead[v]) & (not fbv[v]) & finq[v] & ispS[v] & (warm[v] == wu)
                          & (codeB[wu, v] == _OK))
                    hand[v] = hv
                    lm = lminB[wu, v]
                    lmin_s[v] = lm if (hv & (lm < lmin_s[v])) else lmin_s[v]
                    wm = wminB[wu, v]
                    wmin_s[v] = wm if (hv & (wm < wmin_s[v])) else wmin_s[v]
                    cm = compB[wu, v]
                    comp_s[v] = cm if (hv & (cm > comp_s[v])) else comp_s[v]
                for i in range(nc):
                    for v in range(nv):
                        lamS[i, v] = lamB[wu, i, v] if hand[v] else lamS[i, v]
            else:
                for v in range(nv):
                    hand[v] = False
            # ---- the choice per lane (_enum_one)
            pref = prefer[k]
            for v in range(nv):
                if hand[v]:
                    continue  # solved above: warm basis kept, one solution
                if dead[v] or fbv[v]:
                    for i in range(nc):
                        lamS[i, v] = 0.0
                    continue
                if not finq[v]:
                    uns[v] = True
                    warm[v] = -1
                    for i in range(nc):
                        lamS[i, v] = 0.0
                    continue
                sel = -1
                ns = 1
                am = False
                if ispS[v]:
                    w0 = warm[v]
                    guess = np.int64(0)  # not the literal 0: one specialisation of _vec_basis
                    for i in range(nc):
                        if qS[i, v] < 0.0:
                            guess |= 1 << i
                    if w0 >= 0 and w0 < nb:
                        if not done[w0]:
                            nokB[w0] = _vec_basis(w0, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                   pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB, wk, fin)
                            done[w0] = True
                        if codeB[w0, v] == _OK:
                            sel = w0
                    if sel < 0 and guess != w0:
                        if not done[guess]:
                            nokB[guess] = _vec_basis(guess, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                   pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB, wk, fin)
                            done[guess] = True
                        if codeB[guess, v] == _OK:
                            sel = guess
                    if sel < 0:
                        for b in range(nb):
                            if b == w0 or b == guess:
                                continue
                            if not done[b]:
                                nokB[b] = _vec_basis(b, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                       pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB,
                                                       wk, fin)
                                done[b] = True
                            if codeB[b, v] == _OK:
                                sel = b
                                break
                    if sel < 0:
                        fbv[v] = True  # lcp.py decides this one by an LP: the general path
                        for i in range(nc):
                            lamS[i, v] = 0.0
                        continue
                else:
                    ncand = 0
                    best = -1
                    cscale = 0.0
                    undecided = False
                    if nact < 0:  # every basis, for all lanes; then only those some lane passed
                        nact = 0
                        for b in range(nb):
                            if not done[b]:
                                nokB[b] = _vec_basis(b, nv, kk, members, off, invS, condS, qS, sqS, fmaxS, FS,
                                                       pat_p, pat_j, tol, lamB, codeB, lminB, wminB, compB, slamB,
                                                       wk, fin)
                                done[b] = True
                            if nokB[b] > 0:
                                actb[nact] = b
                                nact += 1
                    for tb in range(nact):  # in basis-index order, as _enum_one
                        b = actb[tb]
                        if not regS[b, v]:
                            continue  # consistency only matters without any solution (below)
                        if codeB[b, v] != _OK:
                            continue  # _UNCLEAN only matters without any solution (below)
                        sl = slamB[b, v]
                        dup = False
                        for jc in range(ncand):
                            bo = cbas[jc]
                            d = 0.0
                            for i in range(nc):
                                e = abs(lamB[b, i, v] - lamB[bo, i, v])
                                if e > d:
                                    d = e
                            if d <= tol * max(sl, cslam[jc]):
                                dup = True
                                break
                        if dup:
                            continue
                        tot = 0.0
                        act = 0
                        for i in range(nc):
                            lv = lamB[b, i, v]
                            tot += lv
                            if lv > tol * sl:
                                act |= 1 << i
                        cslam[ncand] = sl
                        csum[ncand] = tot
                        cact[ncand] = act
                        cbas[ncand] = b
                        if c_rand is None:
                            for t in range(crows.shape[0]):
                                r = crows[t]
                                sc = 0.0
                                sa = 0.0
                                for i in range(nc):
                                    sc += C0[r, i] * lamB[b, i, v]
                                    sa += abs(C0[r, i]) * lamB[b, i, v]
                                lo, hi, cscale = _c_extend(sc, sa, ncand == 0, clo[t], chi[t], cscale)
                                clo[t] = lo
                                chi[t] = hi
                        if best < 0 or _better(act, tot, pref, cact[best], csum[best], tol):
                            best = ncand
                            sel = b
                        ncand += 1
                    if ncand == 0:
                        for b in range(nb):
                            if regS[b, v] and codeB[b, v] == _UNCLEAN:
                                undecided = True
                                break
                        if not undecided:
                            ctol = tol * sqS[v]
                            for b in range(nb):
                                if regS[b, v]:
                                    continue
                                kb = kk[b]
                                base = off[b]
                                cons = True
                                for t in range(nnullS[b, v]):
                                    sc = 0.0
                                    for c in range(kb):
                                        sc += invS[base + t * kb + c, v] * qS[members[b, c], v]
                                    if abs(sc) > ctol:
                                        cons = False
                                        break
                                if cons:
                                    undecided = True
                                    break
                        for i in range(nc):
                            lamS[i, v] = 0.0
                        if undecided:
                            fbv[v] = True  # FAILED on a degenerate problem: lcp.py decides it by an LP
                        else:
                            uns[v] = True  # NO_SOLUTION
                            warm[v] = -1
                        continue
                    ns = ncand
                    if c_rand is None:
                        am = _c_spread(clo, chi, crows.shape[0], cscale, tol)
                    else:
                        am = ncand > 1
                # SOLVED with basis sel
                warm[v] = sel
                for i in range(nc):
                    lamS[i, v] = lamB[sel, i, v]
                if ns > 1:
                    nch[v] += 1
                if am:
                    namb[v] += 1
                if lminB[sel, v] < lmin_s[v]:
                    lmin_s[v] = lminB[sel, v]
                if wminB[sel, v] < wmin_s[v]:
                    wmin_s[v] = wminB[sel, v]
                if compB[sel, v] > comp_s[v]:
                    comp_s[v] = compB[sel, v]
            if store_lam is not None:
                for v in range(nv):
                    for i in range(nc):
                        lam_out[c0 + v, k, i] = lamS[i, v]
            _step_lanes(nv, k, c0, A, Bu, C0, CS, g, Lw, wn, c_rand, pat_p, pat_j, traj, lamS, finq,
                        dead, uns, fin, xa, xc, xw)
        _block_results(nv, c0, fbv, uns, nch, namb, lmin_s, wmin_s, comp_s, traj, live, fk, fl, xa, dev,
                       psx, psd, psdd, cen, ia, ithr, istart, ilist, pat_p, pat_j, store_x, x_out,
                       fallback, unsolved, choices, ambiguous, lam_min, w_min, comp_max, per_ineq,
                       first_k, first_l, bad)
    for k in range(N + 1):
        for i in range(nx):
            sum_x[k, i] += ((psx[k, i, 0] + psx[k, i, 1]) + psx[k, i, 2]) + psx[k, i, 3]
            sum_d[k, i] += ((psd[k, i, 0] + psd[k, i, 1]) + psd[k, i, 2]) + psd[k, i, 3]
            for j in range(i + 1):
                sum_dd[k, i, j] += ((psdd[k, i, j, 0] + psdd[k, i, j, 1]) + psdd[k, i, j, 2]) + psdd[k, i, j, 3]
    return 0


# =====================================================================================
# standard normals: numpy's Generator(SFC64).standard_normal, compiled
# =====================================================================================
#
# ``SFC64`` and the 256-layer ziggurat of ``numpy.random.Generator.standard_normal`` (numpy's
# ``random_standard_normal``: tables ki/wi/fi, the exponential tail beyond r, the wedge test
# with exp), written out so that a block's numbers are generated about three times faster
# than by NumPy itself.  The stream is the same number for number; :func:`standard_normals`
# checks that once against NumPy and uses NumPy if it ever differs.

try:  # numpy's ziggurat tables, as shipped with numba's own port of numpy's Generator
    from numba.np.random._constants import (fi_double as _FI, ki_double as _KI, wi_double as _WI,
                                            ziggurat_nor_inv_r as _NOR_INV_R, ziggurat_nor_r as _NOR_R)
    _ZKI = np.ascontiguousarray(_KI, dtype=np.uint64)
    _ZWI = np.ascontiguousarray(_WI, dtype=np.float64)
    _ZFI = np.ascontiguousarray(_FI, dtype=np.float64)
    _ZR = float(_NOR_R)
    _ZINVR = float(_NOR_INV_R)
    _HAVE_TABLES = _ZKI.shape == (256,) and _ZWI.shape == (256,) and _ZFI.shape == (256,)
except Exception:  # noqa: BLE001 - a numba without them: NumPy generates the numbers
    _HAVE_TABLES = False


#: Measured cold compile seconds of the kernels :func:`rollout_kernel` calls (2 cores, the
#: presets, from the timeline of a cold ``sdlcs evaluate``; each includes the kernels it calls,
#: ``factor_lanes`` without the ``_factor`` it loads from the other process): only the split
#: between two processes uses them.  With the earlier estimates (factor_all 3.4, factor_lanes
#: 2.8, _vec_basis 2.1) the cartpole's half here took 6.1 s and the other 4.8 s.
_CALLEE_COST = {"factor_all": 3.0, "factor_lanes": 3.0, "_vec_basis": 2.2, "_fmax": 0.1,
                "_step_lanes": 0.7, "_block_results": 0.9, "_sfc64_normals": 0.5, "finish_sums": 0.1}


def rollout_callees(args: tuple) -> list[tuple]:
    """The kernels :func:`rollout_kernel` calls for ``args``, with the numba types of the calls.

    Groups ``(cost, [(dispatcher, argtypes), ...])`` for
    :func:`sdlcs.evaluation.jitcache.compile_split`, each compiled in order in one process
    (a kernel after the kernels it calls).  ``factor_lanes`` (only with sampled F) shares
    ``_factor`` with ``factor_all``: its group names ``_factor`` as a third item, so that it
    waits for the other process to cache it instead of compiling it a second time.  The
    types follow the body of :func:`rollout_kernel` (its arguments and its scratch arrays);
    a test checks that compiling these first leaves the kernel nothing to add.
    """
    from numba import typeof, types

    code = rollout_kernel.py_func.__code__
    names = code.co_varnames[:code.co_argcount]
    T = dict(zip(names, (typeof(a) for a in args)))
    f1, f2, f3 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1]
    i1, i2, b1, b2 = types.int64[::1], types.int64[:, ::1], types.boolean[::1], types.boolean[:, ::1]
    i8 = types.int64
    tab = (T["kk"], T["members"], T["off"])
    factors = [(factor_all, (f2, *tab, T["rank_tol"], f1, b1, i1, f1, b1)), (_fmax, (f2,))]
    cost = _CALLEE_COST["factor_all"] + _CALLEE_COST["_fmax"]
    late = []
    if T["f_rand"] != types.none:  # it shares _factor with factor_all: compiled once, by factor_all's process
        shared = [(_factor, (f2, *tab, T["rank_tol"], i1, f1, b1, i1, f1, b1, f2, f2, i1))]
        late = [(_CALLEE_COST["factor_lanes"],
                 [(factor_lanes, (f2, i8, *tab, T["rank_tol"], T["dep"], f2, f2, b2, i2, b2, b1, f1, f2, f2, f2, i2,
                                  i1, f2, f1, b1, i1, f1, b1, f2, f2, i1, i1))], shared)]
    basis = [(_vec_basis, (i8, i8, *tab, f2, f2, f2, f1, f1, f2, T["pat_p"], T["pat_j"], T["tol"], f3, i2, f2, f2, f2,
                           f2, f2, b1))]
    f4 = types.float64[:, :, :, ::1]
    steps = [(_step_lanes, (i8, i8, i8, T["A"], T["Bu"], T["C0"], f2, T["g"], T["Lw"], T["wn"], T["c_rand"], T["pat_p"],
                            T["pat_j"], f3, f2, b1, b1, b1, b1, f1, f1, f1)),
             (_block_results, (i8, i8, b1, b1, i1, i1, f1, f1, f1, f3, f1, i1, i1, f1, f2, f3, f3, f4, T["cen"],
                               *(T[n] for n in ("ia", "ithr", "istart", "ilist", "pat_p", "pat_j", "store_x", "x_out",
                                                "fallback", "unsolved", "choices", "ambiguous", "lam_min", "w_min",
                                                "comp_max", "per_ineq", "first_k", "first_l", "bad"))))]
    return [*late, (cost, factors), (_CALLEE_COST["_vec_basis"], basis),
            (_CALLEE_COST["_block_results"], steps[1:]), (_CALLEE_COST["_step_lanes"], steps[:1]),
            (_CALLEE_COST["finish_sums"], [(finish_sums, (T["sum_dd"],))])]  # called after the kernel


def prepare_rollout(args: tuple, normals: bool = False) -> int:
    """Before a cold :func:`rollout_kernel` call: compile the kernels it calls on two cores.

    ``args`` are the kernel's arguments (only their types matter); ``normals`` adds the
    random-number kernel of :func:`standard_normals` (when it is the one in use).  A no-op
    (a look-up) once the kernel is compiled or cached for these types.  Returns how many
    kernels were compiled ahead.
    """
    from numba import typeof, types

    from sdlcs.evaluation.jitcache import compile_split, is_cached

    sig = tuple(typeof(a) for a in args)
    if is_cached(rollout_kernel, sig):
        return 0
    groups = rollout_callees(args)
    if normals and _HAVE_TABLES:
        groups.append((_CALLEE_COST["_sfc64_normals"],
                       [(_sfc64_normals, (types.uint64[::1], types.float64[::1],
                                          *(typeof(t) for t in (_ZKI, _ZWI, _ZFI, _ZR, _ZINVR))))]))
    return compile_split(groups)


@njit(cache=True, inline="always")
def _sfc64_next(s):  # pragma: no cover - numba
    tmp = s[0] + s[1] + s[3]
    s[3] += np.uint64(1)
    s[0] = s[1] ^ (s[1] >> np.uint64(11))
    s[1] = s[2] + (s[2] << np.uint64(3))
    s[2] = ((s[2] << np.uint64(24)) | (s[2] >> np.uint64(40))) + tmp
    return tmp


@njit(cache=True, inline="always")
def _sfc64_double(s):  # pragma: no cover - numba
    return float(_sfc64_next(s) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _sfc64_normals(s, out, ki, wi, fi, zr, zinvr):  # pragma: no cover - numba
    """Fill ``out`` with standard normals from the SFC64 state ``s`` (4 uint64, advanced)."""
    for n in range(out.shape[0]):
        while True:
            r = _sfc64_next(s)
            idx = np.int64(r & np.uint64(0xff))
            r >>= np.uint64(8)
            sign = r & np.uint64(1)
            rabs = (r >> np.uint64(1)) & np.uint64(0x000fffffffffffff)
            x = float(rabs) * wi[idx]
            if sign & np.uint64(1):
                x = -x
            if rabs < ki[idx]:
                out[n] = x
                break
            if idx == 0:
                while True:
                    xx = -zinvr * math.log1p(-_sfc64_double(s))
                    yy = -math.log1p(-_sfc64_double(s))
                    if yy + yy > xx * xx:
                        break
                out[n] = -(zr + xx) if (rabs >> np.uint64(8)) & np.uint64(1) else zr + xx
                break
            if ((fi[idx - 1] - fi[idx]) * _sfc64_double(s) + fi[idx]) < math.exp(-0.5 * x * x):
                out[n] = x
                break


_FAST_OK: list[bool] = []


def _fast_normals_ok() -> bool:
    """Whether the compiled generator reproduces NumPy here (checked once per process)."""
    if not _FAST_OK:
        ok = False
        if _HAVE_TABLES:
            try:
                ss = np.random.SeedSequence(20230523)
                ref = np.random.Generator(np.random.SFC64(ss)).standard_normal(50000)
                got = np.empty(50000)
                state = np.array(np.random.SFC64(ss).state["state"]["state"], dtype=np.uint64)
                _sfc64_normals(state, got, _ZKI, _ZWI, _ZFI, _ZR, _ZINVR)
                ok = bool(np.array_equal(ref, got))
            except Exception:  # noqa: BLE001 - any trouble: NumPy generates the numbers
                ok = False
        _FAST_OK.append(ok)
    return _FAST_OK[0]


def standard_normals(seed_seq: np.random.SeedSequence, n: int, fast: bool | None = None) -> np.ndarray:
    """The first ``n`` numbers of ``Generator(SFC64(seed_seq)).standard_normal()``.

    ``fast`` (default: when verified) generates them with the compiled port; ``False``
    asks NumPy.  Both give the same numbers.
    """
    bitgen = np.random.SFC64(seed_seq)
    out = np.empty(int(n))
    if fast is None:
        fast = _fast_normals_ok()
    if fast:
        state = np.array(bitgen.state["state"]["state"], dtype=np.uint64)
        _sfc64_normals(state, out, _ZKI, _ZWI, _ZFI, _ZR, _ZINVR)
    else:
        np.random.Generator(bitgen).standard_normal(out=out)
    return out


# ------------------------------------------------------------------------------------
# re-verification of a plan (sdlcs.verify.verify_point)
# ------------------------------------------------------------------------------------
#: The check families of :func:`verify_kernel`, in the order of its outputs.
VERIFY_FAMILIES = ("initial state", "dynamics (14b)", "input box (14d)", "lambda >= 0", "lambda <= lambda_u (14d)",
                   "state chance constraints (14e)", "z integrality", "gap lower bound (14h)", "gap upper bound (14i)",
                   "no-contact lambda = 0 (14g)", "contact lambda <= M (14g)")


@njit(cache=True, inline="always")
def _vscaled(v, rhs):  # pragma: no cover - numba
    """max(v, 0) / max(1, |rhs|); inf for NaN or +inf, 0 for -inf."""
    if v != v:
        return math.inf
    if v <= 0.0:
        return 0.0
    if v == math.inf:
        return math.inf
    r = abs(rhs)
    return v / (r if r > 1.0 else 1.0)


@njit(cache=True, inline="always")
def _affine_row(x, u, lam, k, A, B, C, c, i):  # pragma: no cover - numba
    """Row i of A x_k + B u_k + C λ_{k+1} + c, summed in that order."""
    p = 0.0
    for j in range(A.shape[1]):
        p += x[k, j] * A[i, j]
    for j in range(B.shape[1]):
        p += u[k, j] * B[i, j]
    for j in range(C.shape[1]):
        p += lam[k, j] * C[i, j]
    return p + c[i]


@njit(cache=True)
def verify_kernel(x, u, lam, z, x0, A, B, C, g, D, E, F, h, umin, umax, lamu, ia, ik, ib, clo, chi, flo, M,
                  check_modes, out_max, out_arg):  # pragma: no cover - numba
    """The residuals of :func:`sdlcs.verify.verify_point`, one pass, no allocation.

    For each family of :data:`VERIFY_FAMILIES` writes the largest scaled violation
    ``max(v, 0) / max(1, |rhs|)`` into ``out_max`` and its flat index (in the family's own
    array shape) into ``out_arg``.
    """
    N = u.shape[0]
    nx = x.shape[1]
    nu = u.shape[1]
    nc = lam.shape[1]
    for f in range(out_max.shape[0]):
        out_max[f] = 0.0
        out_arg[f] = 0

    def put(f, s, i):
        if s > out_max[f]:
            out_max[f] = s
            out_arg[f] = i

    for j in range(nx):
        put(0, _vscaled(abs(x[0, j] - x0[j]), x0[j]), j)
    for k in range(N):
        for i in range(nx):
            p = _affine_row(x, u, lam, k, A, B, C, g, i)
            put(1, _vscaled(abs(x[k + 1, i] - p), p), k * nx + i)
        for j in range(nu):
            uv = u[k, j]
            viol = max(umin[j] - uv, uv - umax[j])
            put(2, _vscaled(viol, max(abs(uv), 1.0)), k * nu + j)
        for i in range(nc):
            put(3, _vscaled(-lam[k, i], 1.0), k * nc + i)
            put(4, _vscaled(lam[k, i] - lamu[i], lamu[i]), k * nc + i)
    for l in range(ia.shape[0]):
        s = 0.0
        for j in range(nx):
            s += ia[l, j] * x[ik[l], j]
        put(5, _vscaled(s - ib[l], ib[l]), l)
    if check_modes:
        for k in range(N):
            for i in range(nc):
                zv = z[k, i]
                put(6, _vscaled(abs(zv - np.round(zv)), 1.0), k * nc + i)
                y = _affine_row(x, u, lam, k, D, E, F, h, i)
                contact = np.round(zv) >= 0.5
                lo = clo[k, i] if contact else flo[k, i]
                hi = chi[k, i] if contact else M
                put(7, _vscaled(lo - y, lo), k * nc + i)
                put(8, _vscaled(y - hi, hi), k * nc + i)
                if contact:
                    put(10, _vscaled(lam[k, i] - M, M), k * nc + i)
                else:
                    put(9, _vscaled(lam[k, i], 1.0), k * nc + i)
