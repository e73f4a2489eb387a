r"""A solver-neutral nonlinear program with complementarity constraints (an MPCC).

The NLP baselines (ERM [13], :mod:`sdlcs.formulations.erm`, and the chance complementarity
of [14], :mod:`sdlcs.formulations.ccc_nlp`) compile into this value; an NLP backend
(:mod:`sdlcs.solvers.ipopt`) turns it into its own expressions.  Over the flat variable
vector ``v`` (blocks x̄, u, λ, z, ȳ of :attr:`NLP.layout`) it reads

.. math::

    \min_v\; \tfrac12 v^\top P v + q^\top v + c
        + \sum_{m} w_m\, \mathbb{E}\big[\min(\lambda_m, Y_m)^2\big],
        \quad Y_m \sim N(\bar y_m, \sigma_m(v)^2)

    \text{s.t.}\quad A_{eq} v = b_{eq},\; A_{in} v \le b_{in},\; lb \le v \le ub,

    \bar y_m \ge \ell_m + a_m\, \sigma_m(v)                       \quad\text{(gap lower bound)}

    \lambda_m \big(\bar y_m - c_m - b_m\, \sigma_m(v)\big) \le s  \quad\text{(relaxed complementarity)}

with one pair ``m = k nc + i`` per complementarity pair (k, i), ``λ_m = λ_{k+1,i}`` and
``ȳ_m = ȳ_{k+1,i}``.  The complementarity rows are relaxed in the Scholtes way (``≤ s``
instead of ``≤ 0``); the backend drives ``s`` along :attr:`Relaxation.schedule` to
:attr:`Relaxation.s_final`, warm-starting each stage from the previous one.

The std of each gap is a smooth function of the decision (:class:`GapStd`):
``σ_m(v) = sqrt(floor² + const_m + Σ_{r: pair_r = m} (S_r v + o_r)²)``.

Everything the objective and the checks need is evaluated here with numpy
(:meth:`NLP.objective`, :meth:`NLP.check`), so a backend's point is re-verified
independently of the backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.special import ndtr

from sdlcs.solvers.miqp import Block

__all__ = ["NLP", "GapStd", "Relaxation", "expected_min_squared", "NLP_CHECK_TOL", "COMP_TOL"]

#: Tolerance of the NLP's own re-verification (gap definition and gap lower bounds),
#: scaled by ``max(1, |right-hand side|)`` like :data:`sdlcs.verify.VERIFY_TOL`.
NLP_CHECK_TOL = 1e-6
#: Absolute tolerance on the final relaxed complementarity: a point passes when
#: ``max_m [λ_m (ȳ_m − c_m − b_m σ_m)]_+ <= s_final + COMP_TOL``.
COMP_TOL = 1e-7

_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)


def expected_min_squared(lam: Any, mu: Any, sigma: Any) -> np.ndarray:
    r"""``E[min(λ, Y)²]`` for ``Y ~ N(μ, σ²)``: the ERM integrand of [13] with ψ = min, eq. (4).

    With ``z = (λ − μ)/σ``, ``Φ`` and ``φ`` the standard normal cdf and pdf,

    .. math::

        E[\min(\lambda, Y)^2] = \lambda^2 (1 - \Phi(z)) + (\sigma^2 + \mu^2)\Phi(z)
                                 - \sigma(\lambda + \mu)\varphi(z),

    which is the issue's ``λ² − σ²(λ+μ)·pdf + (σ²+μ²−λ²)·cdf`` with ``pdf = φ(z)/σ`` and
    ``cdf = Φ(z)``.  Derivation: ``min(λ, Y) = Y`` on ``{Y < λ}`` and ``λ`` otherwise, so
    ``E = E[Y² 1{Y<λ}] + λ² P(Y ≥ λ)``; with ``Y = μ + σT`` and
    ``E[1{T<z}] = Φ(z)``, ``E[T 1{T<z}] = −φ(z)``, ``E[T² 1{T<z}] = Φ(z) − zφ(z)`` the first
    term is ``(μ² + σ²)Φ(z) − 2μσφ(z) − σ² zφ(z)`` and ``σ(2μ + σz) = σ(λ + μ)``.

    For ``σ = 0`` the value is ``min(λ, μ)²`` (the deterministic residual); it is returned
    exactly there.

    Parameters
    ----------
    lam, mu, sigma : array_like
        Broadcast together; ``sigma >= 0``.

    Returns
    -------
    ndarray
    """
    lam, mu, sigma = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (lam, mu, sigma)))
    shape = lam.shape
    lam, mu, sigma = lam.ravel(), mu.ravel(), sigma.ravel()
    out = np.minimum(lam, mu) ** 2
    pos = sigma > 0
    if np.any(pos):
        s = sigma[pos]
        la, m = lam[pos], mu[pos]
        with np.errstate(over="ignore"):
            z = (la - m) / s
            cdf = ndtr(z)
            sf = ndtr(-z)
            pdf = np.exp(-0.5 * z * z) * _INV_SQRT2PI
        out[pos] = la * la * sf + (s * s + m * m) * cdf - s * (la + m) * pdf
    return out.reshape(shape)


@dataclass(frozen=True, eq=False)
class GapStd:
    """The std of each complementarity gap, ``σ_m(v) = sqrt(floor² + const_m + Σ_r (S_r v + o_r)²)``.

    Attributes
    ----------
    S : scipy.sparse.csr_matrix, shape (R, n)
        One row per (pair, independent draw) whose contribution depends on the decision.
    offset : ndarray (R,)
        The constant part of each such contribution.
    row_pair : ndarray of int (R,)
        The pair ``m`` of each row.
    const : ndarray (M,)
        Variance that does not depend on the decision (σ(h)², V_ii, or everything when
        the std is evaluated at λ_wc).
    uncertain : ndarray of bool (M,)
        Whether the gap has any uncertainty at all (else σ_m is only the floor).
    floor : float
        Added in quadrature so that σ is smooth and positive (a numerical smoothing).
    """

    S: sp.csr_matrix
    offset: np.ndarray
    row_pair: np.ndarray
    const: np.ndarray
    uncertain: np.ndarray
    floor: float

    @property
    def M(self) -> int:
        """Number of pairs."""
        return int(self.const.shape[0])

    @property
    def aggregate(self) -> sp.csr_matrix:
        """(M, R) 0/1 matrix summing the rows of each pair."""
        R = self.S.shape[0]
        return sp.csr_matrix((np.ones(R), (self.row_pair, np.arange(R))), shape=(self.M, R))

    @property
    def depends_on_v(self) -> np.ndarray:
        """Per pair: whether σ_m changes with the decision."""
        out = np.zeros(self.M, bool)
        if self.S.shape[0]:
            nz = np.diff(self.S.tocsr().indptr) > 0
            out[self.row_pair[nz]] = True
        return out

    def value(self, v: np.ndarray) -> np.ndarray:
        """σ_m(v) for every pair."""
        var = self.const + self.floor ** 2
        if self.S.shape[0]:
            r = self.S @ v + self.offset
            var = var + self.aggregate @ (r * r)
        return np.sqrt(var)


@dataclass(frozen=True)
class Relaxation:
    """Scholtes relaxation ``λ_m (ȳ_m − c_m − b_m σ_m) <= s`` and its homotopy.

    Attributes
    ----------
    kind : str
        "scholtes".
    schedule : tuple of float
        The values of s, decreasing, ending with ``s_final``; each stage is warm-started
        from the previous one.
    comp_tol : float
        A final point passes when its largest product is at most ``s_final + comp_tol``.
    polish : bool
        After the last stage, fix the modes it identifies (contact where ``λ_m >= ȳ_m − c_m``)
        and re-solve without complementarity rows; the polished point (exactly complementary)
        replaces the relaxed one when that solve succeeds.
    """

    kind: str
    schedule: tuple[float, ...]
    comp_tol: float = COMP_TOL
    polish: bool = True

    @property
    def s_final(self) -> float:
        """The last relaxation value."""
        return float(self.schedule[-1])

    @staticmethod
    def geometric(s0: float, s_final: float, factor: float) -> tuple[float, ...]:
        """``s0, s0·factor, ...`` down to ``s_final`` (included); ``(s_final,)`` if ``s0 <= s_final``."""
        out = []
        s = float(s0)
        while s > s_final * (1.0 + 1e-12):
            out.append(s)
            s *= factor
        out.append(float(s_final))
        return tuple(out)


@dataclass(frozen=True, eq=False)
class NLP:
    """Data of the MPCC described in the module docstring.

    Attributes
    ----------
    P, q, c
        Quadratic part of the objective, ``½ v'Pv + q'v + c``.
    A_eq, b_eq, A_in, b_in, lb, ub
        Linear constraints and bounds (bounds may be ±inf).
    layout : dict of str to Block
        Named blocks: "x", "u", "lam", "z" (unused by NLP methods, fixed at 0), "y" (ȳ).
    lam_index, gap_index : ndarray of int (M,)
        Index in ``v`` of λ_m and ȳ_m.
    sigma : GapStd
    erm_weight : ndarray (M,)
        Weight w_m of the ERM term of each pair (β, or 0 for none).
    gap_lo, gap_lo_sigma : ndarray (M,)
        The gap lower bound ``ȳ_m >= gap_lo_m + gap_lo_sigma_m σ_m(v)``.
    comp : ndarray of bool (M,)
        Pairs that carry a complementarity row.
    comp_shift, comp_shift_sigma : ndarray (M,)
        ``c_m`` and ``b_m`` of the complementarity row.
    relaxation : Relaxation
    row_names_in : tuple of str
        One label per linear inequality row.
    start : ndarray (n,) or None
        Initial guess.
    meta : dict
        Method name and provenance of the pieces.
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
    layout: dict[str, Block]
    lam_index: np.ndarray
    gap_index: np.ndarray
    sigma: GapStd
    erm_weight: np.ndarray
    gap_lo: np.ndarray
    gap_lo_sigma: np.ndarray
    comp: np.ndarray
    comp_shift: np.ndarray
    comp_shift_sigma: np.ndarray
    relaxation: Relaxation
    row_names_in: tuple[str, ...] = ()
    start: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    # ----------------------------------------------------------------- sizes
    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.q.shape[0])

    @property
    def n_integer(self) -> int:
        """Always 0 (an NLP has no integer variables)."""
        return 0

    @property
    def M(self) -> int:
        """Number of complementarity pairs."""
        return int(self.lam_index.shape[0])

    # ------------------------------------------------------------- pieces
    def quadratic(self, v: np.ndarray) -> float:
        """``½ v'Pv + q'v + c`` (the task cost, eq. (14a))."""
        return float(0.5 * v @ (self.P @ v) + self.q @ v + self.c)

    def erm_terms(self, v: np.ndarray) -> np.ndarray:
        """``E[min(λ_m, Y_m)²]`` for every pair (unweighted), see :func:`expected_min_squared`."""
        return expected_min_squared(v[self.lam_index], v[self.gap_index], self.sigma.value(v))

    def erm(self, v: np.ndarray) -> float:
        """The ERM part of the objective, ``Σ_m w_m E[min(λ_m, Y_m)²]``."""
        w = self.erm_weight
        if not np.any(w):
            return 0.0
        return float(w @ self.erm_terms(v))

    def objective(self, v: np.ndarray) -> float:
        """The full objective at ``v``."""
        return self.quadratic(v) + self.erm(v)

    def extract(self, v: np.ndarray) -> dict[str, np.ndarray]:
        """Split a flat point into its named blocks."""
        return {name: np.asarray(v[b.slice], dtype=float).reshape(b.shape) for name, b in self.layout.items()}

    def gap_lower(self, v: np.ndarray) -> np.ndarray:
        """Right-hand side of the gap lower bound at ``v``."""
        return self.gap_lo + self.gap_lo_sigma * self.sigma.value(v)

    def comp_products(self, v: np.ndarray) -> np.ndarray:
        """``λ_m (ȳ_m − c_m − b_m σ_m(v))`` for every pair (NaN-free; 0 where ``comp`` is False)."""
        sig = self.sigma.value(v)
        prod = v[self.lam_index] * (v[self.gap_index] - self.comp_shift - self.comp_shift_sigma * sig)
        return np.where(self.comp, prod, 0.0)

    def complementarity_residual(self, v: np.ndarray) -> float:
        """``max_m [λ_m (ȳ_m − c_m − b_m σ_m)]_+``: what the relaxation bounds by s."""
        return float(np.maximum(self.comp_products(v), 0.0).max(initial=0.0))

    def natural_residual(self, v: np.ndarray) -> float:
        """``max_m |min(λ_m, ȳ_m − c_m − b_m σ_m)|`` over the pairs with a complementarity row.

        The scale-aware MPCC residual (in units of λ or ȳ); 0 at an exact complementary point
        (for the ε-form of ERM it is measured on the shifted gap ȳ − ε).
        """
        sig = self.sigma.value(v)
        g = v[self.gap_index] - self.comp_shift - self.comp_shift_sigma * sig
        r = np.abs(np.minimum(v[self.lam_index], np.maximum(g, 0.0)))
        return float(np.where(self.comp, r, 0.0).max(initial=0.0))

    def residuals(self, v: np.ndarray) -> dict[str, float]:
        """Largest unscaled violation of each constraint class at ``v`` (0 when satisfied)."""
        req = self.A_eq @ v - self.b_eq
        rin = self.A_in @ v - self.b_in
        with np.errstate(invalid="ignore"):
            bnd = max(np.maximum(self.lb - v, 0.0).max(initial=0.0), np.maximum(v - self.ub, 0.0).max(initial=0.0))
        return {
            "eq": float(np.abs(req).max(initial=0.0)),
            "ineq": float(np.maximum(rin, 0.0).max(initial=0.0)),
            "bounds": float(bnd),
            "gap lower bound": float(np.maximum(self.gap_lower(v) - v[self.gap_index], 0.0).max(initial=0.0)),
            "complementarity": self.complementarity_residual(v),
        }

    def check(self, v: np.ndarray, *, tol: float = NLP_CHECK_TOL,
              s: float | None = None) -> tuple[bool, dict[str, float], str]:
        """The NLP's own re-verification of a point, beyond :func:`sdlcs.verify.verify_point`.

        Checks (each scaled by ``max(1, |rhs|)`` except complementarity):

        - "gap definition": ``ȳ = D x̄_k + E u_k + F λ_{k+1} + h`` (the ȳ block against its rows);
        - "gap lower bound": ``ȳ_m >= gap_lo_m + gap_lo_sigma_m σ_m``;
        - "variable bounds": every bound of ``v`` (includes λ fixed at 0, z at 0);
        - "relaxed complementarity": ``max_m [λ_m(ȳ_m − c_m − b_m σ_m)]_+ <= s + comp_tol``,
          with ``s`` the final relaxation (default ``relaxation.s_final``).

        Returns
        -------
        ok : bool
        violations : dict
            Scaled violation per family, the raw complementarity residual under
            "complementarity residual" and the allowed value under "complementarity allowed".
        worst : str
            The failing family and its value, or "".
        """
        s = self.relaxation.s_final if s is None else float(s)
        viol: dict[str, float] = {}
        req = self.A_eq @ v - self.b_eq
        scale = np.maximum(1.0, np.abs(self.b_eq))
        viol["linear equalities (dynamics, gap definition)"] = float((np.abs(req) / scale).max(initial=0.0))
        rin = self.A_in @ v - self.b_in
        viol["linear inequalities"] = float((np.maximum(rin, 0.0) / np.maximum(1.0, np.abs(self.b_in))).max(initial=0.0))
        lo_v = np.where(np.isfinite(self.lb), self.lb - v, 0.0)
        hi_v = np.where(np.isfinite(self.ub), v - self.ub, 0.0)
        bscale = np.maximum(1.0, np.maximum(np.where(np.isfinite(self.lb), np.abs(self.lb), 0.0),
                                            np.where(np.isfinite(self.ub), np.abs(self.ub), 0.0)))
        viol["variable bounds"] = float((np.maximum(np.maximum(lo_v, hi_v), 0.0) / bscale).max(initial=0.0))
        glo = self.gap_lower(v)
        viol["gap lower bound"] = float((np.maximum(glo - v[self.gap_index], 0.0) / np.maximum(1.0, np.abs(glo))).max(initial=0.0))
        comp = self.complementarity_residual(v)
        allowed = s + self.relaxation.comp_tol
        viol["complementarity residual"] = comp
        viol["complementarity allowed"] = allowed
        worst = ""
        worst_v = 0.0
        for name, val in viol.items():
            if name.startswith("complementarity"):
                continue
            if not np.isfinite(val) or val > tol:
                if not np.isfinite(val) or val > worst_v:
                    worst, worst_v = f"{name}: {val:.3g} (tolerance {tol:g})", val if np.isfinite(val) else np.inf
        if not np.isfinite(comp) or comp > allowed:
            if not worst:
                worst = (f"relaxed complementarity: max λ(ȳ − shift) = {comp:.3g} exceeds s_final + comp_tol = "
                         f"{allowed:.3g}")
        return (worst == ""), viol, worst
