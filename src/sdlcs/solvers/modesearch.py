"""Fixed-mode QPs and a local search over mode sequences.

With the binaries z of eq. (14) fixed, the MIQPCC is a convex QP: the mode rows (14f)-(14i)
become linear bounds on λ and ȳ.  :class:`FixedModeQP` keeps that QP in one HiGHS instance
and re-solves it for other modes or another initial state.  The closed loop
(:mod:`sdlcs.control.closedloop`) uses it to re-plan in milliseconds; :func:`polish_modes` uses it
to improve a MIP start by moving mode switches (a local search whose every point is a
feasible plan, so its cost is a valid upper bound on the MIQP's optimum).
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import ShapeError, SolverNotAvailableError, TaskError
from sdlcs.solvers.miqp import MIQP
from sdlcs.solvers.highs import highs_qp

__all__ = ["FixedModeQP", "CondensedFixedModeQP", "fixed_mode_qp", "POLISH_QP", "solve_fixed_modes",
           "mode_neighbors", "polish_modes"]

log = logging.getLogger(__name__)


class FixedModeQP:
    """The MIQP with its binaries fixed, as a convex QP kept in one HiGHS instance.

    Only the column bounds change between solves (:meth:`solve`), so the model is built
    once.  HiGHS minimizes ½ v'Pv + q'v, the convention of :class:`~sdlcs.solvers.miqp.MIQP`.

    Parameters
    ----------
    prob : MIQP
    """

    def __init__(self, prob: MIQP) -> None:
        import highspy

        self._hs = highspy
        self.prob = prob
        A = sp.vstack([prob.A_eq, prob.A_in], format="csc")
        m_eq = prob.A_eq.shape[0]
        h = highs_qp(A, prob.P, prob.q, prob.lb, prob.ub,
                     np.concatenate([prob.b_eq, np.full(prob.A_in.shape[0], -np.inf)]),
                     np.concatenate([prob.b_eq, prob.b_in]), offset=float(prob.c))
        self.h = h
        self.m_eq = m_eq
        self._zidx = np.nonzero(prob.integer)[0].astype(np.int32)
        xo = prob.layout["x"].offset
        self._x0idx = np.arange(xo, xo + prob.layout["x"].shape[1], dtype=np.int32)

    def solve(self, x0: np.ndarray, z: np.ndarray, time_limit: float | None = None) -> tuple[np.ndarray | None, float]:
        """Solve with x̄_0 = ``x0`` and the binaries fixed to ``z`` (flat, one per binary).

        Returns
        -------
        v : ndarray or None
            The optimal point (binaries set exactly), None unless HiGHS reports optimal.
        seconds : float
        """
        h = self.h
        t0 = time.perf_counter()
        zf = np.round(np.asarray(z, float).ravel())
        x0 = np.asarray(x0, float)
        h.changeColsBounds(len(self._x0idx), self._x0idx, x0, x0)
        h.changeColsBounds(len(self._zidx), self._zidx, zf, zf)
        if time_limit is not None:
            h.setOptionValue("time_limit", float(time_limit))
        h.run()
        ok = h.getModelStatus() == self._hs.HighsModelStatus.kOptimal
        v = None
        if ok:
            v = np.array(h.getSolution().col_value, dtype=float)
            v[self._zidx] = zf
            v[self._x0idx] = x0
        return v, time.perf_counter() - t0

    def start_point(self, x0: np.ndarray, z: np.ndarray, v: np.ndarray, cost: float) -> tuple[np.ndarray, float]:
        """The point to start a solver from at the modes ``z``: ``v`` itself (already HiGHS's)."""
        return v, cost


class CondensedFixedModeQP:
    """The fixed-mode QP of :class:`FixedModeQP` on the condensed problem (states eliminated).

    The same ``solve(x0, z) -> (v, seconds)`` as :class:`FixedModeQP`, on a
    :class:`~sdlcs.solvers.condensed.CondensedQP`: a dense QP in the inputs and forces whose
    Hessian and rows do not depend on the modes, re-solved by a hot-started backend (DAQP's
    dual active set by default) with new bounds and right-hand sides.  Its points satisfy the
    dynamics exactly (the states are rebuilt from them) and the other rows to the backend's
    tolerance; :func:`polish_modes` checks its result against the MIQP's rows, as before.

    A QP that the backend does not solve is solved again by :class:`FixedModeQP` (HiGHS on
    the sparse problem), which has the last word: the condensed Hessian is only semidefinite
    (a force has no cost of its own), and on such a QP DAQP can report infeasible where a
    feasible point exists (seen on the dual manipulators at Δ = 0.5, seed 0: the start's own
    modes).  An infeasible fixed-mode QP costs HiGHS a fraction of a millisecond (its
    presolve decides most), a solved one several.

    Parameters
    ----------
    prob : MIQP
        A problem whose equalities are the dynamics (:class:`~sdlcs.solvers.condensed.CondensedQP`).
    backend : str
        A backend of :data:`sdlcs.solvers.condensed.QP_BACKENDS`.

    Raises
    ------
    ShapeError
        If ``prob`` cannot be condensed.
    SolverNotAvailableError
        If the backend is not installed.
    """

    def __init__(self, prob: MIQP, backend: str = "daqp") -> None:
        from sdlcs.solvers.condensed import CondensedQP

        self.prob = prob
        self.condensed = CondensedQP(prob, backend)
        self._x0idx = np.asarray(self.condensed.x0c, dtype=np.int32)
        self._sparse: FixedModeQP | None = None
        #: QPs solved, and of those passed on to HiGHS and solved there
        self.counts = {"qps": 0, "to_highs": 0, "solved_by_highs": 0}

    def solve(self, x0: np.ndarray, z: np.ndarray, time_limit: float | None = None) -> tuple[np.ndarray | None, float]:
        """Solve with x̄_0 = ``x0`` and the binaries fixed to ``z``; as :meth:`FixedModeQP.solve`."""
        t0 = time.perf_counter()
        self.counts["qps"] += 1
        s = self.condensed.solve(x0, z, time_limit=time_limit)
        if s.v is not None:
            return s.v, s.seconds
        if self._sparse is None:
            self._sparse = FixedModeQP(self.prob)
        left = None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1e-3)
        v, _ = self._sparse.solve(x0, z, time_limit=left)
        self.counts["to_highs"] += 1
        self.counts["solved_by_highs"] += v is not None
        return v, time.perf_counter() - t0

    def start_point(self, x0: np.ndarray, z: np.ndarray, v: np.ndarray, cost: float) -> tuple[np.ndarray, float]:
        """The point to start a solver from at the modes ``z``: HiGHS's optimum of the sparse QP
        (see :data:`POLISH_QP`), or (``v``, ``cost``) if HiGHS does not solve it or its cost is
        not within 1e-9 (relative) of ``cost``."""
        if self._sparse is None:
            self._sparse = FixedModeQP(self.prob)
        w, _ = self._sparse.solve(x0, z)
        if w is None:
            return v, cost
        c = self.prob.objective(w)
        return (w, float(c)) if c <= cost + 1e-9 * max(1.0, abs(cost)) else (v, cost)


#: The QP that :func:`polish_modes` solves unless it is given one: "daqp", the condensed
#: problem on DAQP (:class:`CondensedFixedModeQP`), or "highs", the sparse problem on HiGHS
#: (:class:`FixedModeQP`, the choice before round 8 of issue 18).  On the restarts of the dual
#: manipulators the condensed polish visits the same modes to the same costs; on the twin
#: (109 QPs) in about a third of the time (docs/solve_speed.md).  The point that a restart
#: then starts SCIP from is HiGHS's at the polished modes
#: (:meth:`CondensedFixedModeQP.start_point`): the forces cost nothing, so the optimum of a
#: fixed-mode QP is not unique, and DAQP's (an interior one) grew the twin's refined tree
#: from 22 to 140 nodes at seed 0 (86-140 at seeds 0-4, against 20-29).
POLISH_QP = "daqp"


def fixed_mode_qp(prob: MIQP, backend: str = POLISH_QP) -> FixedModeQP | CondensedFixedModeQP:
    """The fixed-mode QP of ``prob`` on ``backend`` ("highs": :class:`FixedModeQP`; a backend of
    :data:`~sdlcs.solvers.condensed.QP_BACKENDS`: :class:`CondensedFixedModeQP`).  A problem that
    cannot be condensed, or a backend that is not installed, falls back to HiGHS on the sparse
    problem (logged).

    Raises
    ------
    TaskError
        If ``backend`` is neither "highs" nor a condensed backend.
    """
    from sdlcs.solvers.condensed import QP_BACKENDS

    if backend == "highs":
        return FixedModeQP(prob)
    if backend not in QP_BACKENDS:
        raise TaskError(f"the fixed-mode QP backend must be 'highs' or one of {sorted(QP_BACKENDS)}, got {backend!r}")
    try:
        return CondensedFixedModeQP(prob, backend)
    except (ShapeError, SolverNotAvailableError) as exc:
        log.debug("fixed-mode QP on HiGHS (sparse): %s", exc)
        return FixedModeQP(prob)


def solve_fixed_modes(prob: MIQP, z: np.ndarray, x0: np.ndarray | None = None) -> tuple[np.ndarray | None, float]:
    """One-off fixed-mode QP: the MIQP ``prob`` with its binaries fixed to ``z`` (HiGHS).

    ``x0`` defaults to the bounds already in ``prob``.  Returns ``(v or None, seconds)``.
    """
    qp = FixedModeQP(prob)
    if x0 is None:
        x0 = prob.lb[qp._x0idx]
    return qp.solve(x0, z)



def _edge(col: np.ndarray, j: int, ends: bool) -> bool:
    """Whether step j of one contact's modes ``col`` is at a switch (or at the first step, or
    with ``ends`` at the last)."""
    N = col.shape[0]
    return (j == 0 or (ends and j == N - 1) or (j > 0 and col[j] != col[j - 1])
            or (j + 1 < N and col[j] != col[j + 1]))


def mode_neighbors(z: np.ndarray, ends: bool = False) -> list[np.ndarray]:
    """Mode sequences one flip away from ``z`` (N, nc) at a mode switch or at the first step.

    Flipping z[j, i] where the mode of contact i changes between j−1, j and j+1 moves that
    switch by one step (a contact phase starts or ends one step earlier or later).  With
    ``ends`` the last step counts as well: a phase that lasts to the end of the horizon may
    end one step before it.
    """
    z = np.round(np.asarray(z, float))
    N, nc = z.shape
    out, seen = [], set()
    for i in range(nc):
        col = z[:, i]
        for j in range(N):
            if not _edge(col, j, ends):
                continue
            zz = z.copy()
            zz[j, i] = 1.0 - zz[j, i]
            key = zz.tobytes()
            if key not in seen:
                seen.add(key)
                out.append(zz)
    return out


def _near_first(neighbors: list[np.ndarray], z: np.ndarray, last: tuple[int, int] | None) -> list[np.ndarray]:
    """``neighbors`` of ``z`` in the order a search that just moved at ``last`` should try them.

    After the move at step j of contact i (``last``), the flip that carries the same switch
    one step further comes first, then the other flips of contact i, nearest step first,
    then the rest in their order.  The flip that undoes the move is left out: it returns to
    the point the move improved on.  A switch that pays to move by many steps so moves at
    one QP per step, not at a scan of the neighbourhood per step.
    """
    if last is None:
        return neighbors
    j0, i0 = last
    N = z.shape[0]
    b = z[j0, i0]
    before = j0 > 0 and z[j0 - 1, i0] == b
    after = j0 + 1 < N and z[j0 + 1, i0] == b
    # the switch moved later (the flipped step joined the phase before it): carry on at j + 1;
    # earlier: at j - 1; a flip that merged two phases has no switch to carry on
    ahead = j0 + 1 if before and not after else j0 - 1 if after and not before else None
    keyed = []
    for k, zz in enumerate(neighbors):
        j, i = (int(t) for t in np.argwhere(zz != z)[0])
        if (j, i) == (j0, i0):
            continue
        if i != i0:
            keyed.append(((2, 0, k), zz))
        else:
            keyed.append(((0 if j == ahead else 1, abs(j - j0), k), zz))
    keyed.sort(key=lambda t: t[0])
    return [zz for _, zz in keyed]


def polish_modes(prob: MIQP, z: np.ndarray, *, max_steps: int = 100,
                 qp: FixedModeQP | CondensedFixedModeQP | None = None, near_first: bool = True,
                 ends: bool = True, backend: str = POLISH_QP) -> tuple[np.ndarray | None, float, int]:
    """First-improvement local search over the modes of a feasible point.

    From the modes ``z`` (N, nc), solve the fixed-mode QPs of the sequences in
    :func:`mode_neighbors` (the last step included with ``ends``) in turn and move to the
    first one that lowers the cost, then scan the new neighbourhood, until no neighbour
    improves or after ``max_steps`` moves.  After
    a move, the flip that moves the same switch on comes first, then the moved contact's
    other flips (:func:`_near_first`), so a switch that pays to move by many steps costs
    about one QP per step.  Every point visited is feasible for ``prob``, so the result is a MIP start
    whose cost bounds the optimum of eq. (14) from above; unless ``max_steps`` stops it, it
    ends at a point that no single move improves.  docs/solve_speed.md has the QP counts.

    Parameters
    ----------
    prob : MIQP
        The compiled problem (its x̄_0 bounds fix the initial state).
    z : ndarray, shape (N, nc)
        Starting modes.
    max_steps : int
        Most descent moves.
    qp : FixedModeQP or CondensedFixedModeQP, optional
        A QP of ``prob`` to reuse (default: :func:`fixed_mode_qp` on ``backend``).
    near_first : bool
        Scan the moved contact's flips first after a move (the default); False scans every
        neighbourhood in the order of :func:`mode_neighbors` (``benchmarks/polish.py``
        compares the two).
    ends : bool
        Count the last step as a switch of every contact (:func:`mode_neighbors`), so that a
        phase that lasts to the end of the horizon may end a step earlier; the default since
        round 6 of issue 18 (False: as before).  On the dual manipulators' twin the polish
        of the rollout heuristic's point then reaches the optimum (1455.966 in 109 QPs)
        instead of stopping at 1677.65 (12 QPs), and the refined tree shrinks from 49-104 to
        14-26 nodes (``benchmarks/polish.py --compare ends``, docs/solve_speed.md).
    backend : str
        The QP when ``qp`` is not given (:data:`POLISH_QP`, :func:`fixed_mode_qp`).

    Returns
    -------
    v : ndarray or None
        The best point found (None if the QP of ``z`` itself is infeasible).
    cost : float
        Its objective (inf if None).
    n_qp : int
        QPs solved.
    """
    qp = qp if qp is not None else fixed_mode_qp(prob, backend)
    x0 = prob.lb[qp._x0idx]
    z = np.round(np.asarray(z, float))
    v, _ = qp.solve(x0, z)
    n_qp = 1
    if v is None:
        return None, float("inf"), n_qp
    best = prob.objective(v)
    last: tuple[int, int] | None = None
    for _ in range(max(int(max_steps), 0)):
        moved = False
        for zz in _near_first(mode_neighbors(z, ends=ends), z, last if near_first else None):
            vv, _ = qp.solve(x0, zz)
            n_qp += 1
            if vv is None:
                continue
            cost = prob.objective(vv)
            if cost < best - 1e-9 * max(1.0, abs(best)):
                j, i = np.argwhere(zz != z)[0]
                best, z, v, moved, last = cost, zz, vv, True, (int(j), int(i))
                break
        if not moved:
            break
    return v, float(best), n_qp
