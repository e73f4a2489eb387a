"""A MIQPCC whose planned forces are consistent with exact contact ("miqpcc-consistent").

The ε-relaxation of eq. (12) lets a plan in contact mode (z = 1) keep a gap
ȳ ∈ [ζψ, ε − ζψ] while it uses a force λ̄ > 0.  The exact LCP (ε = 0) does not produce
that force: for a contact i whose row of F is *isolated* (F_ij = 0 for j ≠ i, F_ii > 0),
the exact force at the plan's own state is

.. math::

    \\lambda^{exact}_i = \\max(0, \\bar\\lambda_i - \\bar y_i / F_{ii}),
    \\qquad\\text{so}\\qquad
    -\\bar y_i / F_{ii} \\le \\lambda^{exact}_i - \\bar\\lambda_i \\le 0 .

(if ``−q_i >= 0`` the exact force is ``λ̄ − ȳ/F_ii``; otherwise it is 0 and ``λ̄ <= ȳ/F_ii``).
The part ``ȳ/F_ii`` is the *phantom* force (BENCHMARKS.md, last section).  This compiler
wraps :func:`~.miqpcc.compile_miqpcc` and adds two families of rows to its MIQP:

1. **Consistency** (all contacts, or those in ``contacts``): in contact mode the gap may
   not exceed its chance-constrained minimum ζψ by more than a slack::

       ȳ_{k,i} <= ζψ_{k,i} z_{k,i} + s_{k,i} + M (1 − z_{k,i})        (big-M, inactive if z = 0)

   With ``slack="optimize"`` (the default) s_{k,i} is a new continuous variable (layout
   block "s") with ``0 <= s_{k,i} <= (ε − 2ζψ_{k,i}) z_{k,i}`` for the isolated contacts,
   and 0 for the others; with ``slack=δ`` it is the constant δ.  So ȳ ∈ [ζψ, ζψ + s] in
   contact, and the phantom force of an isolated contact is at most
   ``(ζψ_{k,i} + s_{k,i})/F_ii``.  Where ψ = 0 and the slack is 0 (the friction rows of
   the presets) the plan meets exact complementarity at its mean.
2. **Propagated tightening** (isolated contacts only): the force deviation is pushed
   through the dynamics (x_k depends on λ_{j+1} through A^{k−1−j} C) and every tightened
   state row of eq. (14e) gets the worst case of that deviation, *signed* (the exact force
   is never larger than the planned one)::

       a_l' x̄_{k_l} + Σ_{j<k_l} Σ_i c_{l,j,i} (ζψ_{j,i} z_{j,i} + s_{j,i}) <= b_l − α_l κ_l,
       c_{l,j,i} = max(0, −a_l' A^{k_l−1−j} C_{:,i}) / F_ii

   The term is linear in (z, s): it costs nothing where a contact is not used, and with an
   optimized slack the solver trades phantom force against the margin it costs.  The deficit
   min(λ̄, ȳ/F_ii) is also at most λ̄; with ``propagation="mode-aware"`` the pairs where the
   reference plan's force was the smaller bound (:func:`force_bounded`, e.g. a wall touched
   without force) are charged ``c_{l,j,i} F_ii λ_{j,i}`` instead.

Validity and limits
-------------------
- The bound on the force deviation is exact for an isolated row, at the plan's state.  Like
  the paper's covariance propagation (eq. 13, which propagates λ open loop), the
  propagation treats later forces as the planned ones: it does not model the contact's
  own stiffness feedback on state errors.  That feedback and the noise are what the
  certification loop (:mod:`sdlcs.control.certify`) measures.
- A contact whose row of F has off-diagonal entries (the friction rows of the box and the
  dual manipulators) or F_ii <= 0 (γ) has no scalar bound; it gets the consistency row only.
  An info-level note is logged when an isolated contact's force also enters other
  contacts' rows (column coupling; the dual's arm forces enter its friction rows).  For
  the dual manipulators the bound stays valid: the friction LCP turns the applied force
  f = λ_1 − λ_2 into a net force deadzone(f), which is 1-Lipschitz and monotone, so a
  change of λ_1 moves the box by a fraction in [0, 1] of its direct effect C_{:,1}.
- The verification of :mod:`sdlcs.verify` checks eq. (14) as it is; the plan meets more.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import TaskError
from sdlcs.solvers.miqp import MIQP, Block
from sdlcs.model.propagation import ModeAwareSpread, effective_columns, isolated_contacts
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.formulations.allocation import JointAllocation, extend_allocation
from sdlcs.formulations.base import Compiled
from sdlcs.formulations.common import linear_blocks
from sdlcs.formulations.miqpcc import compile_miqpcc

__all__ = ["compile_consistent", "isolated_contacts", "phantom_bounds", "phantom_coefficients", "phantom_tightening",
           "force_bounded"]

log = logging.getLogger(__name__)

METHOD = "miqpcc-consistent"


def _contact_mask(system: SDLCS, spec: Any, default: np.ndarray, what: str) -> np.ndarray:
    nc = system.nc
    if spec is None or (isinstance(spec, str) and spec == "auto"):
        return default.copy()
    if isinstance(spec, str) and spec == "all":
        return np.ones(nc, bool)
    if isinstance(spec, str) and spec == "none":
        return np.zeros(nc, bool)
    mask = np.zeros(nc, bool)
    for c in spec:
        if isinstance(c, str):
            if c not in system.contact_names:
                raise TaskError(f"{what}: unknown contact {c!r}; the contacts are {list(system.contact_names)}")
            mask[system.contact_names.index(c)] = True
        else:
            i = int(c)
            if not 0 <= i < nc:
                raise TaskError(f"{what}: contact index {i} outside 0..{nc - 1}")
            mask[i] = True
    return mask


def phantom_bounds(system: SDLCS, zeta: float, psi: np.ndarray, slack: float, bounded: np.ndarray) -> np.ndarray:
    """d_{k,i} = (ζψ_{k,i} + δ)/F_ii for the bounded contacts, 0 elsewhere, shape (N, nc)."""
    Fd = np.diag(system.F)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (zeta * psi + slack) / np.where(Fd > 0, Fd, 1.0)[None, :]
    return np.where(bounded[None, :], d, 0.0)


def phantom_coefficients(system: SDLCS, k: np.ndarray, a: np.ndarray, bounds: np.ndarray,
                         spread: ModeAwareSpread | None = None) -> np.ndarray:
    """c_{l,j,i} = max(0, −a_l' Φ(k_l, j+1) E_{j,i}) d_{j,i}: the signed worst case of the phantom force.

    With the paper's propagation Φ(k_l, j+1) = A^{k_l−1−j} and E_{j,i} = C_{:,i}.  With a
    mode-aware ``spread`` (``propagation="mode-aware"``) the deficit is pushed through the
    modes' affine dynamics instead: Φ(k_l, j+1) = T_{k_l−1} ⋯ T_{j+1} and E_{j,i} the
    effective column of contact i with the rest of its step's active set responding
    (:func:`~sdlcs.model.propagation.effective_columns`; docs/modeaware.md, eq. MA-6).

    Parameters
    ----------
    system : SDLCS
    k : ndarray of int (L,)
        Step of each state inequality.
    a : ndarray (L, nx)
        Rows of the one-sided inequalities ``a_l' x_{k_l} <= b_l``.
    bounds : ndarray (N, nc)
        From :func:`phantom_bounds`.
    spread : ModeAwareSpread, optional
        The mode-aware propagation of the reference modes.

    Returns
    -------
    ndarray (L, N, nc)
        Zero for j >= k_l.
    """
    N, nc = bounds.shape
    if spread is None:
        T = np.broadcast_to(system.A, (N, system.nx, system.nx))
        E = np.broadcast_to(system.C, (N, system.nx, nc))
    else:
        T, E = spread.transitions, effective_columns(system, spread.modes)
    out = np.zeros((len(k), N, nc))
    for l, (kl, al) in enumerate(zip(np.asarray(k, int), np.asarray(a, float))):
        v = al.copy()
        for j in range(min(int(kl), N) - 1, -1, -1):
            out[l, j] = np.maximum(0.0, -(v @ E[j])) * bounds[j]
            v = v @ T[j]
    return out


def force_bounded(system: SDLCS, reference: Any, bounded: np.ndarray, N: int) -> np.ndarray:
    """Pairs whose phantom deficit is bounded by the planned force λ̄ instead of the gap ȳ/F_ii.

    The deficit λ̄ − λ_exact = min(λ̄, ȳ/F_ii) is at most either, so either bound is valid for
    every plan; with a reference plan (``propagation="mode-aware"``) each bounded pair takes
    the one that was smaller there (λ̄_ref F_ii < ȳ_ref, e.g. a contact touched without
    force), and with a reference of modes and forces only, the pairs without force.

    Returns
    -------
    ndarray of bool (N, nc)
    """
    nc = system.nc
    if reference is None:
        return np.zeros((N, nc), bool)
    if hasattr(reference, "lam") and hasattr(reference, "y"):
        lam, y = np.asarray(reference.lam, float), np.asarray(reference.y, float)
        smaller = lam * np.diag(system.F)[None, :] < np.maximum(y, 0.0)
    else:
        lam = np.asarray(reference[1], float)
        smaller = lam <= 0.0
    if smaller.shape != (N, nc):
        return np.zeros((N, nc), bool)
    return smaller & np.asarray(bounded, bool)[None, :]


def _add_columns(prob: MIQP, name: str, shape: tuple[int, ...], lb: np.ndarray, ub: np.ndarray) -> MIQP:
    """Append a continuous block ``name`` to the variable vector (zero cost, no rows yet)."""
    k = int(np.prod(shape))
    n = prob.n
    pad = lambda A: sp.hstack([A, sp.csr_matrix((A.shape[0], k))], format="csr")  # noqa: E731
    P = sp.block_diag([prob.P, sp.csc_matrix((k, k))], format="csc")
    lay = {**prob.layout, name: Block(n, shape)}
    start = None if prob.start is None else np.concatenate([prob.start, np.full(k, np.nan)])
    pri = None if prob.priority is None else np.concatenate([prob.priority, np.zeros(k, prob.priority.dtype)])
    return replace(prob, P=P, q=np.concatenate([prob.q, np.zeros(k)]), A_eq=pad(prob.A_eq), A_in=pad(prob.A_in),
                   lb=np.concatenate([prob.lb, lb.ravel()]), ub=np.concatenate([prob.ub, ub.ravel()]),
                   integer=np.concatenate([prob.integer, np.zeros(k, bool)]), layout=lay, start=start, priority=pri)


def compile_consistent(system: SDLCS, task: Task, *, slack: Any = "optimize", contacts: Any = "all",
                       bound_contacts: Any = "auto", tighten: bool = True, **options: Any) -> Compiled:
    """Compile the MIQPCC of eq. (14) with forces consistent with exact contact (module docstring).

    Parameters
    ----------
    system, task
    slack : "optimize" or float
        The phantom slack δ allowed above ζψ in contact mode.  "optimize" (default): for every
        bounded contact and step a variable s_{k,i} in [0, (ε − 2ζψ) z_{k,i}] (a new layout
        block "s"), chosen by the solver together with the tightening it costs; the other
        consistent contacts get δ = 0.  A number δ >= 0: the same δ for every consistent
        contact and step.
    contacts : "all", "none" or sequence of contact indices/names
        Contacts that get the consistency row.
    bound_contacts : "auto", "none" or sequence
        Contacts whose phantom force is bounded and propagated into the state rows;
        "auto" = :func:`isolated_contacts`.  A named contact that is not isolated is refused.
    tighten : bool
        Add the propagated tightening rows (default True).
    **options
        Passed to :func:`~.miqpcc.compile_miqpcc` (``big_m``, ``propagation``, ``reference``).
        With ``propagation="mode-aware"`` the margins come from the reference modes, and the
        phantom deficit is propagated through their affine dynamics
        (:func:`phantom_coefficients`).

    Raises
    ------
    TaskError
        Bad slack, unknown contacts, a bounded contact that is not isolated.
    InfeasibleTaskError
        From the Lemma IV.1 precheck of the wrapped compiler.
    """
    t0 = time.perf_counter()
    optimize = isinstance(slack, str)
    if optimize and slack != "optimize":
        raise TaskError(f"{METHOD}: slack must be 'optimize' or a number >= 0, got {slack!r}")
    if not optimize:
        try:
            slack = float(slack)
        except (TypeError, ValueError):
            raise TaskError(f"{METHOD}: slack must be 'optimize' or a number >= 0, got {slack!r}") from None
        if not np.isfinite(slack) or slack < 0:
            raise TaskError(f"{METHOD}: slack must be a finite number >= 0, got {slack!r}")
    # polish and cutoff would check a start against the wrapped MIQPCC's larger feasible set,
    # and its refine hook would rebuild the plain model: both are off for this method
    base = compile_miqpcc(system, task, **{**options, "polish": False, "cutoff": False})
    prob, m = base.problem, base.margins
    N, nc = task.N, system.nc
    iso = isolated_contacts(system)
    cons_mask = _contact_mask(system, contacts, np.ones(nc, bool), "contacts")
    bnd_mask = _contact_mask(system, bound_contacts, iso, "bound_contacts")
    if np.any(bnd_mask & ~iso):
        bad = [system.contact_names[i] for i in np.nonzero(bnd_mask & ~iso)[0]]
        raise TaskError(f"{METHOD}: contacts {bad} have a row of F with off-diagonal entries or F_ii <= 0, so the "
                        "phantom force has no scalar bound ȳ/F_ii; leave them out of bound_contacts")
    if np.any(bnd_mask & ~cons_mask):
        raise TaskError(f"{METHOD}: a bounded contact needs its consistency row; add it to contacts")
    coupled = [system.contact_names[i] for i in np.nonzero(bnd_mask)[0]
               if np.any(np.delete(system.F[:, i], i) != 0.0)]
    if coupled and tighten:
        log.info("%s: the forces of %s also enter other contacts' rows (column coupling); the propagated bound "
                 "assumes their response is a fraction of the direct effect (true for dead-zone friction)",
                 METHOD, coupled)
    zpsi = m.zeta * m.psi                                  # (N, nc) contact-mode lower bound of ȳ
    room = np.maximum(m.contact_hi - zpsi, 0.0)            # ε − 2ζψ: the most δ can be
    var_mask = bnd_mask & cons_mask if optimize else np.zeros(nc, bool)
    if optimize:
        s_ub = np.where(var_mask[None, :], room, 0.0)
        prob = _add_columns(prob, "s", (N, nc), np.zeros((N, nc)), s_ub)
    lay = prob.layout
    n = prob.n
    blk = linear_blocks(system, N, {k: lay[k] for k in ("x", "u", "lam", "z")})
    pad = lambda A: sp.hstack([A, sp.csr_matrix((A.shape[0], n - A.shape[1]))], format="csr")  # noqa: E731
    Y, Z, h = pad(blk["Y"]), pad(blk["Z"]), blk["h"]
    S = None
    if optimize:
        rng_ = np.arange(N * nc)
        S = sp.csr_matrix((np.ones(N * nc), (rng_, lay["s"].offset + rng_)), shape=(N * nc, n))
    rows: list[sp.csr_matrix] = []
    rhs: list[np.ndarray] = []
    names: list[str] = []
    fixed = 0.0 if optimize else slack
    # 1. consistency: ȳ <= (ζψ + δ) z + s + M (1 − z)  ⇔  Ȳv − s + (M − ζψ − δ) z <= M − h
    hi_c = zpsi + fixed
    cmask = cons_mask[None, :] & ((hi_c < m.contact_hi - 1e-15) | var_mask[None, :])
    idx = np.nonzero(cmask.ravel())[0]
    if idx.size:
        R = Y[idx] + sp.diags(task.M - hi_c.ravel()[idx]) @ Z[idx]
        if S is not None:
            R = R - S[idx]
        rows.append(R.tocsr())
        rhs.append(task.M - h[idx])
        names.extend(["consistency: contact gap <= zeta psi + slack"] * idx.size)
    if optimize and np.any(var_mask):
        # s_{k,i} <= (ε − 2ζψ) z_{k,i}: no slack without contact
        vidx = np.nonzero(np.broadcast_to(var_mask[None, :], (N, nc)).ravel())[0]
        rows.append((S[vidx] - sp.diags(room.ravel()[vidx]) @ Z[vidx]).tocsr())
        rhs.append(np.zeros(vidx.size))
        names.extend(["consistency: slack only in contact"] * vidx.size)
    # 2. propagated tightening of the state rows by the signed phantom bound
    ineq = m.ineq
    n_tight = 0
    tight_rows = np.zeros(0, int)
    first_row = prob.A_in.shape[0] + sum(r.shape[0] for r in rows)
    Fd = np.diag(system.F)
    invF = np.where(bnd_mask, 1.0 / np.where(Fd > 0, Fd, 1.0), 0.0)
    if tighten and len(ineq) and np.any(bnd_mask):
        unit = np.broadcast_to(invF[None, :], (N, nc))
        coefs = phantom_coefficients(system, ineq.k, ineq.a, unit, m.spread)  # per unit of gap, (L, N, nc)
        Lr = len(ineq)
        flat = coefs.reshape(Lr, N * nc)
        by_force = (force_bounded(system, options.get("reference"), bnd_mask, N) if m.spread is not None
                    else np.zeros((N, nc), bool)).ravel()
        gap_cols = ~by_force[None, :]
        cz = flat * np.where(cons_mask[None, :], hi_c, zpsi).ravel()[None, :] * gap_cols  # phantom ζψ + δ in contact
        zoff = lay["z"].offset
        r_idx, c_idx = np.nonzero(cz > 0)
        T = sp.csr_matrix((cz[r_idx, c_idx], (r_idx, zoff + c_idx)), shape=(Lr, n))
        if optimize:
            r2, c2 = np.nonzero(flat * np.broadcast_to(var_mask[None, :], (N, nc)).ravel()[None, :] * gap_cols > 0)
            T = T + sp.csr_matrix((flat[r2, c2], (r2, lay["s"].offset + c2)), shape=(Lr, n))
        if by_force.any():
            # the deficit of these pairs is bounded by the planned force itself: min(λ̄, ȳ/F_ii) <= λ̄
            cl = flat * np.tile(Fd, N)[None, :] * by_force[None, :]
            r3, c3 = np.nonzero(cl > 0)
            T = T + sp.csr_matrix((cl[r3, c3], (r3, lay["lam"].offset + c3)), shape=(Lr, n))
        keep = np.asarray((T != 0).sum(axis=1)).ravel() > 0
        if np.any(keep):
            Xr = pad(blk["X"](ineq.k, ineq.a))
            rows.append((Xr + T)[keep].tocsr())
            rhs.append(m.b_tight[keep])
            names.extend(["phantom-tightened state chance constraint"] * int(keep.sum()))
            n_tight = int(keep.sum())
            tight_rows = np.nonzero(keep)[0]
    if rows:
        prob = replace(prob, A_in=sp.vstack([prob.A_in, *rows], format="csr"), b_in=np.concatenate([prob.b_in, *rhs]),
                       row_names_in=tuple(prob.row_names_in) + tuple(names))
    if isinstance(base.finish, JointAllocation) and n_tight:
        # allocation="joint": the phantom-tightened rows carry their inequality's quantile term too
        base = extend_allocation(replace(base, problem=prob), first_row + np.arange(n_tight), tight_rows)
        prob = base.problem
    prob = replace(prob, meta={**prob.meta, "method": METHOD})
    opts = {**base.options, "slack": "optimize" if optimize else slack,
            "contacts": [system.contact_names[i] for i in np.nonzero(cons_mask)[0]],
            "bound_contacts": [system.contact_names[i] for i in np.nonzero(bnd_mask)[0]], "tighten": bool(tighten)}
    info = {**base.info, "n_consistency_rows": int(idx.size), "n_tightened_rows": n_tight,
            # row r of A_in (r = first + t) tightens the state inequality tightened_ineq[t]
            "tightened_first_row": int(first_row), "tightened_ineq": tight_rows}
    build = base.build_time + time.perf_counter() - t0
    log.info("%s: %d consistency rows, %d phantom-tightened state rows", METHOD, int(idx.size), n_tight)
    return replace(base, method=METHOD, problem=prob, build_time=build, options=opts, info=info)


def phantom_tightening(plan: Any, bound_contacts: Any = None) -> np.ndarray:
    """The signed worst-case shift of each state inequality caused by a plan's phantom forces.

    ``Σ_{j,i} max(0, −a_l' A^{k_l−1−j} C_{:,i}) ȳ_{j,i}/F_ii z_{j,i}`` over the bounded
    contacts, from the plan's own gaps ȳ.  It works for a plan of any MIQP method (for the
    paper's plans it shows how far the exact replay's mean can drift); for a consistent plan
    it is at most the tightening its rows reserved.

    Parameters
    ----------
    plan : Plan
    bound_contacts : sequence, optional
        Default: the plan's ``bound_contacts`` option, else the isolated contacts.

    Returns
    -------
    ndarray (L,), one entry per one-sided inequality of ``plan.task``.
    """
    s = plan.system
    if bound_contacts is None:
        bound_contacts = plan.options.get("bound_contacts", "auto")
    mask = _contact_mask(s, bound_contacts, isolated_contacts(s), "bound_contacts") & isolated_contacts(s)
    Fd = np.diag(s.F)
    gaps = np.where((plan.z > 0.5) & mask[None, :], np.maximum(plan.y, 0.0), 0.0) / np.where(Fd > 0, Fd, 1.0)[None, :]
    ineq = plan.task.inequalities()
    coefs = phantom_coefficients(s, ineq.k, ineq.a, gaps)
    return coefs.sum(axis=(1, 2))
