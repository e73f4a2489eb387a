"""Pieces shared by every method: the uncertainty margins, the variable layout, the sparse
dynamics and contact blocks, the Lemma IV.1 precheck, and the check of a compiler's options.

A method's compiler calls :func:`prepare` once, then assembles its own constraints from the
blocks returned by :func:`linear_blocks`.  Nothing here depends on a solver.  The
strengthening of the MIQPCC (valid bounds, mode fixing, hull cuts, the objective cutoff) is
:mod:`sdlcs.formulations.strengthen`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import InfeasibleTaskError, TaskError
from sdlcs.solvers.miqp import Block
from sdlcs.model.propagation import (CLOSURES, ModeAwareSpread, contact_std, isolated_contacts,
                                     propagate_covariance, propagate_mode_aware)
from sdlcs.model.risk import complementarity_margins, lemma_iv1, state_margin
from sdlcs.model.system import SDLCS
from sdlcs.model.task import StateInequalities, Task

__all__ = ["Margins", "prepare", "mode_aware_spread", "layout", "linear_blocks", "check_options", "interval_gap_bounds", "precheck",
           "snap_outward"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Margins:
    """Everything about uncertainty a compiler needs, computed before any solve.

    Attributes
    ----------
    stochastic : bool
        False for the deterministic twin (Σ = 0, ψ = 0, all margins 0).
    Sigma_x : ndarray (N + 1, nx, nx)
        State covariances, eq. (13b).
    psi : ndarray (N, nc)
        Std of y_{k+1,i}.
    theta : float
        Risk of one complementarity pair.
    zeta, eta : float
        Φ⁻¹(1 − θ/2) and Φ⁻¹(1 − θ), eq. (14h)-(14i).
    ineq : StateInequalities
        The one-sided state inequalities.
    alpha : ndarray (L,)
        Φ⁻¹(1 − r_l), eq. (14e).
    kappa : ndarray (L,)
        sqrt(a_l' Σ_{x,k_l} a_l).
    tightening : ndarray (L,)
        α κ, subtracted from b_l.
    u_min, u_max, lambda_u, lambda_wc : ndarray
        Bounds sized to the system.
    propagation : {"paper", "mode-aware"}
        How Σ and ψ were computed: eq. (13) at λ_wc, or through a given mode sequence
        (:func:`~sdlcs.model.propagation.propagate_mode_aware`, docs/modeaware.md).
    spread : ModeAwareSpread or None
        The mode-aware propagation (its transitions, modes), when ``propagation`` is "mode-aware".
    shift : ndarray (L,) or None
        The mean error a_l' E[δx_{k_l}] that the one-sided closure of touching contacts
        predicts (eq. MA-8 of docs/modeaware.md), already part of ``tightening``
        (``tightening = α κ + shift``); None where the mean error is zero (eq. 13, the linear
        closure).
    """

    stochastic: bool
    Sigma_x: np.ndarray
    psi: np.ndarray
    theta: float
    zeta: float
    eta: float
    ineq: StateInequalities
    alpha: np.ndarray
    kappa: np.ndarray
    tightening: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    lambda_u: np.ndarray
    lambda_wc: np.ndarray
    eps: float
    propagation: str = "paper"
    spread: ModeAwareSpread | None = None
    shift: np.ndarray | None = None

    @property
    def b_tight(self) -> np.ndarray:
        """Tightened right-hand sides ``b_l − α_l κ_l`` of eq. (14e)."""
        return self.ineq.b - self.tightening

    @property
    def contact_lo(self) -> np.ndarray:
        """Lower bound of ȳ in contact mode, ζψ (eq. 14h with z = 1)."""
        return self.zeta * self.psi

    @property
    def contact_hi(self) -> np.ndarray:
        """Upper bound of ȳ in contact mode, ε − ζψ (eq. 14i with z = 1)."""
        return self.eps - self.zeta * self.psi

    @property
    def free_lo(self) -> np.ndarray:
        """Lower bound of ȳ in no-contact mode, ε + ηψ (eq. 14h with z = 0)."""
        return self.eps + self.eta * self.psi


def mode_aware_spread(system: SDLCS, task: Task, reference: Any, closure: str = "linear",
                      ) -> tuple[ModeAwareSpread, ModeAwareSpread | None]:
    """The mode-aware spread of ``task`` for the modes and forces of ``reference``.

    ``reference`` is a plan (anything with ``z``, ``lam`` and ``y`` of shape (N, nc)), a pair
    ``(z, lam)`` or a triple ``(z, lam, y)``; its modes and forces are those of the mode
    sequence the margins are computed for, its gaps those of the one-sided closure
    (docs/modeaware.md).  A reference without gaps gets the linear closure.

    Parameters
    ----------
    closure : {"linear", "eps-consistent", "exact"}
        The closure of the margins' spread (:func:`~sdlcs.model.propagation.propagate_mode_aware`).

    Returns
    -------
    spread : ModeAwareSpread
        Of ``closure``: Σ_x, ψ and the mean error the margins are sized with.
    other : ModeAwareSpread or None
        For a one-sided closure, the same propagation under the other replay: a mean error
        that relieves a row is taken only as far as both replays agree (:func:`prepare`).

    Raises
    ------
    TaskError
        No reference, or one of the wrong shape.
    """
    if reference is None:
        raise TaskError('propagation="mode-aware" needs reference=: a plan (its modes z and forces lam) or a pair '
                        "(z, lam) of shape (N, nc)")
    y = None
    if hasattr(reference, "z") and hasattr(reference, "lam"):
        z, lam, y = reference.z, reference.lam, getattr(reference, "y", None)
    else:
        try:
            z, lam, *rest = reference
        except (TypeError, ValueError):
            raise TaskError("reference must be a plan, a pair (z, lam) or a triple (z, lam, y) of arrays of shape "
                            "(N, nc)") from None
        if len(rest) > 1:
            raise TaskError("reference must be a plan, a pair (z, lam) or a triple (z, lam, y) of arrays of shape "
                            "(N, nc)")
        y = rest[0] if rest else None
    z, lam = np.asarray(z, float), np.asarray(lam, float)
    if z.shape != (task.N, system.nc) or lam.shape != (task.N, system.nc):
        raise TaskError(f"reference modes {z.shape} and forces {lam.shape} must both be (N, nc) = "
                        f"({task.N}, {system.nc})")
    if closure not in CLOSURES:
        raise TaskError(f"closure must be one of {CLOSURES}, got {closure!r}")
    if y is None or np.shape(y) != z.shape:
        if closure != "linear":
            log.info("mode-aware margins: the reference has no gaps y, so the linear closure is used")
        closure = "linear"
    kw = {"psi_model": task.psi_model, "y": None if y is None else np.asarray(y, float)}
    spread = propagate_mode_aware(system, task.Sigma0, z, lam, closure=closure, **kw)
    other = None
    if closure != "linear":
        other = propagate_mode_aware(system, task.Sigma0, z, lam,
                                     closure="exact" if closure == "eps-consistent" else "eps-consistent", **kw)
    return spread, other


def prepare(system: SDLCS, task: Task, *, stochastic: bool = True, spread: ModeAwareSpread | None = None,
            other: ModeAwareSpread | None = None) -> Margins:
    """Validate ``task`` against ``system`` and compute all margins of eq. (14).

    Parameters
    ----------
    system, task
    stochastic : bool
        False gives the deterministic problem (2): Σ = 0 and ψ = 0.
    spread : ModeAwareSpread, optional
        Take Σ_x and ψ from this mode-aware propagation instead of eq. (13) at λ_wc
        (:func:`mode_aware_spread`); the margins α κ, ζψ, ηψ are then formed as usual.  A
        one-sided closure also predicts a mean error; each state row is shifted by it,
        ``tightening = α κ + a' E[δx_k]`` (eq. MA-8).
    other : ModeAwareSpread, optional
        The same propagation under the other replay: a mean error that *relieves* a row
        (a' E[δx] < 0) is taken only as far as both replays agree, a tightening one as it is.
    """
    task.check_against(system)
    u_min, u_max, lam_u, lam_wc = task.bounds(system)
    ineq = task.inequalities()
    N, nc = task.N, system.nc
    theta = task.theta(system)
    if stochastic and spread is not None:
        Sigma, psi = spread.Sigma_x, spread.psi
        if spread.closure != "linear":
            # the one-sided closure models the isolated contacts on both sides of their switch, so the
            # spread does not rest on their modes: their rows (14h)-(14i) hold for the mean (eq. MA-9)
            psi = np.where(isolated_contacts(system)[None, :], 0.0, psi)
    elif stochastic:
        Sigma = propagate_covariance(system, task.Sigma0, N, lam_wc)
        psi = contact_std(system, Sigma, lam_wc, task.psi_model)
    if stochastic:
        zeta, eta = (float(v) for v in complementarity_margins(theta))
        alpha = state_margin(ineq.share * task.delta) if len(ineq) else np.zeros(0)
        kappa = np.sqrt(np.maximum(np.einsum("lj,ljm,lm->l", ineq.a, Sigma[ineq.k], ineq.a), 0.0)) if len(ineq) else np.zeros(0)
    else:
        Sigma = np.zeros((N + 1, system.nx, system.nx))
        psi = np.zeros((N, nc))
        zeta = eta = 0.0
        alpha = np.zeros(len(ineq))
        kappa = np.zeros(len(ineq))
    shift = None
    if stochastic and spread is not None and spread.mean is not None and np.any(spread.mean) and len(ineq):
        shift = np.einsum("lj,lj->l", ineq.a, spread.mean[ineq.k])
        if other is not None and other.mean is not None:
            alt = np.einsum("lj,lj->l", ineq.a, other.mean[ineq.k])
            shift = np.where(shift < 0.0, np.minimum(0.0, np.maximum(shift, alt)), shift)
    tightening = alpha * kappa if shift is None else alpha * kappa + shift
    m = Margins(stochastic=stochastic, Sigma_x=Sigma, psi=psi, theta=theta, zeta=zeta, eta=eta, ineq=ineq,
                alpha=alpha, kappa=kappa, tightening=tightening, u_min=u_min, u_max=u_max,
                lambda_u=lam_u, lambda_wc=lam_wc, eps=task.eps,
                propagation="mode-aware" if (stochastic and spread is not None) else "paper",
                spread=spread if stochastic else None, shift=shift)
    return m


def layout(system: SDLCS, N: int) -> dict[str, Block]:
    """The variable layout shared by the compilers: x̄_0..x̄_N, u_0..u_{N-1}, λ_1..λ_N, z."""
    nx, nu, nc = system.nx, system.nu, system.nc
    sizes = [("x", (N + 1, nx)), ("u", (N, nu)), ("lam", (N, nc)), ("z", (N, nc))]
    out, off = {}, 0
    for name, shape in sizes:
        out[name] = Block(off, shape)
        off += int(np.prod(shape))
    return out


def linear_blocks(system: SDLCS, N: int, lay: dict[str, Block]) -> dict[str, Any]:
    """Sparse rows over the full variable vector for the dynamics and the contact gaps.

    Returns
    -------
    dict with
        ``dyn``: (N nx, n) matrix with ``dyn @ v = g`` ⇔ eq. (14b) for k = 0..N-1;
        ``dyn_rhs``: tiled g;
        ``Y``: (N nc, n) matrix with ``ȳ_{k+1} = (Y @ v)[k] + h``, eq. (1b);
        ``h``: tiled h;
        ``Z``: (N nc, n) selector of z; ``L``: selector of λ;
        ``X``: function(k_array, rows (L, nx)) -> (L, n) matrix of a_l' x̄_{k_l}.
    """
    nx, nu, nc = system.nx, system.nu, system.nc
    n = sum(b.size for b in lay.values())
    ox, ou, ol = lay["x"].offset, lay["u"].offset, lay["lam"].offset
    # dense fill then one conversion: far cheaper than sparse kron/hstack at these sizes
    dyn_d = np.zeros((N * nx, n))
    Y_d = np.zeros((N * nc, n))
    for k in range(N):
        r, q = slice(k * nx, (k + 1) * nx), slice(k * nc, (k + 1) * nc)
        dyn_d[r, ox + (k + 1) * nx:ox + (k + 2) * nx] = np.eye(nx)
        dyn_d[r, ox + k * nx:ox + (k + 1) * nx] -= system.A
        dyn_d[r, ou + k * nu:ou + (k + 1) * nu] = -system.B
        dyn_d[r, ol + k * nc:ol + (k + 1) * nc] = -system.C
        Y_d[q, ox + k * nx:ox + (k + 1) * nx] = system.D
        Y_d[q, ou + k * nu:ou + (k + 1) * nu] = system.E
        Y_d[q, ol + k * nc:ol + (k + 1) * nc] = system.F
    dyn = sp.csr_matrix(dyn_d)
    Y = sp.csr_matrix(Y_d)
    ar = np.arange(N * nc)
    Z = sp.csr_matrix((np.ones(N * nc), (ar, lay["z"].offset + ar)), shape=(N * nc, n))
    L = sp.csr_matrix((np.ones(N * nc), (ar, ol + ar)), shape=(N * nc, n))

    def X(k: np.ndarray, rows: np.ndarray) -> sp.csr_matrix:
        k = np.asarray(k, dtype=int)
        Lr = k.shape[0]
        cols = lay["x"].offset + (k[:, None] * nx + np.arange(nx)[None, :])
        r = np.repeat(np.arange(Lr), nx)
        return sp.csr_matrix((rows.ravel(), (r, cols.ravel())), shape=(Lr, n))

    return {"dyn": dyn.tocsr(), "dyn_rhs": np.tile(system.g, N), "Y": Y.tocsr(), "h": np.tile(system.h, N),
            "Z": Z, "L": L, "X": X, "n": n}


def snap_outward(x: np.ndarray, up: bool, bits: int = 36) -> np.ndarray:
    """Round ``x`` up (``up``) or down to a power-of-two grid of 2^-``bits`` to 2^(1-``bits``)
    relative to 1 + |x| (the grid is 2^(e - ``bits``) for 2^(e-1) <= 1 + |x| < 2^e).

    Bounds and right-hand sides that the compiler derives pass through BLAS and LAPACK, whose
    last bits differ between CPU kernels (OpenBLAS picks one per machine).  On the grid the
    same model comes out on every machine but where a value lies within a few ulps of a grid
    point (odds of about 2^-16 per value at 36 bits), and the bound only loosens (by at most
    2^-35 relative to 1 + |x|), so it stays valid.  Infinite and NaN entries are returned as they are.
    """
    x = np.asarray(x, float)
    fin = np.isfinite(x)
    _, e = np.frexp(1.0 + np.abs(np.where(fin, x, 0.0)))
    g = np.ldexp(1.0, e - bits)
    r = (np.ceil if up else np.floor)(np.where(fin, x, 0.0) / g) * g
    return np.where(fin, r, x)


def check_options(opts: dict[str, Any], allowed: set[str], method: str) -> None:
    """Raise a :class:`TaskError` naming the first option of ``opts`` not in ``allowed`` (with a suggestion)."""
    unknown = sorted(set(opts) - allowed)
    if unknown:
        import difflib

        close = difflib.get_close_matches(unknown[0], sorted(allowed), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else f"; known options: {', '.join(sorted(allowed))}"
        raise TaskError(f"{method}: unknown option {unknown[0]!r}{hint}")


def interval_gap_bounds(system: SDLCS, task: Task, m: Margins) -> tuple[np.ndarray, np.ndarray]:
    """Valid bounds on ȳ_{k+1,i} when λ_{k+1,i} = 0, by interval arithmetic.

    x̄_0 is fixed; x̄_k is bounded by propagating the input box and λ ∈ [0, λ_u] through
    the dynamics.  The bound on ȳ uses x̄_k, u_k and the other contacts' λ.

    Returns
    -------
    y_lo, y_hi : ndarray (N, nc)
        May be ±inf where the inputs are unbounded.
    """
    N, nc = task.N, system.nc
    A, B, C, D, E, F = system.A, system.B, system.C, system.D, system.E, system.F
    lam_lo, lam_hi = np.zeros(nc), m.lambda_u

    def prep(M_: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return np.maximum(M_, 0), np.minimum(M_, 0), M_ > 0, M_ < 0

    def imul(Mq: tuple[np.ndarray, ...], lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # interval product in which 0 · inf counts as 0
        Mp, Mn, pos, neg = Mq
        with np.errstate(invalid="ignore", over="ignore"):
            a = np.where(pos, Mp * lo[None, :], 0.0).sum(1) + np.where(neg, Mn * hi[None, :], 0.0).sum(1)
            b = np.where(pos, Mp * hi[None, :], 0.0).sum(1) + np.where(neg, Mn * lo[None, :], 0.0).sum(1)
        return np.nan_to_num(a, nan=-np.inf, posinf=np.inf, neginf=-np.inf), np.nan_to_num(b, nan=np.inf, posinf=np.inf, neginf=-np.inf)

    Aq, Bq, Cq, Dq, Eq = prep(A), prep(B), prep(C), prep(D), prep(E)
    x_lo = np.empty((N + 1, system.nx))
    x_hi = np.empty((N + 1, system.nx))
    x_lo[0] = x_hi[0] = task.x0
    u_lo, u_hi = m.u_min, m.u_max
    a2, b2 = imul(Bq, u_lo, u_hi)
    a3, b3 = imul(Cq, lam_lo, lam_hi)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N):
            a1, b1 = imul(Aq, x_lo[k], x_hi[k])
            x_lo[k + 1] = np.nan_to_num(a1 + a2 + a3 + system.g, nan=-np.inf, posinf=np.inf, neginf=-np.inf)
            x_hi[k + 1] = np.nan_to_num(b1 + b2 + b3 + system.g, nan=np.inf, posinf=np.inf, neginf=-np.inf)
    Fo = F.copy()
    np.fill_diagonal(Fo, 0.0)                    # λ_i = 0 in the no-contact mode
    ea, eb = imul(Eq, u_lo, u_hi)
    fa, fb = imul(prep(Fo), lam_lo, lam_hi)
    Dp, Dn, dpos, dneg = Dq
    with np.errstate(invalid="ignore", over="ignore"):
        # rows k of D x_k for all k at once
        da = (np.where(dpos[None], Dp[None] * x_lo[:N, None, :], 0.0).sum(2)
              + np.where(dneg[None], Dn[None] * x_hi[:N, None, :], 0.0).sum(2))
        db = (np.where(dpos[None], Dp[None] * x_hi[:N, None, :], 0.0).sum(2)
              + np.where(dneg[None], Dn[None] * x_lo[:N, None, :], 0.0).sum(2))
        da = np.nan_to_num(da, nan=-np.inf, posinf=np.inf, neginf=-np.inf)
        db = np.nan_to_num(db, nan=np.inf, posinf=np.inf, neginf=-np.inf)
        y_lo = da + ea[None] + fa[None] + system.h[None]
        y_hi = db + eb[None] + fb[None] + system.h[None]
    return y_lo, y_hi


def precheck(system: SDLCS, task: Task, m: Margins) -> dict[str, np.ndarray]:
    """Lemma IV.1 before any solver runs: can each pair (k, i) meet at least one mode?

    Raises
    ------
    InfeasibleTaskError
        If some (k, i) can meet neither mode; the message names k, i, ψ, ε and the smallest
        Δ that would make every pair feasible.

    Returns
    -------
    dict with boolean arrays (N, nc) ``contact_ok`` and ``free_ok``.
    """
    N, nc = task.N, system.nc
    _, y_hi = interval_gap_bounds(system, task, m)
    ymax = np.minimum(y_hi, task.M)
    th_c, th_f = lemma_iv1(task.eps, m.psi, ymax)
    theta = m.theta
    if m.stochastic:
        contact_ok = theta >= th_c
        free_ok = theta >= th_f
    else:
        contact_ok = np.ones((N, nc), bool)
        free_ok = ymax >= task.eps
    bad = ~(contact_ok | free_ok)
    share = theta / task.delta
    if bad.any():
        need = np.minimum(th_c, th_f) / share
        delta_min = float(need[bad].max())
        ks, is_ = np.nonzero(bad)
        details = [{"k": int(k), "i": int(i), "contact": system.contact_names[i], "psi": float(m.psi[k, i]),
                    "eps": task.eps, "delta_min": float(need[k, i])} for k, i in zip(ks, is_)]
        first = details[0]
        pairs = ", ".join(f"(k={d['k']}, i={d['i']} {d['contact']})" for d in details[:5])
        more = f" and {len(details) - 5} more" if len(details) > 5 else ""
        if delta_min <= 0.5:
            fix = f"use Δ >= {delta_min:.4g}"
        else:
            fix = (f"no Δ in (0, 0.5] is enough (it would take Δ >= {delta_min:.4g}); lower ψ (a smaller "
                   f"lambda_wc, another psi_model) or raise ε")
        msg = (f"precheck (Lemma IV.1): {len(details)} complementarity pair(s) can meet neither mode: {pairs}{more}. "
               f"At (k={first['k']}, i={first['i']}): ψ={first['psi']:.4g}, ε={task.eps:g}, Δ={task.delta:g} "
               f"(θ={theta:.3g}); contact needs ε >= 2ζψ and no contact needs ȳ >= ε+ηψ with ȳ <= "
               f"{ymax[first['k'], first['i']]:.4g}. The smallest Δ that gives every pair a mode is "
               f"{delta_min:.4g}: {fix}.")
        raise InfeasibleTaskError(msg, details=details, delta_min=delta_min)
    only = contact_ok ^ free_ok
    if only.any():
        log.info("precheck: %d of %d complementarity pairs can meet only one mode (%d contact only, %d no-contact only)",
                 int(only.sum()), N * nc, int((only & contact_ok).sum()), int((only & free_ok).sum()))
        for k, i in zip(*np.nonzero(only)):
            log.debug("precheck: (k=%d, i=%d) only %s mode feasible", k, i, "contact" if contact_ok[k, i] else "no-contact")
    return {"contact_ok": contact_ok, "free_ok": free_ok}
