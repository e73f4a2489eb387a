"""Condensed fixed-mode QPs: the MIQP with its binaries fixed and the states eliminated.

With the binaries z of eq. (14) fixed and the initial state x̄_0 given, the dynamics (14b)
determine x̄_1..x̄_N from the other continuous variables w (inputs u, forces λ and any
columns a compiler appended, e.g. slacks).  :class:`CondensedQP` eliminates them once:

.. math::

    v = S_w w + S_p p + s_0, \\qquad p = (\\bar x_0, z),

so the fixed-mode problem is a small dense QP in w,

.. math::

    \\min_w \\tfrac12 w^\\top H w + (F_p p + f_0)^\\top w
    \\quad\\text{s.t.}\\quad G w \\le b_0 - G_p p,\\; lb \\le w \\le ub ,

whose matrices H and G do not depend on (x̄_0, z): between solves only the linear cost and
the right-hand sides move.  A QP backend set up once keeps its workspace and factorisations
and is re-solved with new vectors (:meth:`CondensedQP.solve`).  Rows of G with a single
non-zero are turned into bounds on that variable (the λ <= M z rows of eq. (14g) become
λ = 0 in no-contact mode), so the backends see only the coupling rows.

The backends (:data:`QP_BACKENDS`): DAQP (dual active set, dense, hot started), OSQP
(ADMM, sparse, polished), HiGHS (active set on the dense model), PIQP (proximal interior
point, dense).  Which one is the default was measured on the fixed-mode QPs of the closed
loop (``benchmarks/qp_solvers.py``, ``benchmarks/results/qp_solvers.json``):
:data:`DEFAULT_QP_BACKEND`.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import ShapeError, SolverNotAvailableError
from sdlcs.solvers.miqp import MIQP

__all__ = ["CondensedQP", "QPSolution", "QP_BACKENDS", "DEFAULT_QP_BACKEND", "qp_backend_available"]

log = logging.getLogger(__name__)

#: The dense QP backends, by name, with the pip package that provides each.
QP_BACKENDS = {"daqp": "daqp", "osqp": "osqp", "highs": "highspy", "piqp": "piqp"}

#: The backend used unless one is named: in ``benchmarks/qp_solvers.py`` on the fixed-mode
#: QPs of the three presets and the soft-landing file, the fastest at the median on three of
#: the four and at p99 on three of the four (docs/mpc.md has the exceptions), agreeing with
#: the majority verdict on every QP.
DEFAULT_QP_BACKEND = "daqp"

_BIG = 1e30


def qp_backend_available(name: str) -> bool:
    """Whether the QP backend ``name`` can be imported."""
    import importlib.util

    return name in QP_BACKENDS and importlib.util.find_spec({"highs": "highspy"}.get(name, name)) is not None


@dataclass(frozen=True)
class QPSolution:
    """One solve of a :class:`CondensedQP`.

    Attributes
    ----------
    v : ndarray or None
        The full variable vector of the MIQP (binaries and x̄_0 set exactly); None unless
        the backend reports an optimal point.
    status : str
        "optimal", "infeasible" or the backend's own word.
    iterations : int
        The backend's iteration count (active-set changes, ADMM or interior-point steps).
    seconds : float
        Wall time of the whole call (right-hand sides, backend, reconstruction).
    """

    v: np.ndarray | None
    status: str
    iterations: int
    seconds: float


class CondensedQP:
    """The MIQP ``prob`` with its binaries fixed and x̄_1..x̄_N eliminated (module docstring).

    Parameters
    ----------
    prob : MIQP
        A compiled problem whose equalities are the dynamics: one row per eliminated state
        entry, x̄ in the layout block "x" (the first nx entries being x̄_0, fixed per solve).
    backend : str
        One of :data:`QP_BACKENDS` (default :data:`DEFAULT_QP_BACKEND`).
    fixed : dict of str to bool array, optional
        Entries of layout blocks held at zero: eliminated like the states (e.g. the elastic
        slacks of the rows that must hold; ``{"slack": mask}``, or ``{"slack": True}`` for all).
    diag : dict of str to float, optional
        A quadratic weight added to H on the free entries of those blocks: the elastic QP
        prices a slack s at ρ s + ½ ρ s², strictly convex in s and, like ρ s alone, an exact
        penalty (the same slope at s = 0), which the active-set and interior-point backends
        need (a slack with a linear cost and no curvature makes them cycle).

    Raises
    ------
    ShapeError
        If the equalities are not one per eliminated state (the model cannot be condensed).
    SolverNotAvailableError
        If the backend is not installed.
    """

    def __init__(self, prob: MIQP, backend: str | None = None, fixed: dict[str, Any] | None = None,
                 diag: dict[str, float] | None = None) -> None:
        name = backend or DEFAULT_QP_BACKEND
        if name not in QP_BACKENDS:
            raise ShapeError(f"unknown QP backend {name!r}; choose one of {sorted(QP_BACKENDS)}")
        if not qp_backend_available(name):
            raise SolverNotAvailableError(f"the QP backend {name!r} is not installed: pip install {QP_BACKENDS[name]}")
        self.prob = prob
        self.backend_name = name
        n = prob.n
        xb = prob.layout["x"]
        nx = xb.shape[1]
        x0 = np.arange(xb.offset, xb.offset + nx)
        xr = np.arange(xb.offset + nx, xb.offset + xb.size)
        zc = np.flatnonzero(prob.integer)
        taken = np.zeros(n, bool)
        taken[x0] = taken[xr] = taken[zc] = True
        held = np.zeros(n, bool)
        for name_, mask in (fixed or {}).items():
            if name_ in prob.layout:
                b = prob.layout[name_]
                held[b.offset:b.offset + b.size] = np.broadcast_to(np.asarray(mask, bool), (b.size,))
        taken |= held
        wc = np.flatnonzero(~taken)
        if prob.A_eq.shape[0] != xr.size:
            raise ShapeError(f"cannot condense: {prob.A_eq.shape[0]} equalities for {xr.size} eliminated states")
        Aeq = sp.csc_matrix(prob.A_eq)
        pc = np.concatenate([x0, zc])
        # x̄_r = -E_r^{-1} (E_w w + E_p p) + E_r^{-1} b, one solve with every right-hand side
        rhs = np.hstack([Aeq[:, wc].toarray(), Aeq[:, pc].toarray(), np.asarray(prob.b_eq, float)[:, None]])
        T = _solve_states(sp.csc_matrix(Aeq[:, xr]), rhs)
        Tw, Tp, t0 = -T[:, :wc.size], -T[:, wc.size:wc.size + pc.size], T[:, -1]
        Sw = np.zeros((n, wc.size))
        Sw[xr] = Tw
        Sw[wc, np.arange(wc.size)] = 1.0
        Sp = np.zeros((n, pc.size))
        Sp[xr] = Tp
        Sp[pc, np.arange(pc.size)] = 1.0
        s0 = np.zeros(n)
        s0[xr] = t0
        P = sp.csc_matrix(prob.P)
        if diag:
            d = np.zeros(n)
            for name_, wgt in diag.items():
                if name_ in prob.layout:
                    d[prob.layout[name_].slice] = float(wgt)
            P = P + sp.diags(np.where(held, 0.0, d), format="csc")
        H = Sw.T @ (P @ Sw)
        H = 0.5 * (H + H.T)
        self.Fp = Sw.T @ (P @ Sp)
        self.f0 = Sw.T @ (P @ s0 + prob.q)
        # inequality rows, plus the finite bounds of the eliminated states as rows
        Ain = sp.csr_matrix(prob.A_in)
        G = np.asarray(Ain @ Sw)
        Gp = np.asarray(Ain @ Sp)
        b0 = np.asarray(prob.b_in, float) - Ain @ s0
        rows_G, rows_Gp, rows_b = [G], [Gp], [b0]
        for side in (1.0, -1.0):
            bnd = prob.ub[xr] if side > 0 else prob.lb[xr]
            fin = np.isfinite(bnd)
            if fin.any():
                rows_G.append(side * Tw[fin])
                rows_Gp.append(side * Tp[fin])
                rows_b.append(side * (bnd[fin] - t0[fin]))
        G, Gp, b0 = np.vstack(rows_G), np.vstack(rows_Gp), np.concatenate(rows_b)
        scale = np.maximum(np.abs(G).max(axis=1, initial=0.0), 1e-300)
        tiny = np.abs(G) <= 1e-13 * scale[:, None]
        G = np.where(tiny, 0.0, G)
        nnz = (G != 0).sum(axis=1)
        self._const = np.flatnonzero(nnz == 0)          # rows on p alone: checked, not solved
        single = np.flatnonzero(nnz == 1)
        self._single_col = np.argmax(G[single] != 0, axis=1)
        self._single_coef = G[single, self._single_col]
        self._single = single
        gen = np.flatnonzero(nnz > 1)
        self._gen = gen
        self.G = np.ascontiguousarray(G[gen])
        self.Gp, self.b0, self.Gfull = Gp, b0, G
        self.H = np.ascontiguousarray(H)
        self.Sw, self.Sp, self.s0 = Sw, Sp, s0
        self.wc, self.pc, self.x0c, self.zc = wc, pc, x0, zc
        self.nx = nx
        self.lbw = np.asarray(prob.lb[wc], float).copy()
        self.ubw = np.asarray(prob.ub[wc], float).copy()
        self.nw = wc.size
        self.n_rows = gen.size
        self._solver: Any = None
        self._setup_time = 0.0
        log.debug("condensed QP: %d variables, %d coupling rows, %d bound rows, %d constant rows (%s)",
                  self.nw, gen.size, single.size, self._const.size, name)

    # --------------------------------------------------------------------------------
    def _vectors(self, x0: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Cost, bounds and row right-hand sides for (x̄_0, z); None if a constant row fails."""
        p = np.concatenate([np.asarray(x0, float).ravel(), np.asarray(z, float).ravel()])
        f = self.Fp @ p + self.f0
        rhs = self.b0 - self.Gp @ p
        if self._const.size and np.any(rhs[self._const] < -1e-9 * np.maximum(1.0, np.abs(self.b0[self._const]))):
            return None
        lb, ub = self.lbw.copy(), self.ubw.copy()
        if self._single.size:
            val = rhs[self._single] / self._single_coef
            pos = self._single_coef > 0
            np.minimum.at(ub, self._single_col[pos], val[pos])
            np.maximum.at(lb, self._single_col[~pos], val[~pos])
        if np.any(lb > ub + 1e-9 * np.maximum(1.0, np.abs(ub))):
            return None
        ub = np.maximum(ub, lb)
        return f, lb, ub, rhs[self._gen]

    def full_point(self, w: np.ndarray, x0: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The full MIQP vector of ``w`` at (x̄_0, z), with x̄_0 and z set exactly."""
        p = np.concatenate([np.asarray(x0, float).ravel(), np.asarray(z, float).ravel()])
        v = self.Sw @ w + self.Sp @ p + self.s0
        v[self.pc] = p
        return v

    def solve(self, x0: np.ndarray, z: np.ndarray, *, time_limit: float | None = None) -> QPSolution:
        """Solve with x̄_0 = ``x0`` and the binaries fixed to ``z`` (flat or (N, nc)).

        Parameters
        ----------
        x0 : ndarray (nx,)
        z : ndarray
            One value per binary (rounded).
        time_limit : float, optional
            Seconds for the backend (DAQP, OSQP, HiGHS, PIQP all honour it).
        """
        t0 = time.perf_counter()
        zf = np.round(np.asarray(z, float).ravel())
        vec = self._vectors(x0, zf)
        if vec is None:
            return QPSolution(None, "infeasible", 0, time.perf_counter() - t0)
        f, lb, ub, bu = vec
        if self._solver is None:
            ts = time.perf_counter()
            self._solver = _BACKEND_CLASSES[self.backend_name](self.H, self.G)
            self._setup_time = time.perf_counter() - ts
        w, status, iters = self._solver.solve(f, lb, ub, bu, time_limit)
        v = None
        if w is not None:
            w = np.minimum(np.maximum(w, lb), ub)
            v = self.full_point(w, x0, zf)
        return QPSolution(v, status, iters, time.perf_counter() - t0)

    def reset_backend(self) -> None:
        """Drop the backend's workspace (warm start and factorisations); the next solve sets it up."""
        self._solver = None
        self._setup_time = 0.0

    @property
    def setup_time(self) -> float:
        """Seconds the backend spent on its one-time setup (0 before the first solve)."""
        return self._setup_time


def _solve_states(E: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray:
    """E^{-1} rhs for the square dynamics block E of the eliminated states, by a dense LU.

    The right-hand sides are dense and number in the hundreds (one per input, force and
    mode), where SuperLU's solve costs about 0.3 ms per column (0.13 s on the dual
    manipulators' twin, 120 states and 346 columns) and LAPACK's under 2 ms in all.

    Raises
    ------
    ShapeError
        If E is singular (the dynamics do not determine the states).
    """
    import scipy.linalg as sla

    Ed = E.toarray()
    fail = ShapeError("cannot condense: the dynamics do not determine the states")
    if Ed.size == 0:
        return np.zeros((0, rhs.shape[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sla.LinAlgWarning)
        lu, piv = sla.lu_factor(Ed, check_finite=False)
    d = np.abs(np.diag(lu))
    if not np.all(np.isfinite(lu)) or d.min() <= 1e-14 * max(d.max(), 1.0):
        raise fail
    T = sla.lu_solve((lu, piv), rhs, check_finite=False)
    if not np.all(np.isfinite(T)):
        raise fail
    return T


# ------------------------------------------------------------------------------------
# backends: set up once with (H, G), solved with (f, lb, ub, row upper bounds)
# ------------------------------------------------------------------------------------
def _fin(a: np.ndarray) -> np.ndarray:
    return np.clip(a, -_BIG, _BIG)


class _Daqp:
    """DAQP: a dual active-set method; workspace, factorisation of H and working set kept (``daqp.Model``).

    The condensed H is only semidefinite (a force without cost of its own has no
    curvature); DAQP's proximal-point iterations (``eps_prox``) solve such a QP exactly.  A
    ridge instead was measured as no faster once the working set is kept (closed-loop
    steps of the presets and the soft-landing file, 15 episodes each), so none is added.
    """

    def __init__(self, H: np.ndarray, G: np.ndarray) -> None:
        import daqp

        self.m = daqp.Model()
        self.H = np.ascontiguousarray(H)
        self.G = np.ascontiguousarray(G)
        self.ready = False
        self.n = H.shape[0]

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bu: np.ndarray,
              time_limit: float | None) -> tuple[np.ndarray | None, str, int]:
        upper = _fin(np.concatenate([ub, bu]))
        lower = _fin(np.concatenate([lb, np.full(bu.size, -np.inf)]))
        if self.ready:
            # no ``sense``: passing it resets the working set the last solve ended with, which
            # is where the next solve should start (the controller's QPs move little)
            flag = self.m.update(f=np.ascontiguousarray(f), bupper=upper, blower=lower)
            if flag is not None and np.ndim(flag) == 0 and int(flag) < 0:
                self.ready = False          # set the workspace up again below
        if not self.ready:
            sense = np.zeros(upper.size, dtype=np.int32)
            out = self.m.setup(self.H, np.ascontiguousarray(f), self.G, upper, lower, sense)
            flag = int(out[0] if isinstance(out, tuple) else out)
            if flag < 0:                    # e.g. bounds DAQP finds contradictory on setup
                return None, "infeasible" if flag == -1 else f"daqp_setup_{flag}", 0
            self.m.settings = {"eps_prox": 1e-8, "iter_limit": 2000, "primal_tol": 1e-9}
            self.ready = True
        if time_limit is not None:
            self.m.settings = {"time_limit": max(float(time_limit), 1e-6)}
        x, _, flag, info = self.m.solve()
        it = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        if flag >= 1:
            return np.asarray(x, float), "optimal", it
        return None, {-1: "infeasible", -3: "unbounded", -4: "iteration_limit", -6: "time_limit"}.get(int(flag), f"daqp_{flag}"), it


class _Osqp:
    """OSQP: ADMM on the sparse problem, factorisation kept, warm started and polished."""

    def __init__(self, H: np.ndarray, G: np.ndarray) -> None:
        import osqp

        self.osqp = osqp
        n = H.shape[0]
        self.P = sp.triu(sp.csc_matrix(H), format="csc")
        self.A = sp.vstack([sp.identity(n, format="csc"), sp.csc_matrix(G)], format="csc")
        self.s: Any = None

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bu: np.ndarray,
              time_limit: float | None) -> tuple[np.ndarray | None, str, int]:
        l_ = np.concatenate([lb, np.full(bu.size, -np.inf)])
        u_ = np.concatenate([ub, bu])
        if self.s is None:
            self.s = self.osqp.OSQP()
            self.s.setup(P=self.P, q=f, A=self.A, l=l_, u=u_, verbose=False, eps_abs=1e-8, eps_rel=1e-8,
                         polishing=True, max_iter=20000)
        else:
            self.s.update(q=f, l=l_, u=u_)
        if time_limit is not None:
            self.s.update_settings(time_limit=max(float(time_limit), 1e-6))
        r = self.s.solve()
        st = str(r.info.status).lower()
        if r.info.status_val in (1, 2) and r.x is not None and np.all(np.isfinite(r.x)):
            return np.asarray(r.x, float), "optimal", int(r.info.iter)
        return None, "infeasible" if "infeasible" in st else st.replace(" ", "_"), int(r.info.iter)


class _Highs:
    """HiGHS' QP active-set method on the dense condensed model; basis kept between solves."""

    def __init__(self, H: np.ndarray, G: np.ndarray) -> None:
        import highspy

        from sdlcs.solvers.highs import highs_qp

        self.hs = highspy
        n = H.shape[0]
        A = sp.csc_matrix(G)
        self.h = highs_qp(A, H, np.zeros(n), np.full(n, -np.inf), np.full(n, np.inf), np.full(A.shape[0], -np.inf),
                          np.full(A.shape[0], np.inf))
        self.n, self.m = n, A.shape[0]
        self.cols = np.arange(n, dtype=np.int32)
        self.rows = np.arange(self.m, dtype=np.int32)

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bu: np.ndarray,
              time_limit: float | None) -> tuple[np.ndarray | None, str, int]:
        inf = self.hs.kHighsInf
        h = self.h
        h.changeColsCost(self.n, self.cols, np.asarray(f, float))
        h.changeColsBounds(self.n, self.cols, np.where(np.isfinite(lb), lb, -inf), np.where(np.isfinite(ub), ub, inf))
        if self.m:
            h.changeRowsBounds(self.m, self.rows, np.full(self.m, -inf), np.where(np.isfinite(bu), bu, inf))
        if time_limit is not None:
            h.setOptionValue("time_limit", max(float(time_limit), 1e-6))
        h.run()
        st = h.getModelStatus()
        it = int(h.getInfo().qp_iteration_count)
        if st == self.hs.HighsModelStatus.kOptimal:
            return np.array(h.getSolution().col_value, float), "optimal", it
        return None, "infeasible" if st == self.hs.HighsModelStatus.kInfeasible else str(st).split(".")[-1], it


class _Piqp:
    """PIQP: a proximal interior-point method, dense; set up once, vectors updated."""

    def __init__(self, H: np.ndarray, G: np.ndarray) -> None:
        import piqp

        self.piqp = piqp
        self.H = np.asfortranarray(H)
        self.G = np.asfortranarray(G)
        self.s: Any = None

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bu: np.ndarray,
              time_limit: float | None) -> tuple[np.ndarray | None, str, int]:
        hu = np.where(np.isfinite(bu), bu, np.inf)
        hl = np.full(bu.size, -np.inf)
        if self.s is None:
            self.s = self.piqp.DenseSolver()
            self.s.settings.verbose = False
            self.s.settings.eps_abs = 1e-9
            self.s.settings.eps_rel = 1e-10
            self.s.setup(self.H, f, None, None, self.G, hl, hu, lb, ub)
        else:
            self.s.update(c=f, h_l=hl, h_u=hu, x_l=lb, x_u=ub)
        status = self.s.solve()
        it = int(self.s.result.info.iter)
        if status == self.piqp.PIQP_SOLVED:
            return np.asarray(self.s.result.x, float), "optimal", it
        return None, "infeasible" if status == self.piqp.PIQP_PRIMAL_INFEASIBLE else str(status).split(".")[-1], it


_BACKEND_CLASSES = {"daqp": _Daqp, "osqp": _Osqp, "highs": _Highs, "piqp": _Piqp}
