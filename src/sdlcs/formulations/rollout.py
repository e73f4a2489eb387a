"""A feasible point from a rollout of the mean LCS: the primal heuristic of the default models.

The mode rows (14f)-(14i) make the feasible set of the MIQPCC narrow where the contact is
exact or nearly so (ε small, as in the exact-contact windows of :mod:`sdlcs.control.mpc`):
a mode sequence must be one that the LCP can produce, and rounding a relaxation's modes
rarely gives one (a fractional contact moves a body without the force that would move it).
The physics gives one instead.  From an input sequence u_0..u_{N-1} (a relaxation's, for
instance SCIP's LP at a node), simulate the mean dynamics of eq. (14b),

    x̄_{k+1} = A x̄_k + B u_k + C λ_{k+1} + g,   0 <= λ_{k+1} ⟂ D x̄_k + E u_k + F λ_{k+1} + h >= 0,

with the exact LCP (:func:`lcp_one`; its gap shifted to the middle of the contact mode's gap
band [ζψ, ε − ζψ] of (14h)-(14i), so that a contact's gap lands inside that band), read each
contact's mode from its gap ȳ (contact, z = 1, where ȳ lies below the midpoint between the gap
bounds of the two modes, (14h)-(14i); a fixed mode stays fixed), and solve the fixed-mode QP of those modes
(:class:`~sdlcs.solvers.modesearch.FixedModeQP`).  The QP keeps the modes and moves the
inputs, so where the rollout meets the state rows (14e) within their margins, it returns the
cheapest plan of that mode sequence: a feasible point of eq. (14) whatever the relaxation's
quality.  Where the QP is infeasible the rollout of u = 0 is tried next, and last the
relaxation's own modes rounded (:data:`CANDIDATES`): on the dual manipulators at Δ = 0.2
(seed 4) neither rollout gives a feasible mode sequence at the root, where the rounded LP
modes do, and SCIP's search then ran 16 nodes (1.2 s) for its first point.  Where every QP
is infeasible the heuristic reports nothing.

One LCP of one state is solved in NumPy (:func:`lcp_one`: every basis, each point checked by
:func:`~sdlcs.evaluation.lcp.certify`, and the simulator's rule where there are several
solutions), not by the compiled batch solver of the Monte Carlo
evaluation: a rollout needs N small LCPs, which NumPy solves in about a millisecond each,
while the batch solver's kernels take about 7 s to compile on a fresh install (and a
single-sample call compiles other specialisations than the evaluation's).

A backend calls it through :attr:`~sdlcs.solvers.miqp.MIQP.guess` while it has no incumbent
(:mod:`sdlcs.solvers.scip`).  Measured in ``docs/solve_speed.md`` ("Round 6").
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from sdlcs.model.system import SDLCS
from sdlcs.solvers.miqp import MIQP
from sdlcs.solvers.modesearch import FixedModeQP

__all__ = ["RolloutGuess", "rollout_modes", "lcp_one", "CANDIDATES", "ENUM_MAX"]

log = logging.getLogger(__name__)

#: The mode sequences a guess tries, in turn, until one gives a feasible fixed-mode QP: the
#: rollout of the relaxation point's inputs, the rollout of no input, and the relaxation
#: point's modes rounded to the nearest (within the modes' bounds; round 8 of issue 18).
CANDIDATES = ("relaxation", "zero", "rounded")


#: The most contacts whose LCP :func:`lcp_one` enumerates (2^n bases); beyond, the compiled
#: batch solver (:func:`~sdlcs.evaluation.lcp.solve_lcp`) takes the step.
ENUM_MAX = 10


def lcp_one(F: np.ndarray, q: np.ndarray, tol: float = 1e-9) -> np.ndarray | None:
    """The solution of 0 <= λ ⟂ Fλ + q >= 0 (one small LCP) that the Monte Carlo's solver gives.

    Every active set B is tried in the order of its bit mask (λ_B solves F_BB λ_B = −q_B; the
    point must pass :func:`~sdlcs.evaluation.lcp.certify` at ``tol``), and among the
    certified points the rule of :mod:`sdlcs.evaluation.lcp` chooses: the smallest total
    force (smaller by more than ``tol * max(1, sum)``), then the lowest basis index.  So
    where F is not a P-matrix (friction) the rollout takes the branch that the simulator
    takes.  With more than :data:`ENUM_MAX` contacts the compiled solver
    (:func:`~sdlcs.evaluation.lcp.solve_lcp`) is asked instead.  None if no point is
    certified (an LCP with no solution, or singular blocks only).
    """
    from sdlcs.evaluation.lcp import LCPStatus, certify, solve_lcp

    n = q.shape[0]
    if n > ENUM_MAX:
        r = solve_lcp(F, q, tol=tol)
        return np.asarray(r.lam, float) if r.status == LCPStatus.SOLVED else None
    best: np.ndarray | None = None
    best_sum = np.inf
    for m in range(1 << n):
        B = [i for i in range(n) if m >> i & 1]
        lam = np.zeros(n)
        if B:
            try:
                lam[B] = np.linalg.solve(F[np.ix_(B, B)], -q[B])
            except np.linalg.LinAlgError:
                continue
        if not np.all(np.isfinite(lam)) or not certify(F, q, lam, tol).passed:
            continue
        lam = np.maximum(lam, 0.0)
        total = float(lam.sum())
        if best is None or total < best_sum - tol * max(1.0, best_sum):
            best, best_sum = lam, total
    return best


def rollout_modes(system: SDLCS, x0: np.ndarray, U: np.ndarray, split: np.ndarray, shift: np.ndarray,
                  z_lo: np.ndarray, z_hi: np.ndarray) -> np.ndarray | None:
    """The modes (N, nc) that the mean LCS takes from ``x0`` under the inputs ``U`` (N, nu).

    Each step solves the LCP 0 <= λ_{k+1} ⟂ ȳ_{k+1} − ``shift[k]`` >= 0 with
    ȳ_{k+1} = D x̄_k + E u_k + F λ_{k+1} + h (:func:`lcp_one`) and moves on by eq. (14b).
    Contact i at step k is in contact mode (z = 1) where ȳ_{k+1,i} lies below
    ``split[k, i]``, unless ``z_lo``/``z_hi`` (the bounds of z) fix it.  None if an LCP step
    has no certified solution or the rollout leaves the finite numbers.
    """
    N = U.shape[0]
    F = np.asarray(system.F, float)
    x = np.asarray(x0, float)
    z = np.empty((N, system.nc))
    with np.errstate(all="ignore"):
        for k in range(N):
            q = system.D @ x + system.E @ U[k] + system.h
            if not np.all(np.isfinite(q)):
                return None
            lam = lcp_one(F, q - shift[k])
            if lam is None:
                return None
            z[k] = (F @ lam + q < split[k]).astype(float)
            x = system.A @ x + system.B @ U[k] + system.C @ lam + system.g
    if not np.all(np.isfinite(x)):
        return None
    return np.clip(z, z_lo, z_hi)


class RolloutGuess:
    """:attr:`MIQP.guess` of the MIQPCC and deterministic compilers (module docstring).

    Picklable.  The fixed-mode QP is built on the first call for the problem it is given and
    kept for the next calls on the same problem, and so is the outcome of the zero-input
    candidate (it does not depend on the relaxation point).

    Parameters
    ----------
    system : SDLCS
        The system whose mean LCS the plan follows (eq. 14b).
    split : ndarray, shape (N, nc)
        Per step and contact, the gap below which the rollout's mode is contact: the midpoint
        between the lower gap bound without contact (ε + ηψ) and the upper one in contact
        (ε − ζψ); −inf where the contact band is empty (contact is then infeasible).
    shift : ndarray, shape (N, nc)
        Per step and contact, the gap that the rollout's LCP gives a contact in contact mode:
        the middle of the contact band, (ζψ + ε − ζψ)/2 = ε/2 (0 where the band is empty).
    candidates : tuple of str
        The candidates tried, in turn (default :data:`CANDIDATES`).
    """

    #: the candidates tried (an instance pickled before they were a parameter tries them all)
    candidates: tuple[str, ...] = CANDIDATES

    def __init__(self, system: SDLCS, split: np.ndarray, shift: np.ndarray,
                 candidates: tuple[str, ...] = CANDIDATES) -> None:
        self.system = system
        self.split = np.asarray(split, float)
        self.shift = np.asarray(shift, float)
        self.candidates = tuple(candidates)
        self._qp: FixedModeQP | None = None
        self._zero: tuple[np.ndarray | None] | None = None     # the zero-input candidate's outcome

    def __getstate__(self) -> dict[str, Any]:
        return {"system": self.system, "split": self.split, "shift": self.shift, "candidates": self.candidates,
                "_qp": None, "_zero": None}

    def _fixed_qp(self, prob: MIQP) -> FixedModeQP:
        if self._qp is None or self._qp.prob is not prob:
            # HiGHS at its own tolerances: at 1e-9 (below SCIP's 1e-8 on rows) its QP solver
            # ends in errors on the sliding box's windows; a point SCIP rejects is counted
            self._qp = FixedModeQP(prob)
            self._zero = None
        return self._qp

    def __call__(self, prob: MIQP, v: np.ndarray | None) -> tuple[np.ndarray | None, str]:
        """A feasible point of ``prob`` from the relaxation point ``v`` (flat; None: no relaxation).

        ``prob`` may carry more continuous columns and rows than the compiler's model (an
        elastic form's slacks, a joint allocation's shares): the QP is that of ``prob`` itself.

        Returns
        -------
        point : ndarray or None
            The fixed-mode QP's optimum (binaries exact), None if no candidate gave one or
            ``prob`` has integer columns besides its modes z.
        source : str
            Which candidate of :data:`CANDIDATES` gave it ("none" if none did).
        """
        lay = prob.layout
        N, nu = lay["u"].shape
        zs = lay["z"].slice
        if not np.array_equal(np.flatnonzero(prob.integer), np.arange(zs.start, zs.stop)):
            return None, "none"
        qp = self._fixed_qp(prob)
        x0 = prob.lb[qp._x0idx]
        z_lo = prob.lb[zs].reshape(N, -1)
        z_hi = prob.ub[zs].reshape(N, -1)
        u_lo = prob.lb[lay["u"].slice].reshape(N, nu)
        u_hi = prob.ub[lay["u"].slice].reshape(N, nu)
        for name in self.candidates:
            if name == "zero" and self._zero is not None:
                point = self._zero[0]
            elif name == "rounded":
                zv = None if v is None else np.asarray(v, float)[zs]
                if zv is None or not np.all(np.isfinite(zv)):
                    continue
                point = qp.solve(x0, np.clip(np.round(zv).reshape(N, -1), z_lo, z_hi))[0]
            else:
                if name == "relaxation":
                    if v is None:
                        continue
                    U = np.asarray(v, float)[lay["u"].slice].reshape(N, nu)
                else:
                    U = np.zeros((N, nu))
                if not np.all(np.isfinite(U)):
                    continue
                z = rollout_modes(self.system, x0, np.clip(U, u_lo, u_hi), self.split, self.shift, z_lo, z_hi)
                point = None if z is None else qp.solve(x0, z)[0]
                if name == "zero":
                    self._zero = (point,)
            if point is not None:
                log.debug("rollout guess: a feasible point from the %s inputs (cost %.6g)", name,
                          prob.objective(point))
                return point.copy(), name
        return None, "none"
