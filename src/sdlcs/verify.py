"""Re-verification of a solver's point against the model, before it may become a plan.

The checks use the system's matrices directly, not the compiled rows, so a compiler bug
or a solver's sloppy point is caught: dynamics (14b), the initial state, the input box and
λ bounds (14d), the tightened state constraints (14e), integrality of z and the mode
conditions (14f)-(14i).  A check passes when its violation is at most ``tol · max(1, |rhs|)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sdlcs.formulations.common import Margins
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task

__all__ = ["VERIFY_TOL", "Verification", "verify_point", "model_checks", "scaled_violations"]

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


def _scaled(viol: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    return np.maximum(viol, 0.0) / np.maximum(1.0, np.abs(rhs))


def verify_point(system: SDLCS, task: Task, margins: Margins, sol: dict[str, np.ndarray], *,
                 tol: float = VERIFY_TOL, check_modes: bool = True) -> Verification:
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
    """
    x, u, lam = sol["x"], sol["u"], sol["lam"]
    D, E, F = system.D, system.E, system.F
    checks = model_checks(system, task, x, u, lam, margins.u_min, margins.u_max, margins.lambda_u)
    ineq = margins.ineq
    if len(ineq):
        lhs = np.einsum("lj,lj->l", ineq.a, x[ineq.k])
        checks["state chance constraints (14e)"] = (lhs - margins.b_tight, margins.b_tight)
    if check_modes:
        z = sol["z"]
        checks["z integrality"] = (np.abs(z - np.round(z)), np.ones_like(z))
        zc = np.round(z) >= 0.5
        y = x[:-1] @ D.T + u @ E.T + lam @ F.T + system.h
        lo = np.where(zc, margins.contact_lo, margins.free_lo)
        checks["gap lower bound (14h)"] = (lo - y, lo)
        hi = np.where(zc, margins.contact_hi, task.M)
        checks["gap upper bound (14i)"] = (y - hi, hi)
        checks["no-contact lambda = 0 (14g)"] = (np.where(zc, 0.0, lam), np.ones_like(lam))
        checks["contact lambda <= M (14g)"] = (np.where(zc, lam - task.M, 0.0), np.full_like(lam, task.M))
    viol, worst, worst_v = scaled_violations(checks)
    return Verification(ok=worst_v <= tol, tol=tol, violations=viol, worst=worst)


def model_checks(system: SDLCS, task: Task, x: np.ndarray, u: np.ndarray, lam: np.ndarray, u_min: np.ndarray,
                 u_max: np.ndarray, lambda_u: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The checks of a point that need only the model: x0, the dynamics (14b), the input box and λ bounds (14d).

    Returns, per check family, the violations and the right-hand sides they are scaled by
    (see :func:`scaled_violations`).  :func:`verify_point` adds the margins' checks; a
    loaded plan (:meth:`sdlcs.plan.Plan.load`) is held to these.
    """
    checks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    checks["initial state"] = (np.abs(x[0] - task.x0), task.x0)
    pred = x[:-1] @ system.A.T + u @ system.B.T + lam @ system.C.T + system.g
    checks["dynamics (14b)"] = (np.abs(x[1:] - pred), pred)
    checks["input box (14d)"] = (np.maximum(u_min - u, u - u_max), np.maximum(np.abs(u), 1.0))
    checks["lambda >= 0"] = (-lam, np.ones_like(lam))
    checks["lambda <= lambda_u (14d)"] = (lam - lambda_u, lambda_u + 0 * lam)
    return checks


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
