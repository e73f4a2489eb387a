"""Uncertainty propagation of an SDLCS: eq. (13) and the std ψ of the contact gaps, and the
mode-aware propagation through the active sets' affine dynamics (docs/modeaware.md)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sdlcs.errors import ModelError, TaskError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import PSI_MODELS

__all__ = ["propagate_covariance", "sigma_clambda", "contact_std", "ModeAwareSpread", "propagate_mode_aware",
           "active_response", "active_sets", "effective_columns", "isolated_contacts", "one_sided_moments",
           "replay_gaps", "CLOSURES", "SINGULAR_COND", "ACTIVE_TOL"]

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
    model : {"state", "param", "full", "none"}
        "state": ``(D Σ_{x,k} D')_ii``; "param": ``Σ_j σ(F_ij)² λ_wc,j² + σ(h_i)² + V_ii``;
        "full": both (BENCHMARKS.md, a choice of reading); "none": 0 (complementarity at the
        mean).

    Returns
    -------
    ndarray, shape (N, nc)
    """
    if model not in PSI_MODELS:
        raise TaskError(f"psi_model must be one of {PSI_MODELS}, got {model!r}")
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
    closure : str
        "linear" (every contact holds its mode), or the replay whose one-sided response of the
        isolated contacts was moment-matched ("eps-consistent" or "exact", eq. MA-7 of
        docs/modeaware.md).
    mean : ndarray (N + 1, nx)
        The mean state error E[δx_k] (zero for the linear closure): a contact that catches the
        samples pushing into it shifts the mean away from it.
    engaged : ndarray (N, nc)
        Pr(contact i carries force at step k) under the closure (NaN for the contacts kept
        linear; 0/1 for the linear closure's open/active pairs).
    """

    Sigma_x: np.ndarray
    psi: np.ndarray
    transitions: np.ndarray
    cross: np.ndarray
    modes: np.ndarray
    singular: tuple[int, ...] = ()
    per_step_params: bool = False
    closure: str = "linear"
    mean: np.ndarray | None = None
    engaged: np.ndarray | None = None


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


#: The closures of :func:`propagate_mode_aware`: "linear" holds every contact in its planned mode;
#: the others moment-match the one-sided response of the isolated contacts as the named replay
#: sees it (docs/modeaware.md, eq. MA-7).
CLOSURES = ("linear", "eps-consistent", "exact")


def isolated_contacts(system: SDLCS) -> np.ndarray:
    """Contacts whose row of F is isolated: F_ij = 0 for j ≠ i and F_ii > 0.

    For these the exact force is ``max(0, −q_i/F_ii)`` with q_i the gap at zero force of that
    contact, whatever the other contacts do: a scalar piecewise-linear response.

    Returns
    -------
    ndarray of bool, shape (nc,)
    """
    F = system.F
    off = F - np.diag(np.diag(F))
    return (np.abs(off).max(axis=1) == 0.0) & (np.diag(F) > 0.0)


def replay_gaps(system: SDLCS, modes: np.ndarray, lam: np.ndarray, y: np.ndarray, replay: str) -> np.ndarray:
    """g_{k,i}: the mean gap of each contact at zero force of its own, as the replay sees it.

    The exact force of an isolated contact at the plan's state is ``max(0, −g/F_ii)`` with
    ``g = ȳ − F_ii λ̄`` (exact replay).  The ε-consistent replay subtracts the plan's gap in
    contact mode (:class:`sdlcs.evaluation.montecarlo.RolloutModel`), so there
    ``g = −F_ii λ̄`` for the contact-mode pairs and ``ȳ − F_ii λ̄`` for the others.

    Returns
    -------
    ndarray (N, nc)
    """
    if replay not in ("exact", "eps-consistent"):
        raise TaskError(f"replay must be 'exact' or 'eps-consistent', got {replay!r}")
    lam, y = np.asarray(lam, float), np.asarray(y, float)
    g = y - lam * np.diag(system.F)[None, :]
    if replay == "eps-consistent":
        g = np.where(np.asarray(modes) > 0.5, g - y, g)
    return g


def one_sided_moments(m: np.ndarray, s: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moments of r = max(0, −w)/f for w ~ N(m, s²): the force of a one-sided contact (eq. MA-7).

    With a = m/s, p = Φ(−a) = Pr(w < 0):

    .. math::

        E[r] = (s\\,φ(a) − m\\,Φ(−a)) / f,\\qquad
        E[r^2] = ((m^2 + s^2)\\,Φ(−a) − m\\,s\\,φ(a)) / f^2,

    and by Stein's lemma ``Cov(ζ, r) = −(p/f) Cov(ζ, w)`` for every ζ jointly Gaussian with w.
    A degenerate w (s = 0) gives r = max(0, −m)/f and p = 1 where m < 0.

    Returns
    -------
    mean, var, p : ndarray
    """
    from scipy.stats import norm

    m, s, f = (np.asarray(v, float) for v in (m, s, f))
    pos = s > 0
    a = np.where(pos, m / np.where(pos, s, 1.0), 0.0)
    cdf, pdf = norm.cdf(-a), norm.pdf(a)
    mean = np.where(pos, s * pdf - m * cdf, np.maximum(-m, 0.0)) / f
    m2 = np.where(pos, (m * m + s * s) * cdf - m * s * pdf, np.maximum(-m, 0.0) ** 2) / (f * f)
    # s = 0: the response is deterministic; at the kink (m = 0) either slope is a subgradient, take ½
    kink = np.abs(m) <= 1e-14 * np.maximum(1.0, np.abs(f))
    p = np.where(pos, cdf, np.where(kink, 0.5, (m < 0).astype(float)))
    return mean, np.maximum(m2 - mean * mean, 0.0), p


def propagate_mode_aware(system: SDLCS, Sigma0: np.ndarray, modes: np.ndarray, lam: np.ndarray, *,
                         psi_model: str = "full", per_step_params: bool = False, closure: str = "linear",
                         y: np.ndarray | None = None) -> ModeAwareSpread:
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

    With a one-sided ``closure`` every isolated contact (:func:`isolated_contacts`) keeps its
    piecewise-linear response instead of its planned mode: its force is
    ``r = max(0, −(g + δq))/F_ii`` with g the replay's mean gap at zero force
    (:func:`replay_gaps`) and δq the gap error, while the coupled contacts hold their modes.
    The mean and covariance of that response to a Gaussian error are exact
    (:func:`one_sided_moments`, eq. MA-7); the state is then taken as Gaussian again with
    those two moments (a Gaussian closure), so the mean error ``mean`` may become non-zero.
    A contact touched without force (contact mode, λ̄ = 0) catches the samples that push into
    it; an active one with a small force lets go of the samples that pull away.

    Parameters
    ----------
    system : SDLCS
    Sigma0 : ndarray (nx, nx)
    modes : array_like (N, nc)
        1 / True = contact (z of eq. 14); a contact-mode pair with λ̄ = 0 is not active
        (:func:`active_sets`).
    lam : array_like (N, nc)
        The planned forces λ̄_1..λ̄_N.
    psi_model : {"state", "param", "full", "none"}
        Which sources enter ψ ("none": ψ = 0): the state error (D δx, including the part the
        parameters drove into the state), the direct parameter and contact-noise part at λ̄, or both
        with their correlation.
    per_step_params : bool
        Take C, F, h as drawn afresh at every step (then they act like noise).
    closure : {"linear", "eps-consistent", "exact"}
        "linear": every contact holds its planned mode.  Otherwise the one-sided closure of
        the isolated contacts, with the mean gaps of that replay.
    y : array_like (N, nc), optional
        The planned gaps ȳ_1..ȳ_N (needed by a one-sided closure).

    Returns
    -------
    ModeAwareSpread
    """
    if psi_model not in PSI_MODELS:
        raise TaskError(f"psi_model must be one of {PSI_MODELS}, got {psi_model!r}")
    if closure not in CLOSURES:
        raise TaskError(f"closure must be one of {CLOSURES}, got {closure!r}")
    lam = np.asarray(lam, dtype=float)
    raw_modes = np.asarray(modes)
    modes = active_sets(modes, lam)
    N, nc = modes.shape
    if lam.shape != (N, nc) or nc != system.nc:
        raise TaskError(f"mode-aware propagation: modes {modes.shape} and lam {lam.shape} must both be "
                        f"(N, nc) = (N, {system.nc})")
    one = np.zeros(nc, bool)
    gaps = np.zeros((N, nc))
    if closure != "linear":
        if y is None or np.shape(y) != (N, nc):
            raise TaskError(f'closure="{closure}" needs the planned gaps y of shape (N, nc) = ({N}, {nc})')
        one = isolated_contacts(system)
        gaps = replay_gaps(system, raw_modes, lam, np.asarray(y, float), closure)
    nx = system.nx
    A, C, D, F, W, V = system.A, system.C, system.D, system.F, system.W, system.V
    Fd = np.diag(F)
    dC, dF, dh = _draw_matrices(system)
    nd = dC.shape[0]
    nz = nx + nd + nc                      # ζ = (δx, ξ, v)
    sx, sxi, sv = slice(0, nx), slice(nx, nx + nd), slice(nx + nd, nz)
    Sig = np.empty((N + 1, nx, nx))
    X = np.zeros((N + 1, nx, nd))
    mu = np.zeros((N + 1, nx))
    T_all = np.empty((N, nx, nx))
    var = np.zeros((N, nc))
    engaged = np.where(modes, 1.0, 0.0)
    engaged[:, one] = np.nan
    Sig[0] = Sigma0
    singular: list[int] = []
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N):
            held = modes[k] & ~one                  # the contacts that hold their mode linearly
            idx = np.flatnonzero(held)
            if idx.size and np.linalg.cond(F[np.ix_(idx, idx)]) > SINGULAR_COND:
                singular.append(k)
            K = active_response(system, held)
            T = A - K @ D[idx] if idx.size else A.copy()
            # parameter part of the gaps at the planned forces, one column per draw: (nc, nd)
            gy = (dF @ lam[k]).T + dh.T
            G = (dC @ lam[k]).T - K @ gy[idx]
            # ψ of the gaps y_{k+1} = D x_k + ... at the planned forces
            st = np.einsum("ij,jl,il->i", D, Sig[k], D)
            pa = (gy ** 2).sum(axis=1) + np.diag(V)
            cr = 2.0 * np.einsum("ij,jd,id->i", D, X[k], gy)
            var[k] = {"state": st, "param": pa, "full": st + pa + cr, "none": 0.0 * st}[psi_model]
            # the joint Gaussian ζ = (δx_k, ξ, v_k) and the linear map of the held modes
            Sz = np.zeros((nz, nz))
            Sz[sx, sx] = Sig[k]
            Sz[sxi, sxi] = np.eye(nd)
            Sz[sv, sv] = V
            if not per_step_params:
                Sz[sx, sxi] = X[k]
                Sz[sxi, sx] = X[k].T
            Lm = np.zeros((nx, nz))
            Lm[:, sx] = T
            Lm[:, sxi] = G
            Lm[:, nx + nd + idx] = -K
            LS = Lm @ Sz
            S = LS @ Lm.T + W
            Xn = LS[:, sxi].copy()
            mn = T @ mu[k]
            ii = np.flatnonzero(one)
            if ii.size:
                # the one-sided contacts: r_i = max(0, −w_i)/F_ii, w_i = g_i + c_i ζ (eq. MA-7)
                Cw = np.zeros((ii.size, nz))
                Cw[:, sx] = D[ii]
                Cw[:, sxi] = gy[ii]
                Cw[np.arange(ii.size), nx + nd + ii] = 1.0
                E = C[:, ii] - (K @ F[np.ix_(idx, ii)] if idx.size else 0.0)      # effective columns
                Sw = Cw @ Sz                                                   # Cov(w, ζ)
                mw = gaps[k, ii] + D[ii] @ mu[k]
                sw = np.sqrt(np.maximum(np.einsum("iz,iz->i", Sw, Cw), 0.0))
                er, vr, pr = one_sided_moments(mw, sw, Fd[ii])
                engaged[k, ii] = pr
                czr = -(pr / Fd[ii])[:, None] * Sw                             # Cov(r, ζ)
                cross = Lm @ czr.T @ E.T                                       # Cov(Lζ, Σ_i E_i r_i)
                Crr = (pr / Fd[ii])[:, None] * (pr / Fd[ii])[None, :] * (Sw @ Cw.T)
                np.fill_diagonal(Crr, vr)                                      # Cov(r_i, r_j), linearized off the diagonal
                S = S + cross + cross.T + E @ Crr @ E.T
                Xn = Xn + E @ czr[:, sxi]
                mn = mn + E @ (er - lam[k, ii])
            T_all[k] = T if not ii.size else T - E @ (engaged[k, ii, None] * D[ii] / Fd[ii, None])
            mu[k + 1] = mn
            X[k + 1] = 0.0 if per_step_params else Xn
            Sig[k + 1] = 0.5 * (S + S.T)
            if not np.all(np.isfinite(Sig[k + 1])):
                raise ModelError(f"mode-aware covariance propagation overflows at step {k + 1} of {N}: the state "
                                 "error grows without bound in the planned modes; check the modes, W and Sigma0")
    if singular:
        log.info("mode-aware propagation: singular active block F_AA at steps %s (least-squares response)", singular)
    return ModeAwareSpread(Sigma_x=Sig, psi=np.sqrt(np.maximum(var, 0.0)), transitions=T_all, cross=X, modes=modes,
                           singular=tuple(singular), per_step_params=bool(per_step_params), closure=closure,
                           mean=mu, engaged=engaged)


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
