r"""One step of the SDLCS with the exact LCP, for a batch of samples.

The SDLCS of eq. (3) of the paper,

.. math::

    x_{k+1} = A x_k + B u_k + C \lambda_{k+1} + g + w_k, \qquad
    0 \le \lambda_{k+1} \perp D x_k + E u_k + F \lambda_{k+1} + h + v_k \ge 0 ,

is stepped by :func:`lcs_step`: the contact forces solve the LCP exactly (ε = 0) with the
certified solver :func:`~sdlcs.evaluation.lcp.solve_lcp_batch`, then the state moves.  It is
the one step function of the package: the Monte Carlo general path
(:func:`sdlcs.evaluation.montecarlo.rollout_block` with ``engine="reference"``), the closed
loop and the nominal ERM rollout are meant to step with it, so that all of them treat
unsolved LCPs and diverging samples the same way.

Arithmetic order: every matrix-vector product is :func:`matvec_lr`, a left-to-right sum
over the columns, and the terms are added in the order ``q = ((D x + E u) + h) - shift
(+ v)`` and ``x' = (((A x + B u) + C λ) + g) (+ w)``, the order of the fused rollout kernel
(:mod:`sdlcs.evaluation.kernels`); given the same numbers the two agree bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sdlcs.errors import ShapeError
from sdlcs.evaluation.lcp import LCPBatchResult, LCPStatus, solve_lcp_batch
from sdlcs.model.system import SDLCS

__all__ = ["StepResult", "lcs_step", "matvec_lr"]


def matvec_lr(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``X @ M.T``, summed left to right over the columns of M.

    ``out[s, i] = ((0 + X[s, 0] M[i, 0]) + X[s, 1] M[i, 1]) + ...``: the order of the fused
    rollout kernel, independent of the BLAS (``@`` may sum in another order, or in blocks).

    Parameters
    ----------
    M : ndarray, shape (r, m)
    X : ndarray, shape (S, m)

    Returns
    -------
    ndarray, shape (S, r)
    """
    out = np.zeros((X.shape[0], M.shape[0]))
    for j in range(M.shape[1]):
        out = out + X[:, j, None] * M[None, :, j]
    return out


@dataclass(frozen=True, eq=False)
class StepResult:
    """The result of :func:`lcs_step` for S samples.

    Attributes
    ----------
    x : ndarray, shape (S, nx)
        The next state ``x_{k+1}``; NaN for a dead sample.
    lam : ndarray, shape (S, nc)
        The contact forces ``λ_{k+1}``; 0 where the LCP was not solved (``ok`` False).
    ok : ndarray of bool, shape (S,)
        The LCP was solved (certified) for a finite q of a live sample.
    basis : ndarray of int64, shape (S,)
        The basis of each solution, -1 where not ``ok``: the ``warm`` of the next step.
    dead : ndarray of bool, shape (S,)
        The sample is dead after this step (it was, or its q or next state is not finite);
        pass it as ``dead`` to the next step.
    lcp : LCPBatchResult
        The solver's result, for per-step statistics (``n_solutions``, ``ambiguous_Clam``,
        ``lam_min``, ``w_min``, ``comp_max``, ...).  Only the entries where ``ok`` is True
        mean anything: a sample kept out of the solver was given ``q = 0``.
    """

    x: np.ndarray
    lam: np.ndarray
    ok: np.ndarray
    basis: np.ndarray
    dead: np.ndarray
    lcp: LCPBatchResult

    @property
    def unsolved(self) -> np.ndarray:
        """``~ok | dead``: the samples to count as unsolved at this step."""
        return ~self.ok | self.dead


def _per_sample(name: str, value: Any, S: int, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as float, either of ``shape`` (shared by all samples) or ``(S, *shape)``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape and arr.shape != (S, *shape):
        raise ShapeError(f"lcs_step: {name} must have shape {shape} (one for all samples) or {(S, *shape)} "
                         f"(one per sample), got {arr.shape}")
    return arr


def lcs_step(system: SDLCS, x: Any, u: Any, *, h: Any = None, F: Any = None, C: Any = None, shift: Any = None,
             v: Any = None, w: Any = None, warm: Any = None, prefer: Any = None, dead: Any = None,
             lam_max: Any = None) -> StepResult:
    r"""Advance S samples by one step of the SDLCS, eq. (3), with the exact LCP.

    For every sample s, with the system's matrices unless per-sample ones are given,

    .. math::

        q_s = ((D x_s + E u_s) + h_s) - \text{shift}_s + v_s, \qquad
        0 \le \lambda_s \perp F_s \lambda_s + q_s \ge 0, \qquad
        x_s' = (((A x_s + B u_s) + C_s \lambda_s) + g) + w_s ,

    with :func:`matvec_lr` products (the fused rollout kernel's order, see the module
    docstring).  The LCP is solved by :func:`~sdlcs.evaluation.lcp.solve_lcp_batch`
    (``method="auto"``, ``tol=1e-9``), whose documented rule chooses among several
    solutions (``prefer`` first).  A sample whose q is not finite, or that is ``dead``
    already, is kept out of the solver (its q is replaced by 0) and is not ``ok``; where
    the LCP is not solved, ``λ = 0``.  A sample whose q or next state is not finite becomes
    dead: its state is NaN from then on (feed ``dead`` back), so a diverging rollout is
    counted as unsolved instead of raising.  Floating-point overflow in a diverging sample
    raises no warning.

    Parameters
    ----------
    system : SDLCS
        A, B, C, g, D, E, F, h (the nominal ones unless overridden below).
    x : array_like, shape (S, nx)
        The states ``x_k``.  One sample: ``x[None]``.
    u : array_like, shape (nu,) or (S, nu)
        The input, one for all samples or one per sample.
    h : array_like, shape (nc,) or (S, nc), optional
        The contact offset (sampled h); default ``system.h``.
    F : array_like, shape (nc, nc) or (S, nc, nc), optional
        The LCP matrix (sampled F); default ``system.F``.
    C : array_like, shape (nx, nc) or (S, nx, nc), optional
        The force map (sampled C); default ``system.C``.  A shared C (``system.C`` or one
        given as (nx, nc)) is also passed to the solver for its ``ambiguous_Clam`` test;
        per-sample C is not.
    shift : array_like, shape (nc,) or (S, nc), optional
        Subtracted from q (the ε-consistent replay's slack); default none.
    v : array_like, shape (nc,) or (S, nc), optional
        Contact noise added to q (``L_v`` times standard normals: compute it with
        :func:`matvec_lr` for the kernel's bits); default none.
    w : array_like, shape (nx,) or (S, nx), optional
        State noise added to the next state; default none.
    warm : array_like of int, shape (S,), optional
        Basis per sample tried first (the previous step's ``basis``); -1 = none.
    prefer : array_like of bool, shape (nc,) or (S, nc), optional
        Expected active set, which breaks non-uniqueness in its favour.
    dead : array_like of bool, shape (S,), optional
        Samples that diverged at an earlier step (the previous ``dead``).
    lam_max : float or array_like, shape (nc,), optional
        Upper bound on λ: the solution is clipped to ``[0, lam_max]`` before the state
        update (the ERM rollout's ``λ_u``); default no bound.

    Returns
    -------
    StepResult
        Next state, forces, ``ok``, new basis, ``dead`` and the solver's result.

    Raises
    ------
    ShapeError
        An argument of the wrong shape (names it and the shapes it may have).

    Notes
    -----
    For a sample that is not dead the result does not depend on the other samples (the
    LCP solver's result for a sample depends only on its own data), so stepping S samples
    at once or one at a time gives the same numbers.
    """
    s = system
    nx, nu, nc = s.nx, s.nu, s.nc
    xa = np.asarray(x, dtype=np.float64)
    if xa.ndim != 2 or xa.shape[1] != nx:
        raise ShapeError(f"lcs_step: x must have shape (S, {nx}) (one state per sample), got {xa.shape}")
    S = xa.shape[0]
    ua = _per_sample("u", u, S, (nu,))
    u2 = ua[None] if ua.ndim == 1 else ua
    ha = s.h if h is None else _per_sample("h", h, S, (nc,))
    Fa = s.F if F is None else _per_sample("F", F, S, (nc, nc))
    Ca = s.C if C is None else _per_sample("C", C, S, (nx, nc))
    sh = None if shift is None else _per_sample("shift", shift, S, (nc,))
    va = None if v is None else _per_sample("v", v, S, (nc,))
    wa = None if w is None else _per_sample("w", w, S, (nx,))
    if dead is None:
        was_dead = np.zeros(S, dtype=bool)
    else:
        was_dead = np.asarray(dead, dtype=bool)
        if was_dead.shape != (S,):
            raise ShapeError(f"lcs_step: dead must have shape ({S},), got {was_dead.shape}")
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging sample is dead, not an error
        q = (matvec_lr(s.D, xa) + matvec_lr(s.E, u2)) + ha
        if sh is not None:
            q = q - sh
        if va is not None:
            q = q + va
        fin = np.isfinite(q).all(axis=1) & ~was_dead
        if not fin.all():  # kept out of the solver: unsolved, not rolled on
            q = np.where(fin[:, None], q, 0.0)
        res = solve_lcp_batch(Fa, q, warm=warm, prefer=prefer, C=Ca if Ca.ndim == 2 else None)
        ok = (res.status == LCPStatus.SOLVED) & fin
        lam = np.where(ok[:, None], res.lam, 0.0)
        if lam_max is not None:
            lam = np.clip(lam, 0.0, lam_max)
        basis = np.where(ok, res.basis, -1)
        if Ca.ndim == 2:
            Clam = matvec_lr(Ca, lam)
        else:
            Clam = np.zeros((S, nx))
            for j in range(nc):
                Clam = Clam + Ca[:, :, j] * lam[:, j, None]
        xn = ((matvec_lr(s.A, xa) + matvec_lr(s.B, u2)) + Clam) + s.g
        if wa is not None:
            xn = xn + wa
        now_dead = ~fin | ~np.isfinite(xn).all(axis=1)
    xn[now_dead] = np.nan
    return StepResult(x=xn, lam=lam, ok=ok, basis=basis, dead=now_dead, lcp=res)
