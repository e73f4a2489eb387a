"""The planning task: horizon, costs, limits, chance constraints and the risk budget Δ.

A :class:`Task` holds everything of problem (5)/(14) that is not the system itself.  Its
fields are validated on construction; :meth:`Task.check_against` validates the shapes
against an :class:`~sdlcs.model.system.SDLCS` (the compilers call it).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Iterable, Literal, Sequence

import numpy as np

from sdlcs.model.validate import Axis, as_array, as_matrix, as_vector, check_finite, check_pd, check_psd
from sdlcs.errors import ModelTypeError, TaskError
from sdlcs.model.system import SDLCS

__all__ = ["ChanceConstraint", "StateInequalities", "Task", "PSI_MODELS"]

PSI_MODELS = ("state", "param", "full", "none")
PsiModel = Literal["state", "param", "full", "none"]


def _steps(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, (str, bytes)):
        raise ModelTypeError(f"{where}steps must be a sequence of step indices such as range(0, N), got {value!r}")
    try:
        steps = tuple(int(k) for k in value)
    except TypeError:
        steps = (int(value),)
    except ValueError:
        raise ModelTypeError(f"{where}steps must be integers, got {value!r}") from None
    if not steps:
        raise TaskError(f"{where}steps is empty; give at least one step index")
    if len(set(steps)) != len(steps):
        raise TaskError(f"{where}steps has repeated indices {steps}")
    return tuple(sorted(steps))


@dataclass(frozen=True, eq=False)
class ChanceConstraint:
    """A linear state chance constraint ``Pr(lo <= a' x_k <= hi) >= 1 - share·Δ`` at each step.

    Parameters
    ----------
    a : array_like, shape (nx,)
        The row.
    lo, hi : float or None
        Lower and upper bound; one of them may be None.  A two-sided bound is two
        inequalities of eq. (9b), each with half of the share (BENCHMARKS.md, a choice).
    steps : iterable of int
        The steps k (0..N) at which it holds.
    share : float
        The risk at each step as a fraction of Δ, e.g. ``1/(4N)``, eq. (8b).
    name : str
        Used in tables, plots and errors.
    """

    a: Any
    lo: float | None = None
    hi: float | None = None
    steps: Any = (0,)
    share: float = 0.0
    name: str = "constraint"

    def __post_init__(self) -> None:
        where = f"chance constraint '{self.name}': "
        a = as_array("a", self.a, where=where).ravel()
        if a.size:
            check_finite("a", a, where=where, error=TaskError, axes=(Axis.numbered("state", a.size, "x"),))
        if a.size == 0 or not np.any(a != 0):
            raise TaskError(f"{where}a must be a non-zero finite row vector, got {a!r}")
        a.setflags(write=False)
        object.__setattr__(self, "a", a)
        if self.lo is None and self.hi is None:
            raise TaskError(f"{where}give lo, hi or both")
        for nm in ("lo", "hi"):
            v = getattr(self, nm)
            if v is not None:
                try:
                    v = float(v)
                except (TypeError, ValueError):
                    raise ModelTypeError(f"{where}{nm} must be a number, got {v!r}") from None
                if not np.isfinite(v):
                    raise TaskError(f"{where}{nm} must be finite, got {v!r}; drop the side instead")
                object.__setattr__(self, nm, v)
        if self.lo is not None and self.hi is not None and self.lo > self.hi:
            raise TaskError(f"{where}lo={self.lo} exceeds hi={self.hi}; swap them")
        object.__setattr__(self, "steps", _steps(self.steps, where))
        try:
            share = float(self.share)
        except (TypeError, ValueError):
            raise ModelTypeError(f"{where}share must be a number (a fraction of Δ), got {self.share!r}") from None
        if not np.isfinite(share) or share <= 0 or share > 1:
            raise TaskError(f"{where}share must be in (0, 1] (the risk of one step as a fraction of Δ), got {share!r}")
        object.__setattr__(self, "share", share)

    @property
    def sides(self) -> int:
        """1 for a one-sided constraint, 2 for a two-sided one."""
        return int(self.lo is not None) + int(self.hi is not None)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"a": self.a.tolist(), "lo": self.lo, "hi": self.hi, "steps": list(self.steps),
                "share": self.share, "name": self.name}


@dataclass(frozen=True)
class StateInequalities:
    """All one-sided state inequalities ``a_l' x_{k_l} <= b_l``, one entry per (row, step).

    Attributes
    ----------
    a : ndarray, shape (L, nx)
    b : ndarray, shape (L,)
    k : ndarray of int, shape (L,)
        The step of each inequality.
    share : ndarray, shape (L,)
        The risk of each inequality as a fraction of Δ (two-sided shares already halved).
    constraint : ndarray of int, shape (L,)
        Index of the :class:`ChanceConstraint` each came from.
    names : tuple of str
        One name per inequality, e.g. ``"x1 <= 0.05 @k=3"``.
    """

    a: np.ndarray
    b: np.ndarray
    k: np.ndarray
    share: np.ndarray
    constraint: np.ndarray
    names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.b.shape[0])


@dataclass(frozen=True, eq=False)
class Task:
    """A chance-constrained planning task, problem (5) of the paper.

    Parameters
    ----------
    N : int
        Horizon (number of steps), >= 1.
    x0 : array_like, shape (nx,)
        Mean of the initial state.
    Q, R : array_like
        Stage cost weights of eq. (14a): Q = Q' >= 0 (nx, nx), R = R' > 0 (nu, nu).
    delta : float
        The joint violation budget Δ in (0, 0.5], eq. (5c).
    eps : float
        The complementarity relaxation ε > 0 of eq. (12).
    M : float
        The big-M of eq. (14g)-(14i); a valid upper bound of λ and y, at least λ_u.
    lambda_u : float or array_like (nc,)
        Upper bound of λ, eq. (14d).
    lambda_wc : float or array_like (nc,), optional
        Worst-case λ used in propagation, eq. (13) (default: ``lambda_u``).
    u_min, u_max : float or array_like (nu,), optional
        Input box; ±inf (the default) means unbounded.
    constraints : sequence of ChanceConstraint
        The linear state chance constraints, eq. (9).
    Sigma0 : array_like (nx, nx), optional
        Covariance of x0 (default 0).
    psi_model : {"state", "param", "full", "none"}
        Which sources make up ψ, the std of y (BENCHMARKS.md).  "none": ψ = 0, the
        complementarity rows (14h)-(14i) hold at the mean with no margin (with a small ε, exact
        contact at the mean); the state rows keep their chance margins.  The closed loop's
        ``contact="exact"`` windows use it (:class:`sdlcs.MPC`).
    comp_share : float, optional
        Risk of each complementarity pair (k, i) as a fraction of Δ.  Default
        ``1/(2 N nc)``: Δ_1 = Δ/2 of eq. (7) split over N·nc pairs, eq. (8a).
    """

    N: int
    x0: Any
    Q: Any
    R: Any
    delta: float = 0.1
    eps: float = 1e-3
    M: float = 100.0
    lambda_u: Any = 100.0
    lambda_wc: Any = None
    u_min: Any = -np.inf
    u_max: Any = np.inf
    constraints: Sequence[ChanceConstraint] = ()
    Sigma0: Any = None
    psi_model: str = "full"
    comp_share: float | None = None

    def __post_init__(self) -> None:
        where = "Task: "
        set_ = object.__setattr__
        if isinstance(self.N, bool) or not isinstance(self.N, (int, np.integer)):
            raise ModelTypeError(f"{where}N must be an integer horizon, got {self.N!r}")
        if self.N < 1:
            raise TaskError(f"{where}the horizon N must be at least 1, got {self.N}; an empty horizon has nothing to plan")
        if self.N > 10_000:
            raise TaskError(f"{where}the horizon N={self.N} is above 10000 steps; shorten it or use a coarser dt")
        set_(self, "N", int(self.N))
        x0 = as_array("x0", self.x0, where=where).ravel()
        if x0.size == 0:
            raise TaskError(f"{where}x0 must be a non-empty finite vector, got {x0!r}")
        nx = x0.size
        X = Axis.numbered("state", nx, "x")  # a task does not know the names of its system's states
        check_finite("x0", x0, where=where, error=TaskError, axes=(X,))
        set_(self, "x0", x0)
        Q = as_matrix("Q", self.Q, (nx, nx), where=where, error=TaskError, axes=(X, X),
                      fix=f"Q must match x0, which has {nx} states; check that x0 and Q describe the same system")
        set_(self, "Q", check_psd("Q", Q, where=where, error=TaskError, axes=(X, X)))
        R = as_array("R", self.R, where=where)
        if R.ndim == 0:
            R = R.reshape(1, 1)
        elif R.ndim == 1:
            R = np.diag(R)
        if R.ndim != 2 or R.shape[0] != R.shape[1]:
            raise TaskError(f"{where}R must be a square (nu, nu) matrix, got shape {R.shape}")
        U = Axis.numbered("input", R.shape[0], "u")
        R = as_matrix("R", R, R.shape, where=where, error=TaskError, axes=(U, U))
        set_(self, "R", check_pd("R", R, where=where, error=TaskError, axes=(U, U)))
        S0 = np.zeros((nx, nx)) if self.Sigma0 is None else as_matrix("Sigma0", self.Sigma0, (nx, nx), where=where,
                                                                      error=TaskError, axes=(X, X))
        set_(self, "Sigma0", check_psd("Sigma0", S0, where=where, error=TaskError, axes=(X, X)))
        for nm in ("delta", "eps", "M"):
            v = getattr(self, nm)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ModelTypeError(f"{where}{nm} must be a number, got {getattr(self, nm)!r}") from None
            if not np.isfinite(v):
                raise TaskError(f"{where}{nm} must be finite, got {v!r}")
            set_(self, nm, v)
        if not 0.0 < self.delta <= 0.5:
            raise TaskError(f"{where}Δ (delta) must be in (0, 0.5] (eq. (5c)), got {self.delta!r}")
        if self.eps <= 0:
            raise TaskError(f"{where}ε (eps) must be positive (eq. (12) needs a relaxation), got {self.eps!r}")
        if self.M <= 0:
            raise TaskError(f"{where}M must be positive, got {self.M!r}")
        if self.psi_model not in PSI_MODELS:
            raise TaskError(f"{where}psi_model must be one of {PSI_MODELS}, got {self.psi_model!r}")
        cons = tuple(self.constraints)
        for c in cons:
            if not isinstance(c, ChanceConstraint):
                raise ModelTypeError(f"{where}constraints must be ChanceConstraint values, got {type(c).__name__}")
            if c.a.size != nx:
                raise TaskError(f"{where}chance constraint '{c.name}' has a row of length {c.a.size}, but x0 has {nx} states")
            if c.steps[-1] > self.N or c.steps[0] < 0:
                raise TaskError(f"{where}chance constraint '{c.name}' uses steps {c.steps[0]}..{c.steps[-1]}, outside 0..N={self.N}")
        set_(self, "constraints", cons)
        if self.comp_share is not None:
            try:
                cs = float(self.comp_share)
            except (TypeError, ValueError):
                raise ModelTypeError(f"{where}comp_share must be a number (a fraction of Δ), got {self.comp_share!r}") from None
            if not np.isfinite(cs) or not 0 < cs <= 1:
                raise TaskError(f"{where}comp_share must be in (0, 1], got {self.comp_share!r}")
            set_(self, "comp_share", cs)

    # --------------------------------------------------------------- binding
    @property
    def nx(self) -> int:
        """Number of states (from x0)."""
        return int(self.x0.size)

    def bounds(self, system: SDLCS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(u_min, u_max, lambda_u, lambda_wc)`` as vectors sized for ``system``."""
        where = "Task: "
        nu, nc = system.nu, system.nc
        U, L = (Axis("input", system.input_names),), (Axis("contact", system.contact_names),)
        u_min = as_vector("u_min", self.u_min, nu, where=where, error=TaskError, axes=U, allow_inf=True)
        u_max = as_vector("u_max", self.u_max, nu, where=where, error=TaskError, axes=U, allow_inf=True)
        if np.any(u_min > u_max):
            i = int(np.argmax(u_min > u_max))
            raise TaskError(f"{where}u_min[{i}]={u_min[i]} exceeds u_max[{i}]={u_max[i]}; the input box is empty")
        lam_u = as_vector("lambda_u", self.lambda_u, nc, where=where, error=TaskError, axes=L)
        if np.any(lam_u <= 0):
            raise TaskError(f"{where}lambda_u must be positive, got {lam_u}")
        lam_wc = lam_u if self.lambda_wc is None else as_vector("lambda_wc", self.lambda_wc, nc, where=where,
                                                                error=TaskError, axes=L)
        if np.any(lam_wc < 0):
            raise TaskError(f"{where}lambda_wc must be non-negative, got {lam_wc}")
        return u_min, u_max, lam_u, lam_wc

    def check_against(self, system: SDLCS) -> None:
        """Validate the task against ``system``: dimensions and M >= λ_u.

        Raises
        ------
        TaskError
            Naming the field, the expected and actual size, and the fix.
        """
        if self.nx != system.nx:
            raise TaskError(f"Task: x0 has {self.nx} entries but system '{system.name}' has nx={system.nx} states; give one per state")
        if self.R.shape != (system.nu, system.nu):
            raise TaskError(f"Task: R must have shape {(system.nu, system.nu)} for nu={system.nu} inputs, got {self.R.shape}")
        _, _, lam_u, _ = self.bounds(system)
        if np.any(lam_u > self.M):
            i = int(np.argmax(lam_u > self.M))
            raise TaskError(f"Task: M={self.M} is smaller than lambda_u[{i}]={lam_u[i]}; the big-M of eq. (14g) must bound λ, raise M or lower lambda_u")

    def theta(self, system: SDLCS) -> float:
        """Risk θ of one complementarity pair (k, i), eq. (10): ``comp_share · Δ``."""
        share = self.comp_share if self.comp_share is not None else 1.0 / (2 * self.N * system.nc)
        return share * self.delta

    def inequalities(self) -> StateInequalities:
        """Expand the chance constraints into one-sided inequalities per step, eq. (9)."""
        a_rows, b, k, share, src, names = [], [], [], [], [], []
        for ci, c in enumerate(self.constraints):
            sides = []
            if c.hi is not None:
                sides.append((c.a, c.hi, f"{c.name} <= {c.hi:g}"))
            if c.lo is not None:
                sides.append((-c.a, -c.lo, f"{c.name} >= {c.lo:g}"))
            for row, rhs, label in sides:
                for kk in c.steps:
                    a_rows.append(row)
                    b.append(rhs)
                    k.append(kk)
                    share.append(c.share / c.sides)
                    src.append(ci)
                    names.append(f"{label} @k={kk}")
        nx = self.nx
        return StateInequalities(
            a=np.array(a_rows, dtype=float).reshape(-1, nx), b=np.array(b, dtype=float),
            k=np.array(k, dtype=int), share=np.array(share, dtype=float),
            constraint=np.array(src, dtype=int), names=tuple(names))

    def total_risk(self, system: SDLCS) -> float:
        """Σ of all individual risks (state and complementarity) as a multiple of Δ.

        Boole's inequality guarantees the joint constraint (5c) when this is at most 1.
        """
        ineq = self.inequalities()
        return float(ineq.share.sum() + self.theta(system) / self.delta * self.N * system.nc)

    # -------------------------------------------------------------- helpers
    def with_delta(self, delta: float) -> "Task":
        """A copy with another Δ."""
        return replace(self, delta=delta)

    def replace(self, **changes: Any) -> "Task":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (arrays as lists)."""
        def conv(v: Any) -> Any:
            if isinstance(v, np.ndarray):
                return [conv(x) for x in v] if v.ndim > 1 else [conv(float(x)) for x in v]
            if isinstance(v, float) and not np.isfinite(v):
                return "inf" if v > 0 else "-inf"
            return v
        out = {nm: conv(getattr(self, nm)) for nm in ("N", "x0", "Q", "R", "delta", "eps", "M", "Sigma0", "psi_model", "comp_share")}
        for nm in ("lambda_u", "lambda_wc", "u_min", "u_max"):
            v = getattr(self, nm)
            out[nm] = None if v is None else conv(np.asarray(v, dtype=float)) if np.ndim(v) else conv(float(v))
        out["constraints"] = [c.to_dict() for c in self.constraints]
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Task":
        """Inverse of :meth:`to_dict`."""
        def back(v: Any) -> Any:
            if isinstance(v, str) and v in ("inf", "-inf"):
                return float(v)
            if isinstance(v, list):
                return np.array([back(x) for x in v], dtype=float)
            return v
        kw = {k: back(v) for k, v in d.items() if k != "constraints"}
        kw["constraints"] = tuple(ChanceConstraint(**c) for c in d.get("constraints", []))
        return cls(**kw)
