"""Re-verification of a solver's point against the model, before it may become a plan.

The checks use the system's matrices directly, not the compiled rows, so a compiler bug
or a solver's sloppy point is caught (in one compiled pass,
:func:`sdlcs.evaluation.kernels.verify_kernel`, a few microseconds: the MPC verifies every
re-plan within its deadline): dynamics (14b), the initial state, the input box and
λ bounds (14d), the tightened state constraints (14e), integrality of z and the mode
conditions (14f)-(14i).  A check passes when its violation is at most ``tol · max(1, |rhs|)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sdlcs.formulations.common import Margins
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task

__all__ = ["VERIFY_TOL", "Verification", "verify_point", "PointVerifier", "model_checks", "scaled_violations"]

#: Default tolerance of re-verification (absolute, scaled by max(1, |right-hand side|)).
VERIFY_TOL = 1e-6


@dataclass(frozen=True)
class Verification:
    """Result of :func:`verify_point`.

    Attributes
    ----------
    ok : bool
    tol : float
    violations : dict of str to float
        The largest scaled violation of each family (0 where satisfied).
    worst : str
        The family with the largest violation, with its location.
    """

    ok: bool
    tol: float
    violations: dict[str, float] = field(default_factory=dict)
    worst: str = ""


class PointVerifier:
    """:func:`verify_point` for many points of one model: the model's arrays prepared once.

    The MPC verifies every re-plan from a new measured state (``x0``) and, for an elastic
    point, with the bounds its slack loosened (``b_tight``); both are arguments of
    :meth:`__call__`, so the preparation is shared.
    """

    def __init__(self, system: SDLCS, task: Task, margins: Margins, *, tol: float = VERIFY_TOL,
                 check_modes: bool = True) -> None:
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        N, nc, nx, nu = task.N, system.nc, system.nx, system.nu
        ineq = margins.ineq
        self.tol, self.check_modes, self.N, self.nc = float(tol), bool(check_modes), N, nc
        self.x0 = f64(task.x0)
        self.mats = tuple(f64(m) for m in (system.A, system.B, system.C, system.g, system.D, system.E, system.F,
                                           system.h))
        self.box = (f64(np.broadcast_to(margins.u_min, (nu,))), f64(np.broadcast_to(margins.u_max, (nu,))),
                    f64(np.broadcast_to(margins.lambda_u, (nc,))))
        self.rows = (f64(ineq.a.reshape(-1, nx)), np.ascontiguousarray(ineq.k, dtype=np.int64))
        self.b_tight = f64(margins.b_tight)
        self.modes = (f64(np.broadcast_to(margins.contact_lo, (N, nc))),
                      f64(np.broadcast_to(margins.contact_hi, (N, nc))),
                      f64(np.broadcast_to(margins.free_lo, (N, nc))))
        self.M = float(task.M)
        self.L = len(ineq)
        self.shapes = {"initial state": (nx,), "dynamics (14b)": (N, nx), "input box (14d)": (N, nu),
                       "state chance constraints (14e)": (self.L,)}

    def __call__(self, sol: dict[str, np.ndarray], x0: np.ndarray | None = None,
                 b_tight: np.ndarray | None = None) -> Verification:
        """Verify ``sol`` (from ``x0``, against the right-hand sides ``b_tight`` if given)."""
        from sdlcs.evaluation.kernels import VERIFY_FAMILIES, verify_kernel

        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        N, nc = self.N, self.nc
        z = f64(sol["z"]) if self.check_modes else np.zeros((N, nc))
        out_max = np.zeros(len(VERIFY_FAMILIES))
        out_arg = np.zeros(len(VERIFY_FAMILIES), dtype=np.int64)
        verify_kernel(f64(sol["x"]), f64(sol["u"]), f64(sol["lam"]), z, self.x0 if x0 is None else f64(x0),
                      *self.mats, *self.box, *self.rows, self.b_tight if b_tight is None else f64(b_tight),
                      *self.modes, self.M, self.check_modes, out_max, out_arg)
        viol: dict[str, float] = {}
        worst, worst_v = "", 0.0
        for f, name in enumerate(VERIFY_FAMILIES):
            if (name == "state chance constraints (14e)" and not self.L) or (not self.check_modes and f >= 6):
                continue
            m = float(out_max[f])
            viol[name] = m
            if m > worst_v:
                idx = np.unravel_index(int(out_arg[f]), self.shapes.get(name, (N, nc)))
                worst, worst_v = f"{name} at index {tuple(int(i) for i in idx)}: {m:.3g}", m
        return Verification(ok=worst_v <= self.tol, tol=self.tol, violations=viol, worst=worst)


def verify_point(system: SDLCS, task: Task, margins: Margins, sol: dict[str, np.ndarray], *,
                 tol: float = VERIFY_TOL, check_modes: bool = True, x0: np.ndarray | None = None) -> Verification:
    """Check a solution ``{"x", "u", "lam", "z"}`` against the model.

    Parameters
    ----------
    system, task, margins
        What the point was planned for; ``margins`` carries ψ, ζ, η and the tightening.
    sol : dict
        ``x`` (N+1, nx), ``u`` (N, nu), ``lam`` (N, nc), ``z`` (N, nc) with 1 = contact.
    tol : float
        Tolerance (see the module docstring).
    check_modes : bool
        Check the binary-mode conditions (off for methods without modes).
    x0 : ndarray (nx,), optional
        The initial state the point must start from (default ``task.x0``).
    """
    return PointVerifier(system, task, margins, tol=tol, check_modes=check_modes)(sol, x0=x0)


def model_checks(system: SDLCS, task: Task, x: np.ndarray, u: np.ndarray, lam: np.ndarray, u_min: np.ndarray,
                 u_max: np.ndarray, lambda_u: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The checks of a point that need only the model: x0, the dynamics (14b), the input box and λ bounds (14d).

    Returns, per check family, the violations and the right-hand sides they are scaled by
    (see :func:`scaled_violations`).  A loaded plan (:meth:`sdlcs.plan.Plan.load`) is held to
    these.  They are the first five families of :func:`verify_point`'s compiled pass, written in
    NumPy so that loading a plan needs no numba compile (about 2 s on a cold cache, which a
    first ``sdlcs evaluate`` would pay); ``tests/test_miqpcc.py`` checks that both give the same
    scaled violations.
    """
    checks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    checks["initial state"] = (np.abs(x[0] - task.x0), task.x0)
    pred = x[:-1] @ system.A.T + u @ system.B.T + lam @ system.C.T + system.g
    checks["dynamics (14b)"] = (np.abs(x[1:] - pred), pred)
    checks["input box (14d)"] = (np.maximum(u_min - u, u - u_max), np.maximum(np.abs(u), 1.0))
    checks["lambda >= 0"] = (-lam, np.ones_like(lam))
    checks["lambda <= lambda_u (14d)"] = (lam - lambda_u, lambda_u + 0 * lam)
    return checks


def _scaled(viol: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    return np.maximum(viol, 0.0) / np.maximum(1.0, np.abs(rhs))


def scaled_violations(checks: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[dict[str, float], str, float]:
    """The largest scaled violation ``max(v, 0) / max(1, |rhs|)`` of each family, and the worst with its index."""
    viol: dict[str, float] = {}
    worst, worst_v = "", 0.0
    for name, (v, rhs) in checks.items():
        s = _scaled(np.asarray(v, dtype=float), np.broadcast_to(np.asarray(rhs, dtype=float), np.shape(v)))
        if not np.all(np.isfinite(v)):
            s = np.where(np.isfinite(s), s, np.inf)
        m = float(s.max(initial=0.0))
        viol[name] = m
        if m > worst_v:
            idx = np.unravel_index(int(np.argmax(s)), s.shape) if s.size else ()
            worst, worst_v = f"{name} at index {tuple(int(i) for i in idx)}: {m:.3g}", m
    return viol, worst, worst_v
