"""A solver-neutral mixed-integer quadratic program.

.. math::

    \\min_v \\tfrac12 v^\\top P v + q^\\top v + c \\quad \\text{s.t.}\\quad
    A_{eq} v = b_{eq},\\; A_{in} v \\le b_{in},\\; lb \\le v \\le ub,\\; v_j \\in \\mathbb{Z}\\ (j \\in I)

The compilers of :mod:`sdlcs.formulations` build this value; the backends of
:mod:`sdlcs.solvers` consume it.  ``layout`` maps the flat vector back to the named blocks
(x̄, u, λ, z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp

__all__ = ["MIQP", "Block", "Indicators", "drop_negligible_terms"]


@dataclass(frozen=True)
class Block:
    """A named block of the variable vector: ``v[offset : offset + prod(shape)]`` reshaped."""

    offset: int
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        """Number of entries."""
        return int(np.prod(self.shape))

    @property
    def slice(self) -> slice:
        """The slice of the flat vector."""
        return slice(self.offset, self.offset + self.size)


@dataclass(frozen=True, eq=False)
class Indicators:
    """Big-M rows of ``A_in`` restated as indicator constraints, for backends that have them.

    A backend that uses them drops the rows ``replaces`` of ``A_in`` and adds, for each q,
    ``v[var[q]] == value[q]  =>  A[q] v <= b[q]``, plus the plain rows ``A_lin v <= b_lin``
    (valid in every mode).  The two statements have the same feasible set; backends
    without indicator constraints ignore this field.  The matrices may have fewer columns
    than the problem (a wrapper that appended variables); missing columns are zero.
    """

    var: np.ndarray
    value: np.ndarray
    A: sp.csr_matrix
    b: np.ndarray
    replaces: np.ndarray
    A_lin: sp.csr_matrix
    b_lin: np.ndarray

    def padded(self, n: int) -> "Indicators":
        """The same with the matrices widened to ``n`` columns."""
        def pad(A: sp.csr_matrix) -> sp.csr_matrix:
            A = sp.csr_matrix(A)
            return A if A.shape[1] == n else sp.hstack([A, sp.csr_matrix((A.shape[0], n - A.shape[1]))], format="csr")
        return Indicators(self.var, self.value, pad(self.A), self.b, self.replaces, pad(self.A_lin), self.b_lin)


def is_diagonal(P: sp.spmatrix) -> bool:
    """Whether the sparse matrix ``P`` has no off-diagonal nonzero (a separable cost)."""
    P = sp.csc_matrix(P)
    return (P - sp.diags(P.diagonal())).count_nonzero() == 0


#: A term a_j v_j of an inequality row is negligible when |a_j| max(|lb_j|, |ub_j|) is at most
#: this: a tenth of SCIP's feasibility tolerance (1e-8), so dropping it moves no point that a
#: solver would judge differently.
NEGLIGIBLE_TERM = 1e-9


def drop_negligible_terms(A: sp.spmatrix, b: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                          tol: float = NEGLIGIBLE_TERM) -> tuple[sp.csr_matrix, np.ndarray, dict[str, float]]:
    """Remove the terms of ``A v <= b`` that no point within the bounds can make count.

    A term a_j v_j with |a_j| max(|lb_j|, |ub_j|) <= ``tol`` is dropped and its least value over
    [lb_j, ub_j] is moved to the right-hand side, so the new rows are a relaxation of the old
    ones that a point violates by at most the sum of the dropped terms' ranges.  Such terms
    arise as big-M coefficients of eq. (14g)-(14i) and of the hull cuts when the LP bounds
    prove a force or a gap to be (numerically) zero: a coefficient of 1e-10 on a binary
    beside coefficients of order one leaves the LP ill-conditioned, and SoPlex then reports
    unresolved numerical trouble and SCIP branches on pseudo-solutions with a bound of 0 (the
    dual manipulators at N = 40, docs/solve_speed.md).  Terms on variables fixed to 0 are
    dropped exactly.

    The result is only valid for these bounds: a compiled model is reused with other bounds
    on x̄_0 and z (fixed-mode QPs, the closed loop), where a term on a column fixed to 0 here
    counts.  So it is applied by the SCIP backend to the model it is about to read
    (:meth:`sdlcs.solvers.scip.ScipBackend.build`), never to the compiled problem.

    Parameters
    ----------
    A : sparse matrix (m, n)
    b : ndarray (m,)
    lb, ub : ndarray (n,)
        Variable bounds (may be infinite: such a term is kept).
    tol : float

    Returns
    -------
    A, b : the cleaned rows (same shape; a row may become empty)
    info : dict
        ``dropped`` (terms) and ``max_relaxation`` (the largest sum, over one row, of the
        dropped terms' ranges).
    """
    A = sp.csr_matrix(A, copy=True)
    A.eliminate_zeros()
    b = np.array(b, dtype=float, copy=True)
    cols = A.indices
    lo, hi = np.asarray(lb, float)[cols], np.asarray(ub, float)[cols]
    with np.errstate(invalid="ignore"):
        size = np.abs(A.data) * np.maximum(np.abs(lo), np.abs(hi))
    kill = np.isfinite(size) & (size <= tol)
    info = {"dropped": int(kill.sum()), "max_relaxation": 0.0}
    if not kill.any():
        return A, b, info
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    a = A.data[kill]
    least = np.minimum(a * lo[kill], a * hi[kill])
    np.add.at(b, rows[kill], -least)
    span = np.zeros(A.shape[0])
    np.add.at(span, rows[kill], np.abs(a) * (hi[kill] - lo[kill]))
    info["max_relaxation"] = float(span.max())
    A.data[kill] = 0.0
    A.eliminate_zeros()
    return A, b, info


@dataclass(frozen=True, eq=False)
class MIQP:
    """Data of a mixed-integer QP with sparse matrices (see the module docstring).

    Attributes
    ----------
    P : scipy.sparse.csc_matrix, shape (n, n)
        Symmetric PSD Hessian (objective ``½ v'Pv + q'v + c``).
    q : ndarray (n,)
    c : float
    A_eq, A_in : scipy.sparse.csr_matrix
    b_eq, b_in : ndarray
    lb, ub : ndarray (n,)
        May hold ±inf.
    integer : ndarray of bool (n,)
        Integer variables (all binaries here, with bounds 0..1).
    layout : dict of str to Block
        Named blocks, at least "x", "u", "lam", "z".
    row_names_in : tuple of str
        A label per inequality row family, used in diagnostics (one per row).
    priority : ndarray of int (n,), optional
        Branching priorities (higher first), for backends that support them.
    start : ndarray (n,), optional
        A MIP start (NaN where not given).
    indicators : Indicators, optional
        The mode rows as indicator constraints (for backends that have them).
    refine : callable, optional
        ``refine(v)`` returns this problem re-compiled with the feasible point ``v`` as its
        MIP start (polished, and its cost as an objective cutoff; same optimum), or None.
        A backend may call it when its root node leaves the gap wide open
        (:mod:`sdlcs.solvers.scip`).  Set by the MIQPCC and deterministic compilers when the
        cutoff applies; a compiler that adds rows to their model must drop it.  Picklable
        (a ``functools.partial``).
    guess : callable, optional
        ``guess(prob, v)`` returns ``(point, source)``: a feasible point of ``prob`` (or None)
        built from the relaxation point ``v`` (flat, or None) by a model-aware heuristic, and
        a label of where it came from.  A backend may call it while it has no incumbent
        (:mod:`sdlcs.solvers.scip`: SCIP's LP at a node).  Set by the MIQPCC and
        deterministic compilers (:class:`~sdlcs.formulations.rollout.RolloutGuess`: a
        rollout of the mean LCS, then a fixed-mode QP); it is solved on the problem it is
        given, so a compiler that adds rows or continuous columns may keep it.  Picklable.
    """

    P: sp.csc_matrix
    q: np.ndarray
    c: float
    A_eq: sp.csr_matrix
    b_eq: np.ndarray
    A_in: sp.csr_matrix
    b_in: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    integer: np.ndarray
    layout: dict[str, Block]
    row_names_in: tuple[str, ...] = ()
    priority: np.ndarray | None = None
    start: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    indicators: Indicators | None = None
    refine: Callable[[np.ndarray], "MIQP | None"] | None = None
    guess: Callable[["MIQP", np.ndarray | None], tuple[np.ndarray | None, str]] | None = None

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.q.shape[0])

    @property
    def n_integer(self) -> int:
        """Number of integer variables."""
        return int(self.integer.sum())

    @property
    def n_quadratic(self) -> int:
        """Number of variables that appear in the quadratic part of the objective."""
        P = self.P.tocsc()
        return int(np.count_nonzero(np.diff(P.indptr)))

    def objective(self, v: np.ndarray) -> float:
        """Objective value at ``v``."""
        return float(0.5 * v @ (self.P @ v) + self.q @ v + self.c)

    def extract(self, v: np.ndarray) -> dict[str, np.ndarray]:
        """Split a flat solution into its named blocks."""
        return {name: np.asarray(v[b.slice], dtype=float).reshape(b.shape) for name, b in self.layout.items()}

    def residuals(self, v: np.ndarray) -> dict[str, float]:
        """Largest violation of each constraint class at ``v`` (0 when satisfied)."""
        req = self.A_eq @ v - self.b_eq
        rin = self.A_in @ v - self.b_in
        ints = v[self.integer]
        return {
            "eq": float(np.abs(req).max(initial=0.0)),
            "ineq": float(np.maximum(rin, 0.0).max(initial=0.0)),
            "bounds": float(max(np.maximum(self.lb - v, 0.0).max(initial=0.0), np.maximum(v - self.ub, 0.0).max(initial=0.0))),
            "integrality": float(np.abs(ints - np.round(ints)).max(initial=0.0)),
        }
