"""Formulation strengthening of the MIQPCC: valid bounds, mode fixing, per-step convex-hull
cuts and the objective cutoff.

The default formulation (:data:`sdlcs.formulations.miqpcc.DEFAULT_OPTIONS`) derives a big-M
per row and bounds per variable from these, fixes the modes they rule out, and adds the
hull cuts of coupled contacts.  :func:`lp_bounds` solves small LPs with SoPlex through
PySCIPOpt (a core dependency).

Validity
--------
Every bound and cut computed here holds for *every* feasible point of the paper's model
(eq. 14 with its one big M): it is derived from a relaxation of that model (interval
arithmetic over the input box and λ ∈ [0, λ_u]; the LP relaxation; the union of the
per-step mode polytopes).  A strengthened model therefore has the same feasible set in
(x̄, u, λ, z) and the same optimal objective.  The one exception is the cutoff
(:class:`Cutoff`): it removes only plans that cost more than a known feasible one, so the
optimum is unchanged.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.formulations.common import Margins, layout, linear_blocks, snap_outward
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.solvers.miqp import Block

__all__ = ["ModeBounds", "mode_levels", "trivial_bounds", "reachability_bounds", "lp_bounds", "Cutoff",
           "cutoff_rows", "contact_blocks", "hull_cuts"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ModeBounds:
    """Valid bounds of the quantities in the mode rows of eq. (14g)-(14i), per (k, i).

    Every entry holds for all feasible points of the paper's model (eq. 14 with one M).

    Attributes
    ----------
    method : str
        "trivial", "interval" or "lp".
    lam_hi : ndarray (N, nc)
        Upper bound of λ_{k+1,i} in contact mode (z = 1); at most min(λ_u, M).
    y_hi_free : ndarray (N, nc)
        Upper bound of ȳ_{k+1,i} in no-contact mode (z = 0); at most M (the paper's row 14i).
    contact_ok, free_ok : ndarray of bool (N, nc)
        False where the bounds (or Lemma IV.1) rule the mode out.
    x_lo, x_hi : ndarray (N + 1, nx)
        Bounds of x̄ (±inf where none was derived).
    n_lp : int
        LPs solved to derive them.
    time : float
        Seconds spent.
    """

    method: str
    lam_hi: np.ndarray
    y_hi_free: np.ndarray
    contact_ok: np.ndarray
    free_ok: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    n_lp: int = 0
    time: float = 0.0

    @property
    def fixed(self) -> np.ndarray:
        """Mode fixing per (k, i): 1 (contact only), 0 (no contact only), -1 (free)."""
        out = np.full(self.lam_hi.shape, -1, dtype=int)
        out[self.contact_ok & ~self.free_ok] = 1
        out[~self.contact_ok & self.free_ok] = 0
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready counts."""
        f = self.fixed
        return {"method": self.method, "n_lp": int(self.n_lp), "time": float(self.time),
                "fixed_contact": int((f == 1).sum()), "fixed_free": int((f == 0).sum()),
                "lam_hi_mean": float(np.mean(self.lam_hi)), "y_hi_free_mean": float(np.mean(self.y_hi_free))}


def mode_levels(task: Task, m: Margins) -> dict[str, np.ndarray]:
    """The right-hand sides of eq. (14h)-(14i) per (k, i): lo_c = ζψ, hi_c = ε − ζψ, lo_f = ε + ηψ."""
    return {"lo_c": m.contact_lo, "hi_c": m.contact_hi, "lo_f": m.free_lo}


def trivial_bounds(system: SDLCS, task: Task, m: Margins, pre: dict[str, np.ndarray] | None) -> ModeBounds:
    """The bounds of the paper's model itself: λ <= min(λ_u, M), ȳ <= M, and the precheck's modes."""
    N, nc = task.N, system.nc
    lam = np.broadcast_to(np.minimum(m.lambda_u, task.M), (N, nc)).astype(float)
    c_ok = np.ones((N, nc), bool) if pre is None else pre["contact_ok"].copy()
    f_ok = np.ones((N, nc), bool) if pre is None else pre["free_ok"].copy()
    x_lo = np.full((N + 1, system.nx), -np.inf)
    x_hi = np.full((N + 1, system.nx), np.inf)
    x_lo[0] = x_hi[0] = task.x0
    return ModeBounds("trivial", lam.copy(), np.full((N, nc), float(task.M)), c_ok, f_ok, x_lo, x_hi)


def reachability_bounds(system: SDLCS, task: Task, m: Margins,
                        pre: dict[str, np.ndarray] | None = None) -> ModeBounds:
    """Valid bounds by exact interval arithmetic on the reachable set (no LP).

    x̄_k is an affine function of x_0, u_0..u_{k-1} and λ_1..λ_k (eq. 14b).  The range of a
    linear functional c'x̄_k over the input box and λ ∈ [0, min(λ_u, M)] is exact (no
    wrapping effect): the centre plus Σ_j |c'A^{k-1-j}B| r_u + |c'A^{k-1-j}C| r_λ.  This is
    applied to the states and to the rows of D; ȳ_{k+1,i} adds E u_k and F λ_{k+1} (with
    λ_i = 0 in no-contact mode).  Where the input box is unbounded the bounds are infinite
    and only the paper's M (and Lemma IV.1, from ``pre``) remain.

    Mode fixing: no contact is impossible where the upper bound of ȳ is below ε + ηψ;
    contact is impossible where the lower bound of ȳ (with λ_i at its best) exceeds ε − ζψ.
    """
    t0 = time.perf_counter()
    out = trivial_bounds(system, task, m, pre)
    N, nx, nc = task.N, system.nx, system.nc
    A, B, C, D, E, F = system.A, system.B, system.C, system.D, system.E, system.F
    lam_hi = np.minimum(m.lambda_u, task.M)
    u_lo, u_hi = m.u_min, m.u_max
    u_fin = np.isfinite(u_lo) & np.isfinite(u_hi)
    with np.errstate(invalid="ignore"):
        uc = np.where(u_fin, 0.5 * (u_lo + u_hi), 0.0)
        ur = np.where(u_fin, 0.5 * (u_hi - u_lo), np.inf)
    lc, lr = 0.5 * lam_hi, 0.5 * lam_hi
    Cs = np.vstack([np.eye(nx), D])                           # functionals: states, then D rows
    # Gu[p] = |Cs A^p B|, Gl[p] = |Cs A^p C|, accumulated over p
    rad = np.zeros((N + 1, Cs.shape[0]))
    cen = np.zeros((N + 1, nx))
    cen[0] = task.x0
    P = Cs.copy()
    accu = np.zeros(Cs.shape[0])
    with np.errstate(invalid="ignore"):
        for k in range(1, N + 1):
            cen[k] = A @ cen[k - 1] + B @ uc + C @ lc + system.g
            GB = np.abs(P @ B)
            term = np.where(GB > 0, GB * ur[None, :], 0.0).sum(axis=1) + np.abs(P @ C) @ lr
            accu = accu + term
            rad[k] = accu
            P = P @ A
    f = cen @ Cs.T
    lo, hi = f - rad, f + rad
    x_lo, x_hi = lo[:, :nx], hi[:, :nx]
    x_lo[0] = x_hi[0] = task.x0
    Dx_lo, Dx_hi = lo[:N, nx:], hi[:N, nx:]
    with np.errstate(invalid="ignore"):
        Eu_lo = np.where(E > 0, E * np.where(E > 0, u_lo, 0), 0).sum(1) + np.where(E < 0, E * np.where(E < 0, u_hi, 0), 0).sum(1)
        Eu_hi = np.where(E > 0, E * np.where(E > 0, u_hi, 0), 0).sum(1) + np.where(E < 0, E * np.where(E < 0, u_lo, 0), 0).sum(1)
    Fo = F - np.diag(np.diag(F))
    Fl_lo = np.minimum(Fo, 0.0) @ lam_hi
    Fl_hi = np.maximum(Fo, 0.0) @ lam_hi
    y_hi = np.nan_to_num(Dx_hi + Eu_hi + Fl_hi + system.h, nan=np.inf)
    y_lo = np.nan_to_num(Dx_lo + Eu_lo + Fl_lo + system.h, nan=-np.inf)
    y_hi_free = np.minimum(y_hi, float(task.M))
    Fd = np.diag(F)
    y_lo_contact = y_lo + np.minimum(Fd, 0.0) * lam_hi
    y_hi_contact = y_hi + np.maximum(Fd, 0.0) * lam_hi
    lev = mode_levels(task, m)
    # tolerance: only rule a mode out by a clear margin
    tol = 1e-9 * (1.0 + np.abs(lev["lo_f"]))
    free_ok = out.free_ok & (y_hi_free >= lev["lo_f"] - tol)
    contact_ok = out.contact_ok & (y_lo_contact <= lev["hi_c"] + tol) & (y_hi_contact >= lev["lo_c"] - tol)
    return ModeBounds("interval", out.lam_hi, np.maximum(y_hi_free, np.where(free_ok, lev["lo_f"], -np.inf)),
                      contact_ok, free_ok, x_lo, x_hi, 0, time.perf_counter() - t0)


class _SoplexLP:
    """A small LP ``max c'v s.t. lhs <= A v <= rhs, lb <= v <= ub`` on SoPlex (PySCIPOpt's LPI),
    re-solved with the dual simplex after each change (warm started from the last basis)."""

    def __init__(self, A: sp.csr_matrix, lhs: np.ndarray, rhs: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> None:
        import pyscipopt

        self.lp = pyscipopt.LP("bounds", sense="maximize")
        inf = self.lp.infinity()
        self.inf = inf
        n = A.shape[1]
        self.n = n
        self.lb = np.asarray(lb, float).copy()
        self.ub = np.asarray(ub, float).copy()
        self.lp.addCols([[] for _ in range(n)], objs=[0.0] * n, lbs=np.where(np.isfinite(self.lb), self.lb, -inf).tolist(),
                        ubs=np.where(np.isfinite(self.ub), self.ub, inf).tolist())
        A = sp.csr_matrix(A)
        A.sort_indices()
        self.A = A
        self.lhs = np.asarray(lhs, float).copy()
        self.rhs = np.asarray(rhs, float).copy()
        ind, dat, ptr = A.indices.tolist(), A.data.tolist(), A.indptr
        rows = [list(zip(ind[ptr[r]:ptr[r + 1]], dat[ptr[r]:ptr[r + 1]])) for r in range(A.shape[0])]
        self.lp.addRows(rows, lhss=np.where(np.isfinite(self.lhs), self.lhs, -inf).tolist(),
                        rhss=np.where(np.isfinite(self.rhs), self.rhs, inf).tolist())
        self.obj_cols: list[int] = []
        self.n_solved = 0

    def set_objective(self, cols: np.ndarray, vals: np.ndarray) -> None:
        for j in self.obj_cols:
            self.lp.chgObj(int(j), 0.0)
        for j, c in zip(cols, vals):
            self.lp.chgObj(int(j), float(c))
        self.obj_cols = [int(j) for j in cols]

    def set_bounds(self, j: int, lo: float, hi: float) -> None:
        self.lb[j], self.ub[j] = lo, hi
        self.lp.chgBound(int(j), float(lo) if np.isfinite(lo) else -self.inf, float(hi) if np.isfinite(hi) else self.inf)

    def set_coef(self, r: int, j: int, val: float) -> None:
        self.lp.chgCoef(int(r), int(j), float(val))

    def set_rhs(self, r: int, rhs: float) -> None:
        self.rhs[r] = rhs
        lhs = self.lhs[r]
        self.lp.chgSide(int(r), float(lhs) if np.isfinite(lhs) else -self.inf, float(rhs) if np.isfinite(rhs) else self.inf)

    def maximize(self) -> tuple[str, float]:
        """("optimal", value), ("infeasible", nan) with a checked Farkas proof, or ("unknown", nan)."""
        self.n_solved += 1
        try:
            self.lp.solve(dual=True)
        except Exception:  # noqa: BLE001 - LPI failure: no conclusion
            return "unknown", float("nan")
        if self.lp.isOptimal():
            return "optimal", float(self.lp.getObjVal())
        if not self.lp.isPrimalFeasible():
            try:
                ray = np.asarray(self.lp.getDualRay(), float)
            except Exception:  # noqa: BLE001
                return "unknown", float("nan")
            if self._farkas_ok(ray) or self._farkas_ok(-ray):
                return "infeasible", float("nan")
        return "unknown", float("nan")

    def _farkas_ok(self, y: np.ndarray) -> bool:
        """y proves infeasibility: max over the box of y'Av < the least y'(row activity) allows."""
        if y.ndim != 1 or y.shape[0] != self.A.shape[0] or not np.all(np.isfinite(y)):
            return False
        y = np.where(np.abs(y) < 1e-12, 0.0, y)
        side = np.where(y > 0, self.lhs, np.where(y < 0, self.rhs, 0.0))
        if np.any(~np.isfinite(side[y != 0])):
            return False
        low = float(np.sum(y[y != 0] * side[y != 0]))             # y'Av >= low for every feasible row activity
        d = self.A.T @ y
        d = np.where(np.abs(d) < 1e-12 * max(1.0, np.abs(y).max()), 0.0, d)
        up = np.where(d > 0, self.ub, np.where(d < 0, self.lb, 0.0))
        if np.any(~np.isfinite(up[d != 0])):
            return False
        high = float(np.sum(d[d != 0] * up[d != 0]))              # y'Av <= high over the box
        return high < low - 1e-7 * max(1.0, abs(low), np.abs(y).sum())


def cutoff_rows(A: sp.csr_matrix, lhs: np.ndarray, rhs: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                cutoff: "Cutoff") -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Append the objective cutoff ½ v'Pv <= U to an LP relaxation, as linear rows.

    One epigraph column t_j per variable with P_jj > 0 (P diagonal), tangent rows
    t_j >= ½ P_jj (2 a v_j − a²) at the reference point and on a grid, and Σ t_j <= U.
    Every term is nonnegative, so |v_j| <= sqrt(2U / P_jj) is implied and added as a bound.
    The rows only relax {½ v'Pv <= U}, so an LP over them is a valid relaxation of the
    MIQP restricted to plans no worse than U (optimization-based bound tightening).
    """
    d, U, ref = cutoff.diag, cutoff.value, cutoff.ref
    n = A.shape[1]
    cols = np.nonzero(d > 0)[0]
    nt = len(cols)
    dd = d[cols]
    r = np.sqrt(2.0 * max(U, 0.0) / dd)
    points = [ref[cols]] + [s * f * r for f in CUTOFF_GRID for s in (1.0, -1.0)]
    idx = np.arange(nt)
    blocks, hi = [], []
    for a in points:
        # ½d(2a v − a²) <= t   <=>   d a v − t <= ½ d a²
        blocks.append(sp.csr_matrix((np.concatenate([dd * a, -np.ones(nt)]),
                                     (np.concatenate([idx, idx]), np.concatenate([cols, n + idx]))),
                                    shape=(nt, n + nt)))
        hi.append(0.5 * dd * a * a)
    blocks.append(sp.csr_matrix((np.ones(nt), (np.zeros(nt, int), n + idx)), shape=(1, n + nt)))
    hi.append(np.array([U]))
    A2 = sp.vstack([sp.hstack([A, sp.csr_matrix((A.shape[0], nt))])] + blocks, format="csr")
    lb2 = np.concatenate([lb, np.zeros(nt)])
    ub2 = np.concatenate([ub, np.full(nt, U)])
    lb2[cols] = np.maximum(lb2[cols], -r)
    ub2[cols] = np.minimum(ub2[cols], r)
    extra = A2.shape[0] - A.shape[0]
    return A2, np.concatenate([lhs, np.full(extra, -np.inf)]), np.concatenate([rhs] + hi), lb2, ub2


#: Tangent points of the cutoff rows, as fractions of the implied bound sqrt(2U / P_jj).
CUTOFF_GRID = (1.0, 0.5, 0.25, 0.125, 0.0625)


@dataclass(frozen=True)
class Cutoff:
    """An objective cutoff ½ v'Pv <= ``value`` for :func:`lp_bounds`.

    ``diag`` is the diagonal of P (P must be diagonal), ``ref`` a point of cost <= value
    (a feasible plan; its tangents make the relaxation tight near it).
    """

    diag: np.ndarray
    value: float
    ref: np.ndarray


def _relaxation_rows(system: SDLCS, task: Task, m: Margins, bounds: ModeBounds,
                     cutoff: Cutoff | None = None) -> dict[str, Any]:
    """The LP relaxation of eq. (14) with the current per-row constants (z in [0, 1]),
    optionally restricted by an objective cutoff (:func:`cutoff_rows`)."""
    N, nx, nc = task.N, system.nx, system.nc
    lay = layout(system, N)
    blk = linear_blocks(system, N, lay)
    n = blk["n"]
    Y, Z, L, h = blk["Y"], blk["Z"], blk["L"], blk["h"]
    lev = mode_levels(task, m)
    lo_c, hi_c, lo_f = (lev[k].ravel() for k in ("lo_c", "hi_c", "lo_f"))
    lam = bounds.lam_hi.ravel()
    yf = bounds.y_hi_free.ravel()
    K = N * nc
    rows = [blk["dyn"], L - sp.diags(lam) @ Z, -Y + sp.diags(lo_c - lo_f) @ Z, Y + sp.diags(yf - hi_c) @ Z]
    lhs = [blk["dyn_rhs"], np.full(K, -np.inf), np.full(K, -np.inf), np.full(K, -np.inf)]
    rhs = [blk["dyn_rhs"], np.zeros(K), h - lo_f, yf - h]
    ineq = m.ineq
    if len(ineq):
        rows.append(blk["X"](ineq.k, ineq.a))
        lhs.append(np.full(len(ineq), -np.inf))
        rhs.append(m.b_tight)
    A = sp.vstack(rows, format="csr")
    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    sx, su, sl, sz = (lay[k].slice for k in ("x", "u", "lam", "z"))
    lb[sx.start:sx.start + nx] = ub[sx.start:sx.start + nx] = task.x0
    lb[su], ub[su] = np.tile(m.u_min, N), np.tile(m.u_max, N)
    lb[sl], ub[sl] = 0.0, np.tile(m.lambda_u, N)
    fixed = bounds.fixed.ravel()
    lb[sz] = np.where(fixed == 1, 1.0, 0.0)
    ub[sz] = np.where(fixed == 0, 0.0, 1.0)
    off_g = blk["dyn"].shape[0]
    lhs_all, rhs_all = np.concatenate(lhs), np.concatenate(rhs)
    if cutoff is not None:
        A, lhs_all, rhs_all, lb, ub = cutoff_rows(A, lhs_all, rhs_all, lb, ub, cutoff)
    return {"A": A, "lhs": lhs_all, "rhs": rhs_all, "lb": lb, "ub": ub, "Y": Y.tocsr(),
            "h": h, "lay": lay, "row_g": off_g, "row_i": off_g + 2 * K, "K": K}


def lp_bounds(system: SDLCS, task: Task, m: Margins, start: ModeBounds | None = None, *, rounds: int = 2,
              lam: bool = True, cutoff: Cutoff | None = None) -> ModeBounds:
    """Optimization-based bound tightening on the LP relaxation of eq. (14).

    For each pair (k, i) whose mode is not fixed, two LPs over the relaxation (z in [0, 1]):
    max ȳ_{k+1,i} with z_{k,i} = 0, giving the M of row (14i) (infeasible: no-contact is
    impossible, z = 1); and max λ_{k+1,i} with z_{k,i} = 1, giving the M of row (14g)
    (infeasible: contact is impossible, z = 0).  Infeasibility is accepted only with a
    checked Farkas proof; an LP without a conclusion changes nothing.  Each round rebuilds
    the relaxation with the constants of the last one.  Values get a safety margin of
    1e-6 relative, so a bound is never tighter than the LP solver can certify.

    Parameters
    ----------
    start : ModeBounds, optional
        Bounds to start from (default :func:`reachability_bounds`).
    rounds : int
    lam : bool
        Also tighten the λ bounds (second LP per pair).
    cutoff : Cutoff, optional
        Restrict the relaxation to plans of cost <= ``cutoff.value`` (:func:`cutoff_rows`).
        The bounds are then valid only for such plans: every optimal plan of the MIQP when
        the value is the cost of a feasible plan, so the optimum is unchanged.
    """
    t0 = time.perf_counter()
    b = start if start is not None else reachability_bounds(system, task, m)
    N, nc = task.N, system.nc
    lam_hi, yf = b.lam_hi.copy(), b.y_hi_free.copy()
    c_ok, f_ok = b.contact_ok.copy(), b.free_ok.copy()
    lev = mode_levels(task, m)
    n_lp = b.n_lp
    cur = b
    for _ in range(max(int(rounds), 0)):
        R = _relaxation_rows(system, task, m, cur, cutoff)
        lp = _SoplexLP(R["A"], R["lhs"], R["rhs"], R["lb"], R["ub"])
        zoff, loff = R["lay"]["z"].offset, R["lay"]["lam"].offset
        Y, h = R["Y"], R["h"]
        changed = False
        order = [(k, i) for i in range(nc) for k in range(N)]
        # (a) no-contact: max ȳ with z = 0
        for k, i in order:
            r = k * nc + i
            if not (c_ok[k, i] and f_ok[k, i]):
                continue
            row = Y.getrow(r)
            lp.set_objective(row.indices, row.data)
            lp.set_bounds(zoff + r, 0.0, 0.0)
            st, val = lp.maximize()
            lp.set_bounds(zoff + r, 0.0, 1.0)
            if st == "infeasible":
                f_ok[k, i] = False
                lp.set_bounds(zoff + r, 1.0, 1.0)
                changed = True
            elif st == "optimal":
                v = val + h[r]
                v = v + 1e-6 * max(1.0, abs(v))
                if v < lev["lo_f"][k, i]:
                    f_ok[k, i] = False
                    lp.set_bounds(zoff + r, 1.0, 1.0)
                    changed = True
                elif v < yf[k, i] - 1e-9 * max(1.0, abs(yf[k, i])):
                    yf[k, i] = v
                    changed = True
        # (b) contact: max λ with z = 1
        for k, i in order:
            r = k * nc + i
            if not (c_ok[k, i] and f_ok[k, i]):
                continue
            if not lam:
                # contact feasibility only matters for fixing; skip the LP
                continue
            lp.set_objective(np.array([loff + r]), np.array([1.0]))
            lp.set_bounds(zoff + r, 1.0, 1.0)
            st, val = lp.maximize()
            lp.set_bounds(zoff + r, 0.0, 1.0)
            if st == "infeasible":
                c_ok[k, i] = False
                lp.set_bounds(zoff + r, 0.0, 0.0)
                changed = True
            elif st == "optimal":
                v = val + 1e-6 * max(1.0, abs(val))
                if v < lam_hi[k, i] - 1e-9 * max(1.0, lam_hi[k, i]):
                    lam_hi[k, i] = max(v, 0.0)
                    changed = True
        n_lp += lp.n_solved
        cur = ModeBounds("lp", lam_hi.copy(), yf.copy(), c_ok.copy(), f_ok.copy(), b.x_lo, b.x_hi, n_lp, 0.0)
        if not changed:
            break
    return ModeBounds("lp", lam_hi, yf, c_ok, f_ok, b.x_lo, b.x_hi, n_lp, time.perf_counter() - t0 + b.time)


# ---------------------------------------------------------------- per-step convex-hull cuts


def contact_blocks(system: SDLCS, max_size: int = 4) -> list[np.ndarray]:
    """Groups of contacts whose gaps depend on each other's forces: the strongly connected
    components (size 2..max_size) of the graph i -> j where F_ij != 0.

    A singleton's tight big-M rows are already the convex hull of its two modes, so only
    groups of two or more contacts are returned.
    """
    from scipy.sparse.csgraph import connected_components

    F = system.F
    G = sp.csr_matrix((F != 0) & ~np.eye(system.nc, dtype=bool))
    ncomp, lab = connected_components(G, directed=True, connection="strong")
    out = []
    for c in range(ncomp):
        idx = np.nonzero(lab == c)[0]
        if 2 <= idx.size <= max_size:
            out.append(idx)
    return out


#: Relative threshold of the rank tests of :func:`block_input` (singular values, relative to
#: the largest): the tests only decide which rows and columns are independent, and on the
#: presets' and own systems' blocks they are decided by many orders of magnitude.
BLOCK_RANK_TOL = 1e-10


def _independent(M: np.ndarray, axis: int, tol: float = BLOCK_RANK_TOL) -> list[int]:
    """Indices of rows (``axis=0``) or columns (``axis=1``) of ``M``, chosen in order, each
    independent of those before it (rank tests: singular values above ``tol`` times ``M``'s
    largest)."""
    top = float(np.linalg.norm(M, 2)) if M.size else 0.0
    if top == 0.0:
        return []
    J: list[int] = []
    for j in range(M.shape[axis]):
        S = np.linalg.svd(np.take(M, J + [j], axis=axis), compute_uv=False)
        if int((S > tol * top).sum()) > len(J):
            J.append(j)
    return J


def _solve_left(C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """X with X C = R for a small invertible square C: Gaussian elimination with partial
    pivoting, in elementwise arithmetic in a fixed order (no BLAS or LAPACK call), so the same
    inputs give the same bits on every machine."""
    r = C.shape[0]
    A = np.array(C.T, dtype=float)                 # C' X' = R'
    Y = np.array(R.T, dtype=float).reshape(r, -1)
    for c in range(r):
        p = c + int(np.argmax(np.abs(A[c:, c])))
        if p != c:
            A[[c, p]], Y[[c, p]] = A[[p, c]], Y[[p, c]]
        for i in range(c + 1, r):
            f = A[i, c] / A[c, c]
            A[i, c:] = A[i, c:] - f * A[c, c:]
            Y[i] = Y[i] - f * Y[c]
    for c in range(r - 1, -1, -1):
        for j in range(c + 1, r):
            Y[c] = Y[c] - A[c, j] * Y[j]
        Y[c] = Y[c] / A[c, c]
    return Y.T


def ordered_product(a: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``a @ W`` summed over the inner index in order, elementwise (no BLAS kernel, whose
    summation order depends on the CPU), so the lifted cut rows have the same bits everywhere."""
    out = np.zeros((a.shape[0], W.shape[1]))
    for t in range(W.shape[0]):
        out = out + a[:, t:t + 1] * W[t][None, :]
    return out


def _pivot_columns(W: np.ndarray) -> list[int]:
    """Columns of ``W`` (full row rank r) that make an invertible r x r block: Gaussian
    elimination with complete pivoting (the largest remaining entry, the first on a tie), in
    elementwise arithmetic, so the choice is well conditioned and the same on every machine.
    Fewer than r columns when a pivot falls below :data:`BLOCK_RANK_TOL` of the largest entry."""
    A = np.array(W, dtype=float)
    r = A.shape[0]
    top = float(np.abs(A).max(initial=0.0))
    cols: list[int] = []
    for c in range(r):
        sub = np.abs(A[c:])
        sub[:, cols] = -1.0
        i, j = np.unravel_index(int(np.argmax(sub)), sub.shape)
        if sub[i, j] <= BLOCK_RANK_TOL * top:
            break
        i += c
        if i != c:
            A[[c, i]] = A[[i, c]]
        A[c + 1:] = A[c + 1:] - (A[c + 1:, j] / A[c, j])[:, None] * A[c][None, :]
        cols.append(int(j))
    return cols


def block_input(system: SDLCS, B: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """The block's external input: L_B = G W, a rank factorisation of the gaps' dependence
    L_B = [D_B, E_B, F_B,others] on w = (x̄_k, u_k, λ outside B), so that s = W w (G: |B| x r).

    Canonical, so that lifting the hull cuts (:func:`ordered_product`) does not depend on
    LAPACK's last bits: W is the rows of L_B that are independent of the rows before them (the
    system's own numbers), G is the identity on those rows and, on the others, the solution of
    G_i W = L_i on well-conditioned columns of W (:func:`_pivot_columns`) by elimination in a
    fixed order (:func:`_solve_left`).  Only the rank tests that choose W's rows call LAPACK,
    and they decide far from their threshold.  (An SVD's W has orthonormal rows whose signs
    and last bits are LAPACK's: the same under the OpenBLAS kernels of one CPU, as round 10's
    test showed, but nothing makes them so on another LAPACK.)

    G is None when the factorisation cannot be trusted to rounding (a nearly rank-deficient
    block: no well-conditioned columns, or G W off L_B by more than 1e-12 of L_B's largest
    entry); :func:`hull_cuts` then gives that block no cuts.
    """
    others = np.setdiff1d(np.arange(system.nc), B)
    L = np.hstack([system.D[B], system.E[B], system.F[np.ix_(B, others)]]).astype(float)
    rows = _independent(L, axis=0)
    W = L[rows].copy()
    G = np.zeros((L.shape[0], len(rows)))
    if rows:
        cols = _pivot_columns(W)
        if len(cols) < len(rows):
            return None, W
        rest = [i for i in range(L.shape[0]) if i not in rows]
        if rest:
            G[rest] = _solve_left(W[:, cols], L[np.ix_(rest, cols)])
        G[rows, np.arange(len(rows))] = 1.0
    if np.abs(ordered_product(G, W) - L).max(initial=0.0) > 1e-12 * max(float(np.abs(L).max(initial=0.0)), 1e-300):
        return None, W
    return G, W


def _mode_vertices(G: np.ndarray, FB: np.ndarray, h: np.ndarray, lo: dict[str, np.ndarray], lam_hi: np.ndarray,
                   yf: np.ndarray, modes: list[tuple[int, ...]]) -> np.ndarray:
    """Vertices (s, λ_B, z_B) of the mode polytopes of one block (brute-force vertex enumeration).

    ȳ_B = h + G s + F_BB λ_B; in mode z: contact i: lo_c <= ȳ_i <= hi_c, 0 <= λ_i <= λ_hi;
    no contact: λ_i = 0, lo_f <= ȳ_i <= y_hi_free.  Every row is two-sided and G has full
    column rank, so each polytope is bounded.
    """
    import itertools

    nb, r = FB.shape[0], G.shape[1]
    d = r + nb
    Yx = np.hstack([G, FB])
    pts = []
    for z in modes:
        Ai, bi, Ae, be = [], [], [], []
        for i in range(nb):
            e = np.zeros(d)
            e[r + i] = 1.0
            if z[i]:
                Ai += [-Yx[i], Yx[i], -e, e]
                bi += [h[i] - lo["lo_c"][i], lo["hi_c"][i] - h[i], 0.0, lam_hi[i]]
            else:
                Ai += [-Yx[i], Yx[i]]
                bi += [h[i] - lo["lo_f"][i], yf[i] - h[i]]
                Ae.append(e)
                be.append(0.0)
        Ai_, bi_ = np.array(Ai), np.array(bi)
        Ae_, be_ = np.array(Ae).reshape(-1, d), np.array(be)
        need = d - Ae_.shape[0]
        scale = 1.0 + np.abs(bi_)
        if need == 0:
            cand = [np.linalg.lstsq(Ae_, be_, rcond=None)[0]]
            X = np.array(cand)
        else:
            combos = np.array(list(itertools.combinations(range(Ai_.shape[0]), need)), dtype=int)
            if combos.size == 0:
                continue
            Ms = np.concatenate([np.broadcast_to(Ae_, (combos.shape[0],) + Ae_.shape), Ai_[combos]], axis=1)
            rhs = np.concatenate([np.broadcast_to(be_, (combos.shape[0], be_.shape[0])), bi_[combos]], axis=1)
            cond = np.linalg.cond(Ms)
            ok = np.isfinite(cond) & (cond < 1e12)
            if not ok.any():
                continue
            X = np.linalg.solve(Ms[ok], rhs[ok][..., None])[..., 0]
        viol = (X @ Ai_.T - bi_[None, :]) / scale[None, :]
        feas = viol.max(axis=1, initial=-np.inf) <= 1e-7
        if Ae_.shape[0]:
            feas &= np.abs(X @ Ae_.T - be_[None, :]).max(axis=1) <= 1e-9
        for x in X[feas]:
            pts.append(np.concatenate([x, np.asarray(z, float)]))
    if not pts:
        return np.zeros((0, d + nb))
    P = np.array(pts)
    return np.unique(np.round(P, 12), axis=0)


#: Qhull options tried in turn by :func:`_hull_inequalities`.  ``C-0`` merges facets that are
#: coplanar within roundoff (Qhull's default below five dimensions; above, its default ``Qx``
#: gave precision errors on 11-20 of the 27 mode hulls of the presets' tables, depending on the
#: scaling); ``Q12`` allows the wide merges that a nearly degenerate facet can need.
QHULL_OPTIONS = ("C-0", "Q12")

#: The grid, relative to a row's largest coefficient, on which :func:`_hull_inequalities`
#: rounds the coefficients of a facet (its right-hand side is rounded up on a grid of the
#: same fineness, :func:`~.common.snap_outward`, so the row stays valid): far above the
#: last-bit noise of LAPACK, far below any coefficient that matters, so that the same points
#: give the same rows whatever the BLAS kernel.
HULL_GRID = 2.0 ** -36


def _hull_inequalities(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Facets ``a'p <= b`` of conv(P) (affine equalities as two inequalities), deduplicated.

    The same points give the same rows, in the same order, on every machine and in any order
    of the points (they are sorted first).  Qhull works on the points restricted to a set of
    independent coordinates (chosen in order, by rank tests far from their threshold; the
    others are affine in them, rows of the affine hull) and scaled to unit spread per
    coordinate, by elementwise arithmetic, so on the same bits everywhere.  Principal axes (an SVD) would depend on LAPACK's last bits, and with them
    and Qhull's defaults the hull of the sliding box's friction block failed under one BLAS
    kernel and not under another, and the block got no cuts.  :data:`QHULL_OPTIONS` are
    tried in turn.  The coefficients are rounded to :data:`HULL_GRID`, the right-hand side is
    the largest value over ``P`` rounded up (plus a small safety margin, so every point of
    conv(P) satisfies the row), and the rows are sorted.  A hull that Qhull cannot compute
    with any option gives only the rows of the affine hull (a warning; the model is then only
    weaker).
    """
    from scipy.spatial import ConvexHull, QhullError

    d = P.shape[1]
    P = np.unique(P, axis=0)                       # sorted: Qhull's facets follow the order of the points
    c = P.mean(axis=0)
    X = P - c
    if X.shape[0] < 2:
        return np.zeros((0, d)), np.zeros(0)
    J = _independent(X, axis=1, tol=1e-9)          # independent coordinates, in order
    rows: list[np.ndarray] = []
    for j in sorted(set(range(d)) - set(J)):       # affine hull: p_j - c_j = t'(p_J - c_J)
        e = np.zeros(d)
        e[j] = 1.0
        if J:
            e[J] = -np.linalg.lstsq(X[:, J], X[:, j], rcond=None)[0]
        rows += [e, -e]
    r = len(J)
    sd = np.sqrt((X[:, J] * X[:, J]).mean(axis=0))
    Y = X[:, J] / sd

    def back(a: np.ndarray) -> np.ndarray:
        """a'y <= b in the scaled coordinates is (a / sd)'p_J."""
        out = np.zeros((a.shape[0], d))
        out[:, J] = a / sd
        return out

    if r == 1:
        rows += list(back(np.array([[1.0], [-1.0]])))
    elif r >= 2:
        eq = None
        for opt in QHULL_OPTIONS:
            try:
                eq = ConvexHull(Y, qhull_options=opt).equations
                break
            except QhullError as exc:
                log.debug("Qhull (%s) failed on %d points in %d dimensions: %s", opt, Y.shape[0], r,
                          str(exc).splitlines()[0])
        if eq is None:
            log.warning("hull cuts: Qhull failed on a mode hull of %d points (rank %d) with every option in "
                        "%s; that block and step get only the rows of its affine hull", Y.shape[0], r,
                        QHULL_OPTIONS)
        else:
            rows += list(back(eq[:, :-1]))
    if not rows:
        return np.zeros((0, d)), np.zeros(0)
    A = np.array(rows).reshape(-1, d)
    nrm = np.abs(A).max(axis=1)
    A = A[nrm > 1e-12] / nrm[nrm > 1e-12, None]
    A = np.round(A / HULL_GRID) * HULL_GRID          # (entries below half the grid become 0)
    A = np.unique(A, axis=0)                       # sorted: the order no longer follows Qhull's
    # one row per facet (Qhull splits a facet into simplices whose normals differ in the last bits)
    _, first = np.unique(np.round(A, 8), axis=0, return_index=True)
    A = A[np.sort(first)]
    # valid for every point (the largest value over P, rounded up), with a small safety margin
    top = (P[:, None, :] * A[None, :, :]).sum(axis=2).max(axis=0)
    return A, snap_outward(top + 1e-9 * (1.0 + np.abs(top)), up=True)


def hull_cuts(system: SDLCS, task: Task, m: Margins, bounds: ModeBounds, lay: dict[str, Block],
              *, max_size: int = 4, max_dim: int = 7) -> tuple[sp.csr_matrix, np.ndarray, dict[str, Any]]:
    """Per-step convex-hull inequalities of the mode disjunction of each contact block.

    For a block B (see :func:`contact_blocks`) at step k, ȳ_B = h_B + L_B w + F_BB λ_B with
    w = (x̄_k, u_k, λ_{k+1} outside B).  With L_B = G W (rank factorisation), s = W w is
    the block's external input.  The feasible set of (s, λ_B, z_B) in eq. (14) lies in the
    union over the modes z_B allowed by ``bounds`` of bounded polytopes (the mode rows with
    the valid constants of ``bounds``); the facets of the convex hull of that union, lifted
    with z_B, are valid inequalities for eq. (14) -- the ideal formulation of the step's
    disjunction.  Blocks with r + |B| > ``max_dim`` are skipped.

    Returns
    -------
    A, b : sparse (m, n) and (m,)
        Rows ``A v <= b`` over the layout ``lay``.
    info : dict
        Counts and seconds.
    """
    import itertools

    t0 = time.perf_counter()
    N, nx, nu, nc = task.N, system.nx, system.nu, system.nc
    n = sum(blk.size for blk in lay.values())
    lev = mode_levels(task, m)
    fixed = bounds.fixed
    rows_i, rows_j, rows_v, rhs = [], [], [], []
    nrow = 0
    cache: dict[Any, tuple[np.ndarray, np.ndarray]] = {}
    info: dict[str, Any] = {"blocks": [], "cuts": 0, "hulls": 0}
    for B in contact_blocks(system, max_size):
        others = np.setdiff1d(np.arange(nc), B)
        G, W = block_input(system, B)                        # s = W w
        if G is None:
            log.warning("hull cuts: the input of contact block %s is nearly rank-deficient (no factorisation "
                        "L = G W exact to rounding); that block gets no hull cuts", [int(i) for i in B])
            continue
        r = G.shape[1]
        if r + B.size > max_dim:
            continue
        FB = system.F[np.ix_(B, B)]
        info["blocks"].append([int(i) for i in B])
        cols_x = lambda k: lay["x"].offset + k * nx + np.arange(nx)  # noqa: E731
        for k in range(N):
            modes = [z for z in itertools.product((0, 1), repeat=B.size)
                     if all((fixed[k, i] == -1 or fixed[k, i] == z[j]) and
                            (bounds.contact_ok[k, i] if z[j] else bounds.free_ok[k, i]) for j, i in enumerate(B))]
            if len(modes) < 2:
                continue
            lo = {key: lev[key][k, B] for key in ("lo_c", "hi_c", "lo_f")}
            lam_hi = bounds.lam_hi[k, B]
            yf = bounds.y_hi_free[k, B]
            key = (tuple(modes), tuple(np.round(np.concatenate([lo["lo_c"], lo["hi_c"], lo["lo_f"], lam_hi, yf]), 12)))
            if key not in cache:
                P = _mode_vertices(G, FB, system.h[B], lo, lam_hi, yf, modes)
                cache[key] = _hull_inequalities(P) if P.shape[0] else (np.zeros((0, r + 2 * B.size)), np.zeros(0))
                info["hulls"] += 1
            Aq, bq = cache[key]
            if not Aq.shape[0]:
                continue
            # drop single-variable rows on λ or z (bounds the model already has)
            nnz = (Aq != 0).sum(axis=1)
            keep = ~((nnz == 1) & (np.abs(Aq[:, :r]).sum(axis=1) == 0))
            Aq, bq = Aq[keep], bq[keep]
            a_s, a_l, a_z = Aq[:, :r], Aq[:, r:r + B.size], Aq[:, r + B.size:]
            # columns of w = (x_k, u_k, λ_others) and their coefficients a_s W
            wcols = np.concatenate([cols_x(k), lay["u"].offset + k * nu + np.arange(nu),
                                    lay["lam"].offset + k * nc + others])
            cw = ordered_product(a_s, W)
            cl = lay["lam"].offset + k * nc + B
            cz = lay["z"].offset + k * nc + B
            allc = np.concatenate([wcols, cl, cz])
            coef = np.hstack([cw, a_l, a_z])
            for q in range(coef.shape[0]):
                nzm = np.abs(coef[q]) > 1e-12
                rows_i.append(np.full(int(nzm.sum()), nrow))
                rows_j.append(allc[nzm])
                rows_v.append(coef[q, nzm])
                rhs.append(bq[q])
                nrow += 1
    if nrow:
        A = sp.csr_matrix((np.concatenate(rows_v), (np.concatenate(rows_i), np.concatenate(rows_j))), shape=(nrow, n))
        A.sum_duplicates()
    else:
        A = sp.csr_matrix((0, n))
    info["cuts"] = nrow
    info["time"] = time.perf_counter() - t0
    return A, np.asarray(rhs, float), info
