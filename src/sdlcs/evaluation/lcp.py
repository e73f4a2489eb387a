r"""Certified solvers for small linear complementarity problems (LCPs).

The contact forces of an SDLCS, eq. (3), solve the LCP

.. math::

    0 \le \lambda \perp w = F \lambda + q \ge 0 ,

with ``q = D x + E u + h + v`` at every step of every rollout.  A Monte Carlo evaluator
solves millions of them, so this module is built for many *small* problems (n <= 5) that
share one matrix F (or a few), and for honesty: a problem that was not solved is never
returned as if it were.

This module is the solver's interface and its specification: it validates the data, runs
the numba kernels of :mod:`sdlcs.evaluation.kernels` (where every kernel of the evaluation
lives, including the fused Monte Carlo rollout that ports these ones), decides the rare
degenerate or Lemke-failed samples by LP, and returns the results.

Methods
-------
``"enum"``
    Enumeration of the 2^n complementary bases B (B = the set of i with lambda_i basic).
    For a shared F the inverses of all principal blocks F_BB are computed once (complete
    pivoting Gauss-Jordan, :func:`sdlcs.evaluation.kernels.fill_structure`); a sample then
    costs only small matrix-vector products.  If F is a P-matrix (all principal minors > 0,
    found during the same factorizations) the solution is unique and the search stops at the first certified
    basis: the ``warm`` basis first, then the guess ``{i : q_i < 0}``, then basis-index
    order.  Otherwise every basis is examined, every distinct certified solution is counted
    (``n_solutions``) and one is chosen by the documented rule below.  Default for n <= 8.
``"lemke"``
    Lemke's complementary pivoting with covering vector ``d = 1``, a lexicographic ratio test
    with tolerance-aware ties (z0 leaves whenever it ties) and an iteration cap.  For a
    copositive-plus F and feasible q it is guaranteed to end with a solution.  A final
    complementary basis is re-solved directly (``F_BB lam_B = -q_B``) to remove pivoting
    round-off.  On secondary-ray termination the ray's lambda part ``y >= 0`` is tested as a
    Farkas certificate (``F' y <= 0``, ``q' y < 0``) of the infeasibility of
    ``{lam >= 0, F lam + q >= 0}``: verified -> NO_SOLUTION; otherwise an LP looks for such
    a vector (``solver == LCPSolver.LP`` if found), else FAILED.
``"auto"``
    ``"enum"`` for n <= 8, else ``"lemke"``; samples Lemke FAILED on are retried by
    enumeration when n <= 12.

Certificate
-----------
Every returned point is re-checked from scratch against the data: with ``w = F lam + q``,
``s_lam = max(1, max|lam|)`` and ``s_w = max(1, max|q|, max|F| * max|lam|)`` a point is
*certified* iff::

    min(lam) >= -tol * s_lam,   min(w) >= -tol * s_w,   max|lam_i w_i| <= tol * s_lam * s_w.

Returned lambda are clipped to ``>= 0`` before the check, so ``lam_min >= 0``.  The values
``lam_min``, ``w_min``, ``comp_max``, ``lam_scale`` (s_lam), ``w_scale`` (s_w) and ``tol``
are returned with every solution.

Status
------
``SOLVED`` (0)
    ``lam`` is certified.
``NO_SOLUTION`` (1)
    Proved, at tolerance ``tol``: enumeration examined all 2^n bases (every nonsingular
    one gives a point that violates a sign condition by more than ``max(tol, 1e3 eps
    cond(F_BB))`` times its scale, every singular block F_BB is inconsistent with q_B, or
    the LP over that block is infeasible), or a Farkas vector ``y >= 0`` with
    ``F' y <= tol max(1, max|F|) sum(y)`` and ``q' y < -tol max(1, max|q|) sum(y)`` was
    verified (from Lemke's ray, or from an LP after Lemke gave up).  Never claimed when F
    is a P-matrix.
``FAILED`` (2)
    Not solved and not proved unsolvable (Lemke ray without certificate, iteration cap,
    numerical trouble).  ``lam`` and ``w`` are NaN whenever the status is not SOLVED.

Choice among several solutions (F not a P-matrix)
-------------------------------------------------
Bases are examined in increasing basis index ``b = sum_{i in B} 2^i``.  Certified points
closer than ``tol * s_lam`` (max-norm) to an earlier one are the same solution.  Among the
distinct ones the chosen solution is

1. if ``prefer`` is given: the one whose active set ``{i : lam_i > tol * s_lam}`` has the
   smallest Hamming distance to the ``prefer`` mask (distance 0 = exact match);
2. then the one with the smallest total force ``sum(lam)`` (smaller by more than
   ``tol * max(1, sum)``);
3. then the one with the lowest basis index.

The rule ignores ``warm``, so warm starting never changes a non-P choice.  ``n_solutions``
counts the distinct *vertex* solutions found (a continuum, such as the friction split of
a sticking contact, shows up as its vertices, with ``degenerate=True``), and
``ambiguous_Clam`` says whether they differ in ``C @ lam`` by more than
``tol * max(1, max_c sum_j |C_ij| lam_j)`` (without ``C``: whether ``n_solutions > 1``).
``degenerate`` flags samples where some singular block F_BB is consistent with q_B (or a
basis could not be decided numerically): the enumeration then saw only the vertices of the
solution set.  If such a sample has no enumerated solution it is decided by one LP per
basis (SciPy HiGHS), ``solver == LCPSolver.LP``.

Determinism
-----------
The kernels are single-threaded numba code without ``fastmath`` or ``parallel``
(:mod:`sdlcs.evaluation.kernels`); every sample is solved independently, and the basis
structure is a pure function of the bits of F (it is reused only while consecutive samples
have bit-identical F).  The result for a sample therefore depends only on (F, q, warm,
prefer, C, tol, method), not on how a batch is split, and the shared-F and per-sample-F
paths give bit-identical results for equal F.

Speed
-----
Measured with ``benchmarks/lcp_kernel.py`` (one core of a 2-vCPU AMD EPYC VM shared with
other jobs, numba 0.68, numpy 2.4, S = 200 000 samples per call, end to end through
:func:`solve_lcp_batch`, best of 7; runs differ by about +-20 %):

=====================================  =========  ======  ============  =====  ==========
case                                   enum       warm    per-sample F  lemke  numpy enum
=====================================  =========  ======  ============  =====  ==========
n=2 cartpole, P-matrix                 3.5e6/s    3.9e6   2.5e6         5.0e6  2.7e6
n=3 sliding box, not P, full enum + C  1.8e6/s    1.8e6   9.3e5         3.6e6  1.8e6
n=5 coupled soft contacts, P-matrix    3.2e6/s    3.6e6   2.6e5         3.2e6  3.1e5
n=5 box + 2 contacts, not P, full      6.5e5/s    6.6e5   2.0e5         1.8e6  2.4e5
=====================================  =========  ======  ============  =====  ==========

"numpy enum" is a vectorised NumPy enumeration with the same precomputed inverses that
only keeps the first certified basis (no counting, no C, no degeneracy handling, no
scaled certificate): the baseline that made the kernels numba code (see
:mod:`sdlcs.evaluation.kernels`).  Lemke is faster than full enumeration on non-P matrices
because it stops at one solution; use it when ``n_solutions`` is not needed.  One
:func:`solve_lcp` call costs ~40 us (Python overhead); batches of 1 000 already reach
~3e6/s for n = 2.  For the sliding box ``degenerate`` is True on every sample (its block
{t+, t-} is singular and q_t+ = -q_t- exactly), which is expected.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from sdlcs.errors import ModelError, ModelTypeError, ShapeError
from sdlcs.evaluation import kernels

__all__ = [
    "LCPStatus",
    "LCPSolver",
    "LCPCertificate",
    "LCPResult",
    "LCPBatchResult",
    "solve_lcp",
    "solve_lcp_batch",
    "certify",
    "MAX_ENUM_N",
]

logger = logging.getLogger(__name__)

#: Largest n accepted by ``method="enum"`` (2^n bases; the basis tables need n(n+1)2^(n-2) floats).
MAX_ENUM_N = 16
#: ``method="auto"`` enumerates up to this n and uses Lemke above it.
AUTO_ENUM_N = 8
#: ``method="auto"`` retries Lemke failures by enumeration up to this n.
AUTO_RETRY_ENUM_N = 12


class LCPStatus(IntEnum):
    """Outcome of one LCP; stored as ``int8`` in :attr:`LCPBatchResult.status`."""

    #: ``lam`` is certified (see the module docstring).
    SOLVED = kernels.SOLVED
    #: Proved to have no solution at tolerance ``tol``.
    NO_SOLUTION = kernels.NO_SOLUTION
    #: Not solved and not proved unsolvable; ``lam`` is NaN.
    FAILED = kernels.FAILED


class LCPSolver(IntEnum):
    """The solver that decided a sample; stored as ``int8`` in :attr:`LCPBatchResult.solver`."""

    ENUM = kernels.SOLVER_ENUM
    LEMKE = kernels.SOLVER_LEMKE
    #: One LP per basis (SciPy HiGHS), used for degenerate samples enumeration could not decide.
    LP = kernels.SOLVER_LP


# =====================================================================================
# results
# =====================================================================================


@dataclass(frozen=True)
class LCPCertificate:
    """The a-posteriori check of one returned point (see the module docstring).

    Attributes
    ----------
    lam_min, w_min : float
        ``min(lam)`` and ``min(w)`` with ``w = F lam + q`` recomputed from the data.
    comp_max : float
        ``max_i |lam_i w_i|``.
    tol : float
        The tolerance used.
    lam_scale, w_scale : float
        ``s_lam = max(1, max|lam|)`` and ``s_w = max(1, max|q|, max|F| max|lam|)``.
    """

    lam_min: float
    w_min: float
    comp_max: float
    tol: float
    lam_scale: float
    w_scale: float

    @property
    def passed(self) -> bool:
        """Whether the three conditions hold (False for NaN values)."""
        return bool(self.lam_min >= -self.tol * self.lam_scale and self.w_min >= -self.tol * self.w_scale
                    and self.comp_max <= self.tol * self.lam_scale * self.w_scale)


@dataclass(frozen=True)
class LCPResult:
    """The result of :func:`solve_lcp`.

    Attributes
    ----------
    lam, w : ndarray, shape (n,)
        The solution and ``w = F lam + q``; NaN unless ``status`` is SOLVED.
    status : LCPStatus
    certificate : LCPCertificate
        NaN fields unless SOLVED.
    basis : int
        Basis index ``sum_{i in B} 2^i`` of the solution (usable as ``warm``), -1 if none.
    n_solutions : int
        Distinct vertex solutions found (1 for a P-matrix; 1 for Lemke, which does not
        look for others).
    ambiguous_Clam : bool
        Whether the solutions found differ in ``C @ lam``.
    degenerate : bool
        A singular consistent block (or an undecidable basis) was met; see the module docstring.
    solver : LCPSolver
        Which solver decided the problem.
    iterations : int
        Bases examined (enumeration) or pivots (Lemke).
    farkas : ndarray or None
        For a NO_SOLUTION proved by Lemke, ``y >= 0`` with ``F' y <= 0`` and ``q' y < 0``.
    method : str
        The method that was asked for, resolved (``"enum"`` or ``"lemke"``).
    """

    lam: np.ndarray
    w: np.ndarray
    status: LCPStatus
    certificate: LCPCertificate
    basis: int
    n_solutions: int
    ambiguous_Clam: bool
    degenerate: bool
    solver: LCPSolver
    iterations: int
    farkas: np.ndarray | None
    method: str

    @property
    def solved(self) -> bool:
        """``status is LCPStatus.SOLVED``."""
        return self.status is LCPStatus.SOLVED


@dataclass(frozen=True)
class LCPBatchResult:
    """The result of :func:`solve_lcp_batch` for S samples (one entry per sample).

    Attributes
    ----------
    lam, w : ndarray, shape (S, n)
        Solutions and ``w = F lam + q``; rows are NaN unless ``status == SOLVED``.
    status : ndarray of int8, shape (S,)
        :class:`LCPStatus` values.
    basis : ndarray of int64, shape (S,)
        Basis index of each solution (feed back as ``warm``), -1 if none.
    n_solutions : ndarray of int32, shape (S,)
        Number of distinct vertex solutions found (0 if none; 1 for a P-matrix; 1 for Lemke,
        which does not look for others, so its ``ambiguous_Clam`` is always False).
    ambiguous_Clam : ndarray of bool, shape (S,)
        The solutions found differ in ``C @ lam`` (without C: ``n_solutions > 1``).
    degenerate : ndarray of bool, shape (S,)
        See the module docstring.
    lam_min, w_min, comp_max, lam_scale, w_scale : ndarray of float, shape (S,)
        The certificate of each solution (NaN unless SOLVED).
    tol : float
        The certificate tolerance.
    solver : ndarray of int8, shape (S,)
        :class:`LCPSolver` that decided each sample.
    iterations : ndarray of int32, shape (S,)
        Bases examined (enumeration) or pivots (Lemke).
    method : str
        The resolved method, ``"enum"`` or ``"lemke"``.
    farkas : ndarray, shape (S, n), or None
        Lemke's Farkas vectors of NO_SOLUTION samples (NaN rows elsewhere); None for "enum".
    """

    lam: np.ndarray
    w: np.ndarray
    status: np.ndarray
    basis: np.ndarray
    n_solutions: np.ndarray
    ambiguous_Clam: np.ndarray
    degenerate: np.ndarray
    lam_min: np.ndarray
    w_min: np.ndarray
    comp_max: np.ndarray
    lam_scale: np.ndarray
    w_scale: np.ndarray
    tol: float
    solver: np.ndarray
    iterations: np.ndarray
    method: str
    farkas: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.status.shape[0])

    @property
    def solved(self) -> np.ndarray:
        """Boolean mask of the SOLVED samples."""
        return self.status == LCPStatus.SOLVED

    def certificate(self, i: int) -> LCPCertificate:
        """The certificate of sample ``i``."""
        return LCPCertificate(float(self.lam_min[i]), float(self.w_min[i]), float(self.comp_max[i]), float(self.tol),
                              float(self.lam_scale[i]), float(self.w_scale[i]))

    def result(self, i: int) -> LCPResult:
        """Sample ``i`` as an :class:`LCPResult`."""
        fk = None
        if self.farkas is not None and self.status[i] == LCPStatus.NO_SOLUTION and np.isfinite(self.farkas[i]).all():
            fk = self.farkas[i].copy()
        return LCPResult(lam=self.lam[i].copy(), w=self.w[i].copy(), status=LCPStatus(int(self.status[i])),
                         certificate=self.certificate(i), basis=int(self.basis[i]),
                         n_solutions=int(self.n_solutions[i]), ambiguous_Clam=bool(self.ambiguous_Clam[i]),
                         degenerate=bool(self.degenerate[i]), solver=LCPSolver(int(self.solver[i])),
                         iterations=int(self.iterations[i]), farkas=fk, method=self.method)

    def counts(self) -> dict[str, int]:
        """Summary counts: per status, samples with several solutions, ambiguous and degenerate ones."""
        out = {st.name: int(np.count_nonzero(self.status == st)) for st in LCPStatus}
        out["multiple_solutions"] = int(np.count_nonzero(self.n_solutions > 1))
        out["ambiguous_Clam"] = int(np.count_nonzero(self.ambiguous_Clam))
        out["degenerate"] = int(np.count_nonzero(self.degenerate))
        return out


# =====================================================================================
# validation helpers
# =====================================================================================


def _as_float(name: str, value: Any) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise ModelTypeError(f"solve_lcp: {name} must be an array of numbers, got the string {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelTypeError(f"solve_lcp: {name} must be an array of numbers, "
                             f"got {type(value).__name__} ({exc})") from None
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        idx = tuple(int(v) for v in np.argwhere(~np.isfinite(arr))[0])
        raise ModelError(f"solve_lcp: {name} has a non-finite entry {arr[idx]!r} at index {idx}; "
                         "an LCP needs finite data (check the rollout that produced it)")


def _check_tol(tol: Any) -> float:
    try:
        t = float(tol)
    except (TypeError, ValueError):
        raise ModelTypeError(f"solve_lcp: tol must be a positive number, got {tol!r}") from None
    if not (np.isfinite(t) and 0.0 < t < 1.0):
        raise ModelError(f"solve_lcp: tol must be in (0, 1), got {tol!r}; the default is 1e-9")
    return t


def _resolve_method(method: Any, n: int) -> str:
    if not isinstance(method, str) or method not in ("auto", "enum", "lemke"):
        raise ModelError(f"solve_lcp: method must be 'auto', 'enum' or 'lemke', got {method!r}")
    if method == "auto":
        return "enum" if n <= AUTO_ENUM_N else "lemke"
    if method == "enum" and n > MAX_ENUM_N:
        raise ModelError(f"solve_lcp: method='enum' enumerates 2^n bases and accepts n <= {MAX_ENUM_N}, "
                         f"got n={n}; use method='lemke' (or 'auto')")
    return method


def _prep_F(F: Any, S: int | None) -> np.ndarray:
    arr = _as_float("F", F)
    if arr.ndim == 2:
        if arr.shape[0] != arr.shape[1]:
            raise ShapeError(f"solve_lcp: F must be square (n, n), got shape {arr.shape}")
        arr = arr[None]
    elif arr.ndim == 3:
        if arr.shape[1] != arr.shape[2]:
            raise ShapeError(f"solve_lcp: per-sample F must have shape (S, n, n), got {arr.shape}")
        if S is not None and arr.shape[0] not in (1, S):
            raise ShapeError(f"solve_lcp: F has {arr.shape[0]} samples but q has {S}; give F as (n, n) "
                             f"(shared) or ({S}, n, n)")
    else:
        raise ShapeError(f"solve_lcp: F must have shape (n, n) or (S, n, n), got {arr.shape}")
    if arr.shape[1] == 0:
        raise ShapeError("solve_lcp: F is 0 x 0; an LCP needs n >= 1")
    _check_finite("F", arr)
    arr = np.ascontiguousarray(arr)
    if arr.shape[0] > 1 and S is not None and (arr == arr[0]).all() and \
            (arr.view(np.int64) == arr[0].view(np.int64)).all():
        arr = arr[:1]  # all samples share one F: use the shared path (bit-identical anyway)
    return arr


def _prep_warm(warm: Any, S: int, n: int) -> np.ndarray:
    if warm is None:
        return np.full(S, -1, dtype=np.int64)
    arr = np.asarray(warm)
    if arr.dtype.kind not in "iu" and not (arr.dtype.kind == "f" and np.all(arr == np.round(arr))):
        raise ModelTypeError(f"solve_lcp: warm must be basis indices (integers), got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if arr.ndim == 0:
        arr = np.full(S, int(arr), dtype=np.int64)
    if arr.shape != (S,):
        raise ShapeError(f"solve_lcp: warm must be a scalar or have shape ({S},), got {arr.shape}")
    if arr.size and (arr.min() < -1 or arr.max() >= (1 << n)):
        raise ModelError(f"solve_lcp: warm basis indices must be in [-1, {(1 << n) - 1}] (-1 = none), "
                         f"got range [{arr.min()}, {arr.max()}]")
    return np.ascontiguousarray(arr)


def _prep_prefer(prefer: Any, S: int, n: int) -> np.ndarray:
    if prefer is None:
        return np.full(S, -1, dtype=np.int64)
    arr = np.asarray(prefer)
    if arr.dtype.kind not in "biu":
        raise ModelTypeError(f"solve_lcp: prefer must be a boolean mask, got dtype {arr.dtype}")
    if arr.ndim == 1:
        arr = arr[None]
    if arr.shape not in ((1, n), (S, n)):
        raise ShapeError(f"solve_lcp: prefer must have shape ({n},) or ({S}, {n}), got {np.shape(prefer)}")
    bits = ((arr != 0).astype(np.int64) << np.arange(n, dtype=np.int64)).sum(axis=1)
    return np.ascontiguousarray(np.broadcast_to(bits, (S,)), dtype=np.int64)


def _prep_C(C: Any, n: int) -> tuple[np.ndarray, bool]:
    if C is None:
        return np.zeros((0, n)), False
    arr = _as_float("C", C)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != n:
        raise ShapeError(f"solve_lcp: C must have shape (m, {n}) (it maps lam to C @ lam), got {np.shape(C)}")
    _check_finite("C", arr)
    return np.ascontiguousarray(arr), True


# =====================================================================================
# python-side helpers (certificate, LP fallback)
# =====================================================================================


def certify(F: Any, q: Any, lam: Any, tol: float = 1e-9) -> LCPCertificate:
    """The certificate of a point ``lam`` for ``LCP(F, q)``, computed in NumPy.

    Parameters
    ----------
    F : array_like, shape (n, n)
    q, lam : array_like, shape (n,)
    tol : float

    Returns
    -------
    LCPCertificate
        ``passed`` says whether ``lam`` is a solution at tolerance ``tol``.
    """
    F = np.asarray(F, dtype=float)
    q = np.asarray(q, dtype=float)
    lam = np.asarray(lam, dtype=float)
    w = F @ lam + q
    lmax = float(np.abs(lam).max(initial=0.0))
    s_lam = max(1.0, lmax)
    s_w = max(1.0, float(np.abs(q).max(initial=0.0)), float(np.abs(F).max(initial=0.0)) * lmax)
    return LCPCertificate(float(lam.min(initial=np.inf)), float(w.min(initial=np.inf)),
                          float(np.abs(lam * w).max(initial=0.0)), float(tol), s_lam, s_w)


def _farkas_check(F: np.ndarray, q: np.ndarray, y: np.ndarray, tol: float) -> bool:
    """The Farkas test of Lemke's ray in :func:`sdlcs.evaluation.kernels.lemke_batch`.

    ``y >= 0``, ``F' y <= tol max(1,|F|) sum(y)`` and ``q' y < -tol s_q sum(y)``.
    """
    if not np.isfinite(y).all() or (y < 0).any() or y.max(initial=0.0) <= 0.0:
        return False
    y1 = float(y.sum())
    sq = max(1.0, float(np.abs(q).max()))
    fmax = max(1.0, float(np.abs(F).max()))
    return bool(float((F.T @ y).max()) <= tol * fmax * y1 and float(q @ y) < -tol * sq * y1)


def _farkas_lp(F: np.ndarray, q: np.ndarray, tol: float) -> np.ndarray | None:
    """Look for ``y in [0, 1]^n`` with ``F' y <= 0`` and ``q' y < 0`` by an LP; verified y or None."""
    from scipy.optimize import linprog

    if not (np.isfinite(F).all() and np.isfinite(q).all()):
        return None
    try:
        res = linprog(q, A_ub=F.T, b_ub=np.zeros(q.size), bounds=(0.0, 1.0), method="highs")
    except (ValueError, RuntimeError) as exc:  # solver exceptions never leak: inconclusive
        logger.debug("solve_lcp: Farkas LP failed (%s)", exc)
        return None
    if res.status != 0 or res.x is None:
        return None
    y = np.maximum(res.x, 0.0)
    if y.max(initial=0.0) <= 0.0:
        return None
    y = y / y.max()
    return y if _farkas_check(F, q, y, tol) else None


def _rule_key(lam: np.ndarray, prefer_bits: int, tol: float) -> tuple[int, float]:
    s_lam = max(1.0, float(lam.max(initial=0.0)))
    act = int(((lam > tol * s_lam).astype(np.int64) << np.arange(lam.size)).sum())
    dist = bin(act ^ prefer_bits).count("1") if prefer_bits >= 0 else 0
    return dist, float(lam.sum())


def _lp_decide(F: np.ndarray, q: np.ndarray, tol: float, prefer_bits: int,
               C: np.ndarray, has_c: bool) -> tuple[int, np.ndarray | None, int, int, bool]:
    """Decide a degenerate sample by one LP per basis (min sum(lam) over the basis' face).

    Returns (status, lam or None, basis, n_solutions, ambiguous_Clam).
    """
    from scipy.optimize import linprog

    n = q.size
    kk, members, off = kernels.basis_tables(n)
    proved = True
    cands: list[tuple[int, np.ndarray]] = []
    # every other basis was rejected by a clean sign violation: only these need an LP
    mask, is_p = kernels.undecided_bases(F, kk, members, off, kernels.RANK_TOL, q, tol)
    todo = np.flatnonzero(mask)
    for b in todo:
        B = members[b, :kk[b]]
        N = np.setdiff1d(np.arange(n), B)
        if B.size == 0:
            cert = certify(F, q, np.zeros(n), tol)
            if cert.passed:
                cands.append((b, np.zeros(n)))
            continue
        try:
            res = linprog(np.ones(B.size), A_ub=-F[np.ix_(N, B)] if N.size else None,
                          b_ub=q[N] if N.size else None, A_eq=F[np.ix_(B, B)], b_eq=-q[B], bounds=(0, None),
                          method="highs")
        except (ValueError, RuntimeError) as exc:  # solver exceptions never leak: inconclusive
            logger.debug("solve_lcp: face LP for basis %d failed (%s)", b, exc)
            proved = False
            continue
        if res.status == 2:
            continue
        if res.status != 0 or res.x is None:
            proved = False
            continue
        found = False
        for attempt in range(2):
            lam = np.zeros(n)
            if attempt == 0:
                lam[B] = np.maximum(res.x, 0.0)
            else:  # polish on the LP point's support
                sup = B[res.x > 1e-9 * max(1.0, float(np.abs(res.x).max()))]
                if sup.size:
                    sol = np.linalg.lstsq(F[np.ix_(B, sup)], -q[B], rcond=None)[0]
                    lam[sup] = np.maximum(sol, 0.0)
            if certify(F, q, lam, tol).passed:
                cands.append((b, lam))
                found = True
                break
        if not found:
            proved = False
    if not cands:
        # a P-matrix LCP always has a solution: numerical trouble, never NO_SOLUTION
        return (kernels.NO_SOLUTION if proved and not is_p else kernels.FAILED), None, -1, 0, False
    distinct: list[tuple[int, np.ndarray]] = []
    for b, lam in cands:
        s = max(1.0, float(lam.max()))
        if all(np.abs(lam - o).max() > tol * max(s, max(1.0, float(o.max()))) for _, o in distinct):
            distinct.append((b, lam))
    best_b, best = distinct[0]
    bk = _rule_key(best, prefer_bits, tol)
    for b, lam in distinct[1:]:
        k = _rule_key(lam, prefer_bits, tol)
        if k[0] < bk[0] or (k[0] == bk[0] and k[1] < bk[1] - tol * max(1.0, bk[1])):
            best_b, best, bk = b, lam, k
    if has_c:
        cl = np.array([C @ lam for _, lam in distinct])
        scale = max(1.0, max(float((np.abs(C) @ lam).max(initial=0.0)) for _, lam in distinct))
        amb = bool((cl.max(axis=0) - cl.min(axis=0) > tol * scale).any())
    else:
        amb = len(distinct) > 1
    return kernels.SOLVED, best, best_b, len(distinct), amb


# =====================================================================================
# public API
# =====================================================================================


def _alloc(S: int, n: int) -> dict[str, np.ndarray]:
    return dict(lam=np.empty((S, n)), w=np.empty((S, n)), status=np.empty(S, np.int8),
                basis=np.empty(S, np.int64), n_solutions=np.zeros(S, np.int32),
                ambiguous_Clam=np.zeros(S, np.bool_), degenerate=np.zeros(S, np.bool_),
                lam_min=np.empty(S), w_min=np.empty(S), comp_max=np.empty(S), lam_scale=np.empty(S),
                w_scale=np.empty(S), iterations=np.empty(S, np.int32))


def _run_enum(F3: np.ndarray, q: np.ndarray, warm: np.ndarray, prefer: np.ndarray, C: np.ndarray, has_c: bool,
              tol: float) -> dict[str, np.ndarray]:
    S, n = q.shape
    kk, members, off = kernels.basis_tables(n)
    o = _alloc(S, n)
    kernels.enum_batch(F3, F3.view(np.int64), kk, members, off, q, warm, prefer, C, has_c, tol, kernels.RANK_TOL,
                o["lam"], o["w"], o["status"], o["basis"], o["n_solutions"], o["ambiguous_Clam"], o["degenerate"],
                o["lam_min"], o["w_min"], o["comp_max"], o["lam_scale"], o["w_scale"], o["iterations"])
    o["solver"] = np.zeros(S, np.int8)
    # degenerate samples without an enumerated solution: decide them by LP, one per basis
    todo = np.flatnonzero((o["status"] == kernels.FAILED) & o["degenerate"])
    if todo.size:
        logger.debug("solve_lcp: %d degenerate sample(s) left undecided by enumeration; deciding by LP", todo.size)
    for s in todo:
        Fs = F3[s if F3.shape[0] > 1 else 0]
        st, lam, b, ns, amb = _lp_decide(Fs, q[s], tol, int(prefer[s]), C, has_c)
        o["solver"][s] = LCPSolver.LP
        o["status"][s] = st
        if st == kernels.SOLVED:
            assert lam is not None
            _store(o, s, Fs, q[s], lam, tol)
            o["basis"][s] = b
            o["n_solutions"][s] = ns
            o["ambiguous_Clam"][s] = amb
    return o


def _store(o: dict[str, np.ndarray], s: int, F: np.ndarray, q: np.ndarray, lam: np.ndarray, tol: float) -> None:
    cert = certify(F, q, lam, tol)
    o["lam"][s] = lam
    o["w"][s] = F @ lam + q
    o["lam_min"][s], o["w_min"][s], o["comp_max"][s] = cert.lam_min, cert.w_min, cert.comp_max
    o["lam_scale"][s], o["w_scale"][s] = cert.lam_scale, cert.w_scale


def _run_lemke(F3: np.ndarray, q: np.ndarray, warm: np.ndarray, tol: float, max_iter: int) -> dict[str, np.ndarray]:
    S, n = q.shape
    o = _alloc(S, n)
    o["farkas"] = np.empty((S, n))
    kernels.lemke_batch(F3, q, warm, tol, max_iter, o["lam"], o["w"], o["status"], o["basis"], o["iterations"],
                 o["lam_min"], o["w_min"], o["comp_max"], o["lam_scale"], o["w_scale"], o["farkas"])
    o["n_solutions"][:] = (o["status"] == kernels.SOLVED)
    o["solver"] = np.full(S, LCPSolver.LEMKE, np.int8)
    # Lemke gave up (ray without certificate, iteration cap): is the LCP even feasible?
    for s in np.flatnonzero(o["status"] == kernels.FAILED):
        Fs = F3[s if F3.shape[0] > 1 else 0]
        y = _farkas_lp(Fs, q[s], tol)
        if y is not None:
            o["status"][s] = kernels.NO_SOLUTION
            o["farkas"][s] = y
            o["solver"][s] = LCPSolver.LP
    return o


def solve_lcp_batch(F: Any, q: Any, *, method: str = "auto", tol: float = 1e-9, warm: Any = None,
                    prefer: Any = None, C: Any = None, max_iter: int | None = None) -> LCPBatchResult:
    """Solve ``0 <= lam_s ⊥ F_s lam_s + q_s >= 0`` for S samples.

    Parameters
    ----------
    F : array_like, shape (n, n) or (S, n, n)
        One matrix shared by all samples (fast path: its principal blocks are factored once)
        or one per sample (consecutive bit-identical matrices reuse the factorization).
    q : array_like, shape (S, n)
    method : {"auto", "enum", "lemke"}
        See the module docstring.  "auto" = "enum" for n <= 8, else "lemke".
    tol : float, default 1e-9
        Certificate tolerance (relative, see the module docstring).
    warm : int or array_like of int, shape (S,), optional
        A basis index per sample (e.g. ``result.basis`` of the previous time step) tested
        first; -1 = none.  Only speeds up P-matrix enumeration and Lemke (tested before
        pivoting); never changes the choice among several solutions.
    prefer : array_like of bool, shape (n,) or (S, n), optional
        Expected active set (``lam_i > 0``); breaks non-uniqueness in its favour.
    C : array_like, shape (m, n), optional
        A linear map; ``ambiguous_Clam`` reports whether the solutions found differ in
        ``C @ lam`` (e.g. ``C`` of the dynamics: whether the choice changes the next state).
    max_iter : int, optional
        Lemke's pivot cap, default ``max(100, 20 * (n + 1) ** 2)``.

    Returns
    -------
    LCPBatchResult

    Raises
    ------
    ShapeError
        Wrong shapes (names the array and both shapes).
    ModelTypeError
        Non-numeric data.
    ModelError
        Non-finite data, an unknown method, ``tol`` outside (0, 1), bad ``warm`` indices,
        ``method="enum"`` with n > 16.
    """
    qa = _as_float("q", q)
    if qa.ndim != 2:
        raise ShapeError(f"solve_lcp_batch: q must have shape (S, n), got {qa.shape}; "
                         "for one problem use solve_lcp or q[None, :]")
    S, n = qa.shape
    F3 = _prep_F(F, S)
    if F3.shape[1] != n:
        raise ShapeError(f"solve_lcp_batch: F is {F3.shape[1]} x {F3.shape[2]} but q has n = {n} columns; "
                         "F must be (n, n) with n = q.shape[1]")
    _check_finite("q", qa)
    qa = np.ascontiguousarray(qa)
    tol = _check_tol(tol)
    meth = _resolve_method(method, n)
    warm_a = _prep_warm(warm, S, n)
    if max_iter is None:
        max_iter = max(100, 20 * (n + 1) ** 2)
    elif not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ModelError(f"solve_lcp_batch: max_iter must be a positive integer, got {max_iter!r}")
    if meth == "enum":
        pref = _prep_prefer(prefer, S, n)
        Ca, has_c = _prep_C(C, n)
        o = _run_enum(F3, qa, warm_a, pref, Ca, has_c, tol)
        o["farkas"] = None
    else:
        _prep_prefer(prefer, S, n)  # validate only: Lemke finds one solution and cannot steer it
        _prep_C(C, n)
        o = _run_lemke(F3, qa, warm_a, tol, int(max_iter))
        if method == "auto" and n <= AUTO_RETRY_ENUM_N:
            bad = np.flatnonzero(o["status"] == kernels.FAILED)
            if bad.size:
                logger.debug("solve_lcp: Lemke failed on %d sample(s); retrying by enumeration", bad.size)
                Fb = F3 if F3.shape[0] == 1 else np.ascontiguousarray(F3[bad])
                Ca, has_c = _prep_C(C, n)
                sub = _run_enum(Fb, np.ascontiguousarray(qa[bad]), warm_a[bad], _prep_prefer(prefer, S, n)[bad],
                                Ca, has_c, tol)
                for key, val in sub.items():
                    o[key][bad] = val
                o["farkas"][bad] = np.nan
    return LCPBatchResult(tol=tol, method=meth, **o)


def solve_lcp(F: Any, q: Any, *, method: str = "auto", tol: float = 1e-9, warm: int | None = None,
              prefer: Any = None, C: Any = None, max_iter: int | None = None) -> LCPResult:
    """Solve one LCP ``0 <= lam ⊥ w = F lam + q >= 0``.

    Parameters
    ----------
    F : array_like, shape (n, n)
    q : array_like, shape (n,)
    method, tol, prefer, C, max_iter
        As in :func:`solve_lcp_batch`.
    warm : int, optional
        A basis index tested first.

    Returns
    -------
    LCPResult
        Same numbers as ``solve_lcp_batch(F, q[None], ...).result(0)``.
    """
    Fa = _as_float("F", F)
    if Fa.ndim != 2:
        raise ShapeError(f"solve_lcp: F must have shape (n, n), got {Fa.shape}; for batches use solve_lcp_batch")
    qa = _as_float("q", q)
    if qa.ndim != 1:
        raise ShapeError(f"solve_lcp: q must have shape (n,), got {qa.shape}; for batches use solve_lcp_batch")
    if Fa.shape[0] != Fa.shape[1]:
        raise ShapeError(f"solve_lcp: F must be square (n, n), got shape {Fa.shape}")
    if Fa.shape != (qa.size, qa.size):
        raise ShapeError(f"solve_lcp: F must be ({qa.size}, {qa.size}) to match q of length {qa.size}, got {Fa.shape}")
    pref = None if prefer is None else np.asarray(prefer).reshape(1, -1) if np.ndim(prefer) == 1 else prefer
    res = solve_lcp_batch(Fa, qa[None, :], method=method, tol=tol, warm=None if warm is None else [warm],
                          prefer=pref, C=C, max_iter=max_iter)
    return res.result(0)
