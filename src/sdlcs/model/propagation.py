"""Uncertainty propagation of an SDLCS: eq. (13) and the std ψ of the contact gaps, and the
mode-aware propagation through the active sets' affine dynamics (docs/modeaware.md)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sdlcs.errors import ModelError, TaskError
from sdlcs.model.system import SDLCS

__all__ = ["propagate_covariance", "sigma_clambda", "contact_std", "ModeAwareSpread", "propagate_mode_aware",
           "active_response", "active_sets", "effective_columns", "SINGULAR_COND", "ACTIVE_TOL"]

log = logging.getLogger(__name__)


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


# --------------------------------------------------------------------------- mode-aware propagation
#: A contact block F_AA whose condition number exceeds this is treated as singular (its
#: response is then taken by least squares, and the step is reported).
SINGULAR_COND = 1e12


@dataclass(frozen=True, eq=False)
class ModeAwareSpread:
    """The spread of a plan propagated through its modes' affine dynamics (docs/modeaware.md).

    Attributes
    ----------
    Sigma_x : ndarray (N + 1, nx, nx)
        State covariances, eq. (MA-3) of docs/modeaware.md (replaces eq. 13b).
    psi : ndarray (N, nc)
        Std of the contact gaps y_{k+1,i} at the planned forces, from the sources of the
        task's ``psi_model`` (replaces ψ of eq. 14).
    transitions : ndarray (N, nx, nx)
        T_k = A − C_A F_AA⁻¹ D_A, the map of a state error from x_k to x_{k+1} in mode k.
    cross : ndarray (N + 1, nx, n_draws)
        Cov(x_k, ξ): the correlation of the state with the per-trajectory parameter draws ξ
        (zero with per-step draws).
    modes : ndarray of bool (N, nc)
        The active sets used (:func:`active_sets`: contact mode with a positive planned force).
    singular : tuple of int
        Steps whose active block F_AA was singular (least-squares response used).
    per_step_params : bool
        Whether C, F, h were taken as drawn at every step (else once per trajectory).
    """

    Sigma_x: np.ndarray
    psi: np.ndarray
    transitions: np.ndarray
    cross: np.ndarray
    modes: np.ndarray
    singular: tuple[int, ...] = ()
    per_step_params: bool = False


#: A contact in contact mode counts as active when its planned force exceeds this fraction of the
#: step's largest force (at least 1): with λ̄ = 0 the exact LCP leaves it open at the plan's gap.
ACTIVE_TOL = 1e-9


def active_sets(modes: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The active set A_k of every step: contact mode (z = 1) with a positive planned force.

    A pair in contact mode with λ̄ = 0 sits at its gap ȳ ∈ [ζψ, ε − ζψ] without force; the
    exact LCP keeps it open there, so it does not hold the state (docs/modeaware.md).
    The same threshold picks the evaluator's preferred active set (``RolloutModel.prefer``).

    Returns
    -------
    ndarray of bool (N, nc)
    """
    lam = np.asarray(lam, dtype=float)
    scale = np.maximum(1.0, np.abs(lam).max(axis=1, keepdims=True)) if lam.size else 1.0
    return (np.asarray(modes) > 0.5) & (lam > ACTIVE_TOL * scale)


def active_response(system: SDLCS, active: np.ndarray) -> np.ndarray:
    """K = C_A F_AA⁻¹ (nx × |A|): how the active forces move the state per unit of their gaps' offset.

    With the active set A held (y_A = 0, λ_N = 0), the contact rows give
    ``F_AA λ_A = −(D_A x + E_A u + h_A + v_A)``, so ``C λ = −K (D_A x + E_A u + h_A + v_A)``.
    Coupled blocks (a friction cone's γ, λ+, λ−) are solved together.  A singular F_AA
    (cond > :data:`SINGULAR_COND`) is answered by least squares.

    Returns
    -------
    ndarray (nx, |A|)
    """
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return np.zeros((system.nx, 0))
    Faa = system.F[np.ix_(idx, idx)]
    Ca = system.C[:, idx]
    if np.linalg.cond(Faa) > SINGULAR_COND:
        return Ca @ np.linalg.pinv(Faa)
    return np.linalg.solve(Faa.T, Ca.T).T


def _draw_matrices(system: SDLCS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per independent draw d: the perturbations δC_d, δF_d, δh_d of one unit standard normal."""
    draws, stds = system.uncertain_entries()
    nd = len(draws)
    dC = np.zeros((nd, system.nx, system.nc))
    dF = np.zeros((nd, system.nc, system.nc))
    dh = np.zeros((nd, system.nc))
    pos = 0
    for d, group in enumerate(draws):
        for e in group:
            target = {"C": dC, "F": dF, "h": dh}[e[0]]
            target[(d, *e[1:])] += stds[pos]
            pos += 1
    return dC, dF, dh


def propagate_mode_aware(system: SDLCS, Sigma0: np.ndarray, modes: np.ndarray, lam: np.ndarray, *,
                         psi_model: str = "full", per_step_params: bool = False) -> ModeAwareSpread:
    """Mean-error covariances through the active sets' affine dynamics (replaces eq. 13b and ψ).

    For a given mode sequence (the active set A_k of step k: contact where ``modes`` is true)
    the exact LCP keeps y_A = 0 and λ_N = 0, so a state error δx_k, a parameter draw ξ and the
    noise move the state by (docs/modeaware.md, eqs. MA-1 to MA-4)

    .. math::

        \\delta x_{k+1} = T_k \\delta x_k + G_k \\xi + w_k - K_k v_{A,k},\\qquad
        T_k = A - K_k D_A,\\quad K_k = C_A F_{AA}^{-1},

        G_k[:, d] = \\delta C_d \\bar\\lambda_{k+1} - K_k (\\delta F_d \\bar\\lambda_{k+1} + \\delta h_d)_A,

    the parameter sensitivities taken at the plan's own forces λ̄ (not at λ_wc).  With the
    parameters drawn once per trajectory (the evaluator's default) ξ is shared by all steps,
    so the covariance is propagated jointly with Cov(δx_k, ξ).  The result is exact for a
    system that stays in its modes and has deterministic C and F (first order otherwise).

    Parameters
    ----------
    system : SDLCS
    Sigma0 : ndarray (nx, nx)
    modes : array_like (N, nc)
        1 / True = contact (z of eq. 14); a contact-mode pair with λ̄ = 0 is not active
        (:func:`active_sets`).
    lam : array_like (N, nc)
        The planned forces λ̄_1..λ̄_N.
    psi_model : {"state", "param", "full"}
        Which sources enter ψ: the state error (D δx, including the part the parameters
        drove into the state), the direct parameter and contact-noise part at λ̄, or both
        with their correlation.
    per_step_params : bool
        Take C, F, h as drawn afresh at every step (then they act like noise).

    Returns
    -------
    ModeAwareSpread
    """
    if psi_model not in ("state", "param", "full"):
        raise TaskError(f"psi_model must be 'state', 'param' or 'full', got {psi_model!r}")
    lam = np.asarray(lam, dtype=float)
    modes = active_sets(modes, lam)
    N, nc = modes.shape
    if lam.shape != (N, nc) or nc != system.nc:
        raise TaskError(f"mode-aware propagation: modes {modes.shape} and lam {lam.shape} must both be "
                        f"(N, nc) = (N, {system.nc})")
    nx = system.nx
    A, D, W, V = system.A, system.D, system.W, system.V
    dC, dF, dh = _draw_matrices(system)
    nd = dC.shape[0]
    Sig = np.empty((N + 1, nx, nx))
    X = np.zeros((N + 1, nx, nd))
    T_all = np.empty((N, nx, nx))
    var = np.zeros((N, nc))
    Sig[0] = Sigma0
    singular: list[int] = []
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N):
            act = modes[k]
            idx = np.flatnonzero(act)
            if idx.size and np.linalg.cond(system.F[np.ix_(idx, idx)]) > SINGULAR_COND:
                singular.append(k)
            K = active_response(system, act)
            T = A - K @ D[idx] if idx.size else A.copy()
            T_all[k] = T
            # parameter part of the open gaps at the planned forces, one column per draw: (nc, nd)
            gy = (dF @ lam[k]).T + dh.T
            G = (dC @ lam[k]).T - K @ gy[idx]
            # ψ of the gaps y_{k+1} = D x_k + ... at the planned forces
            st = np.einsum("ij,jl,il->i", D, Sig[k], D)
            pa = (gy ** 2).sum(axis=1) + np.diag(V)
            cr = 2.0 * np.einsum("ij,jd,id->i", D, X[k], gy)
            var[k] = {"state": st, "param": pa, "full": st + pa + cr}[psi_model]
            Kv = K @ V[np.ix_(idx, idx)] @ K.T if idx.size else 0.0
            TX = T @ X[k]
            S = T @ Sig[k] @ T.T + W + Kv + G @ G.T
            if per_step_params:
                X[k + 1] = 0.0
            else:
                S = S + TX @ G.T + G @ TX.T
                X[k + 1] = TX + G
            Sig[k + 1] = 0.5 * (S + S.T)
            if not np.all(np.isfinite(Sig[k + 1])):
                raise ModelError(f"mode-aware covariance propagation overflows at step {k + 1} of {N}: the state "
                                 "error grows without bound in the planned modes; check the modes, W and Sigma0")
    if singular:
        log.info("mode-aware propagation: singular active block F_AA at steps %s (least-squares response)", singular)
    return ModeAwareSpread(Sigma_x=Sig, psi=np.sqrt(np.maximum(var, 0.0)), transitions=T_all, cross=X, modes=modes,
                           singular=tuple(singular), per_step_params=bool(per_step_params))


def effective_columns(system: SDLCS, modes: np.ndarray) -> np.ndarray:
    """E_{k,i}: the state change at x_{k+1} per unit change of λ_{k+1,i}, the other active rows responding.

    With contact i's force moved by δλ_i at step k and the rest of the active set A_k ∖ {i}
    held at y = 0, the others answer ``δλ_A' = −F_A'A'⁻¹ F_A'i δλ_i``, so
    ``E_{k,i} = C_i − C_A' F_A'A'⁻¹ F_A'i``.  For an arm pushing a box with dead-zone
    friction this is the slope of the dead zone in the planned mode.

    Returns
    -------
    ndarray (N, nx, nc)
    """
    modes = np.asarray(modes) > 0.5
    N, nc = modes.shape
    out = np.empty((N, system.nx, nc))
    for k in range(N):
        for i in range(nc):
            rest = modes[k].copy()
            rest[i] = False
            idx = np.flatnonzero(rest)
            col = system.C[:, i].copy()
            if idx.size:
                col -= active_response(system, rest) @ system.F[idx, i]
            out[k, :, i] = col
    return out
