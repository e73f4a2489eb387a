"""Risk allocation and Gaussian margins: Boole splits, eqs. (6)-(9), (12), and Lemma IV.1."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.stats import norm

from sdlcs.errors import TaskError

__all__ = ["state_margin", "complementarity_margins", "lemma_iv1", "boole_split"]


def boole_split(delta: float, shares: Any) -> np.ndarray:
    """Split the joint budget Δ into individual risks ``share · Δ`` (Boole's inequality, eqs. (7)-(8)).

    Parameters
    ----------
    delta : float
        Joint violation budget Δ of eq. (5c).
    shares : array_like
        Fraction of Δ given to each individual chance constraint.

    Returns
    -------
    ndarray
        The individual risks.  Their sum bounds the joint violation probability.
    """
    shares = np.asarray(shares, dtype=float)
    if np.any(shares <= 0) or not np.all(np.isfinite(shares)):
        raise TaskError("boole_split: every share must be a positive finite fraction of Δ")
    return delta * shares


def state_margin(risk: Any) -> np.ndarray:
    """α = Φ⁻¹(1 − r) for individual state risks r, eq. (9b) / (14e).

    The deterministic form of ``Pr(a'x <= b) >= 1 - r`` is ``a' x̄ <= b - α sqrt(a' Σ a)``.
    """
    risk = np.asarray(risk, dtype=float)
    if np.any((risk <= 0) | (risk >= 1)):
        raise TaskError("state_margin: risks must lie in (0, 1)")
    return norm.isf(risk)


def complementarity_margins(theta: Any) -> tuple[np.ndarray, np.ndarray]:
    """ζ and η of eq. (14h)-(14i) for the risk θ of one complementarity pair.

    Contact mode (12a) is two-sided, each side with θ/2: ζ = Φ⁻¹(1 − θ/2).
    No-contact mode (12b) is one-sided: η = Φ⁻¹(1 − θ).
    With θ = Δ/(2 N nc) these are the paper's ζ = Φ⁻¹(1 − Δ/(4Nnc)) and η = Φ⁻¹(1 − Δ/(2Nnc)).
    """
    theta = np.asarray(theta, dtype=float)
    if np.any((theta <= 0) | (theta >= 1)):
        raise TaskError("complementarity_margins: θ must lie in (0, 1)")
    return norm.isf(theta / 2.0), norm.isf(theta)


def lemma_iv1(eps: float, psi: Any, ybar_max: Any = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Minimum risk θ at which each complementarity mode can be met, Lemma IV.1.

    Parameters
    ----------
    eps : float
        The relaxation ε of eq. (12).
    psi : array_like
        ψ, the std of y_{k+1,i} (the paper's ``Σ_{y,ii}`` in the lemma's statement).
    ybar_max : array_like, optional
        The largest mean gap ȳ that the no-contact mode can reach (from the bounds of the
        problem, at most M).  Default +inf.

    Returns
    -------
    theta_contact : ndarray
        (i) mode (12a) is feasible for θ > 2(1 − Φ(ε / (2ψ))); 0 where ψ = 0.
    theta_free : ndarray
        (ii) mode (12b) is feasible for θ > 1 − Φ((ȳ_max − ε)/ψ); where ψ = 0 it is 0 if
        ȳ_max >= ε and 1 (never feasible) otherwise.
    """
    psi = np.asarray(psi, dtype=float)
    ybar_max = np.broadcast_to(np.asarray(ybar_max, dtype=float), psi.shape)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        th_c = np.where(psi > 0, 2.0 * norm.sf(eps / (2.0 * np.where(psi > 0, psi, 1.0))), 0.0)
        z = (ybar_max - eps) / np.where(psi > 0, psi, 1.0)
        th_f = np.where(psi > 0, norm.sf(z), np.where(ybar_max >= eps, 0.0, 1.0))
    return th_c, th_f
