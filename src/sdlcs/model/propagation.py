"""Uncertainty propagation of an SDLCS, eq. (13), and the std ψ of the contact gaps."""

from __future__ import annotations

import numpy as np

from sdlcs.errors import ModelError, TaskError
from sdlcs.model.system import SDLCS

__all__ = ["propagate_covariance", "sigma_clambda", "contact_std"]


def sigma_clambda(system: SDLCS, lambda_wc: np.ndarray) -> np.ndarray:
    """Σ_Cλ of eq. (13b) at the worst-case λ: ``diag_i Σ_j σ(C_ij)² λ_wc,j²``.

    The entries of Cλ are independent Gaussians (assumption 3 of Sec. IV), so the matrix is
    diagonal.  Shared draws between entries of C are ignored here, as in the paper.
    """
    return np.diag((system.std_C ** 2) @ (np.asarray(lambda_wc, dtype=float) ** 2))


def propagate_covariance(system: SDLCS, Sigma0: np.ndarray, N: int, lambda_wc: np.ndarray) -> np.ndarray:
    """State covariances Σ_{x,0..N} by eq. (13b): ``Σ_{k+1} = A Σ_k A' + Σ_Cλ + W``.

    Parameters
    ----------
    system : SDLCS
    Sigma0 : ndarray, shape (nx, nx)
        Covariance of x_0.
    N : int
        Horizon.
    lambda_wc : ndarray, shape (nc,)
        Worst-case λ used for Σ_Cλ (Sec. IV-B), so Σ does not depend on the decisions.

    Returns
    -------
    ndarray, shape (N + 1, nx, nx)
    """
    A = system.A
    add = sigma_clambda(system, lambda_wc) + system.W
    out = np.empty((N + 1, system.nx, system.nx))
    out[0] = Sigma0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N):
            S = A @ out[k] @ A.T + add
            out[k + 1] = 0.5 * (S + S.T)
            if not np.all(np.isfinite(out[k + 1])):
                rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if np.all(np.isfinite(A)) else float("nan")
                raise ModelError(f"covariance propagation (eq. 13b) overflows at step {k + 1} of {N}: "
                                 f"Σ_x grows without bound (spectral radius of A = {rho:.3g}); "
                                 "check A, W and Sigma0, or shorten the horizon N")
    return out


def contact_std(system: SDLCS, Sigma_x: np.ndarray, lambda_wc: np.ndarray, model: str) -> np.ndarray:
    """ψ_{k,i}, the std of y_{k+1,i} = D x_k + E u_k + F λ_{k+1} + h + v_k, for k = 0..N-1.

    Parameters
    ----------
    system : SDLCS
    Sigma_x : ndarray, shape (N + 1, nx, nx)
        From :func:`propagate_covariance`.
    lambda_wc : ndarray, shape (nc,)
    model : {"state", "param", "full"}
        "state": ``(D Σ_{x,k} D')_ii``; "param": ``Σ_j σ(F_ij)² λ_wc,j² + σ(h_i)² + V_ii``;
        "full": both (BENCHMARKS.md, a choice of reading).

    Returns
    -------
    ndarray, shape (N, nc)
    """
    if model not in ("state", "param", "full"):
        raise TaskError(f"psi_model must be 'state', 'param' or 'full', got {model!r}")
    N = Sigma_x.shape[0] - 1
    var = np.zeros((N, system.nc))
    if model in ("state", "full"):
        D = system.D
        var += np.einsum("ij,kjl,il->ki", D, Sigma_x[:N], D)
    if model in ("param", "full"):
        var += ((system.std_F ** 2) @ (np.asarray(lambda_wc, dtype=float) ** 2) + system.std_h ** 2 + np.diag(system.V))[None, :]
    return np.sqrt(np.maximum(var, 0.0))
