"""The stochastic discrete-time linear complementarity system (SDLCS), eq. (3).

.. math::

    x_{k+1} = A x_k + B u_k + C \\lambda_{k+1} + g + w_k, \\qquad
    0 \\le \\lambda_{k+1} \\perp y_{k+1} = D x_k + E u_k + F \\lambda_{k+1} + h + v_k \\ge 0

with :math:`w_k \\sim N(0, W)`, :math:`v_k \\sim N(0, V)` and independent Gaussian
perturbations of the entries of C, F and h with the given standard deviations.  Entries
listed together in a *shared group* are driven by one standard-normal draw (for example the
stiffness ``1/k`` that appears in two contacts); an entry of a group may move against the
draw (its sign is -1), as when one physical parameter raises some entries and lowers others.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Iterable, Sequence

import numpy as np

from sdlcs.model.validate import Axis, as_matrix, as_vector, check_nonneg, check_psd
from sdlcs.errors import ModelError, ModelTypeError, ShapeError

__all__ = ["SDLCS", "SharedEntry"]

#: One uncertain entry: ("C", i, j), ("F", i, j) or ("h", i).
SharedEntry = tuple


def _freeze(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


def _names(kind: str, given: Sequence[str] | None, n: int, prefix: str) -> tuple[str, ...]:
    if given is None:
        return tuple(f"{prefix}{i + 1}" for i in range(n))
    names = tuple(str(s) for s in given)
    if len(names) != n:
        raise ModelError(f"SDLCS: {kind} has {len(names)} names but the system has {n} {kind}; give one name each")
    if len(set(names)) != n:
        raise ModelError(f"SDLCS: {kind} names must be unique, got {names}")
    return names


@dataclass(frozen=True, eq=False)
class SDLCS:
    """An SDLCS, eq. (3) of the paper, with its uncertainty model.

    Parameters
    ----------
    A, B, C, g : array_like
        Discrete-time dynamics, shapes (nx, nx), (nx, nu), (nx, nc), (nx,).
    D, E, F, h : array_like
        Contact (complementarity) rows, shapes (nc, nx), (nc, nu), (nc, nc), (nc,).
        They are algebraic and use the *current* state, eq. (1b).
    W : array_like, optional
        Covariance of the additive state noise w_k, (nx, nx), symmetric PSD.  Default 0.
    V : array_like, optional
        Covariance of the additive contact noise v_k, (nc, nc), symmetric PSD.  Default 0.
    std_C, std_F, std_h : array_like, optional
        Standard deviation of each entry of C, F and h (same shapes), non-negative.
    shared : sequence of sequences of entries, optional
        Groups of uncertain entries driven by one standard-normal draw, each entry written
        ``("C", i, j)``, ``("F", i, j)`` or ``("h", i)``.  An entry is in at most one group.
    shared_signs : sequence of sequences of +1 or -1, optional
        One sign per entry of each shared group (default all +1): an entry with sign -1 is
        ``nominal - std * draw`` where the others are ``nominal + std * draw``.
    state_names, input_names, contact_names : sequence of str, optional
        Names used in errors, tables and plots.
    name : str
        A short name of the system.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    g: np.ndarray
    D: np.ndarray
    E: np.ndarray
    F: np.ndarray
    h: np.ndarray
    W: Any = None
    V: Any = None
    std_C: Any = None
    std_F: Any = None
    std_h: Any = None
    shared: Any = ()
    shared_signs: Any = None
    state_names: Any = None
    input_names: Any = None
    contact_names: Any = None
    name: str = "system"

    def __post_init__(self) -> None:
        where = f"SDLCS '{self.name}': "
        A = np.asarray(_as_2d("A", self.A, where))
        if A.shape[0] != A.shape[1]:
            raise ModelError(f"{where}A must be square (nx, nx), got shape {A.shape}; A maps x_k to x_(k+1)")
        nx = A.shape[0]
        B0 = _as_2d("B", self.B, where, rows=nx)
        nu = B0.shape[1]
        C0 = _as_2d("C", self.C, where, rows=nx)
        nc = C0.shape[1]
        if nx == 0 or nc == 0:
            raise ModelError(f"{where}need at least one state and one contact, got nx={nx}, nc={nc}")
        X = Axis("state", _names("states", self.state_names, nx, "x"))
        U = Axis("input", _names("inputs", self.input_names, nu, "u"))
        L = Axis("contact", _names("contacts", self.contact_names, nc, "lambda"))
        set_ = object.__setattr__
        set_(self, "A", _freeze(as_matrix("A", A, (nx, nx), where=where, axes=(X, X))))
        set_(self, "B", _freeze(as_matrix("B", B0, (nx, nu), where=where, axes=(X, U))))
        set_(self, "C", _freeze(as_matrix("C", C0, (nx, nc), where=where, axes=(X, L))))
        set_(self, "g", _freeze(as_vector("g", self.g, nx, where=where, axes=(X,))))
        set_(self, "D", _freeze(as_matrix("D", self.D, (nc, nx), where=where, axes=(L, X))))
        set_(self, "E", _freeze(as_matrix("E", self.E, (nc, nu), where=where, axes=(L, U))))
        set_(self, "F", _freeze(as_matrix("F", self.F, (nc, nc), where=where, axes=(L, L))))
        set_(self, "h", _freeze(as_vector("h", self.h, nc, where=where, axes=(L,))))
        W = np.zeros((nx, nx)) if self.W is None else as_matrix("W", self.W, (nx, nx), where=where, axes=(X, X),
                                                                fix="W is the covariance of w_k")
        V = np.zeros((nc, nc)) if self.V is None else as_matrix("V", self.V, (nc, nc), where=where, axes=(L, L),
                                                                fix="V is the covariance of v_k")
        set_(self, "W", _freeze(check_psd("W", W, where=where, axes=(X, X))))
        set_(self, "V", _freeze(check_psd("V", V, where=where, axes=(L, L))))
        for nm, ax in (("std_C", (X, L)), ("std_F", (L, L))):
            val = getattr(self, nm)
            shp = (len(ax[0]), len(ax[1]))
            arr = np.zeros(shp) if val is None else as_matrix(nm, val, shp, where=where, axes=ax,
                                                              fix=f"{nm} gives one std per entry of {nm[-1]}")
            check_nonneg(nm, arr, where=where, axes=ax)
            set_(self, nm, _freeze(arr))
        sh = np.zeros(nc) if self.std_h is None else as_vector("std_h", self.std_h, nc, where=where, axes=(L,))
        check_nonneg("std_h", sh, where=where, axes=(L,))
        set_(self, "std_h", _freeze(sh))
        set_(self, "shared", self._check_shared(self.shared, where))
        set_(self, "shared_signs", self._check_signs(self.shared_signs, where))
        set_(self, "state_names", X.names)
        set_(self, "input_names", U.names)
        set_(self, "contact_names", L.names)

    def _check_shared(self, groups: Iterable[Any], where: str) -> tuple[tuple[tuple[Any, ...], ...], ...]:
        seen: set[tuple[Any, ...]] = set()
        out = []
        if isinstance(groups, (str, bytes)) or not hasattr(groups, "__iter__"):
            raise ModelTypeError(f"{where}shared must be a list of groups of entries like [('F', 0, 0), ('F', 1, 1)]")
        for gi, group in enumerate(groups):
            entries = []
            if not hasattr(group, "__iter__") or isinstance(group, (str, bytes)):
                raise ModelTypeError(f"{where}shared group {gi} must be a list of entries like ('F', 0, 0), got {group!r}")
            for entry in group:
                if not hasattr(entry, "__iter__") or isinstance(entry, (str, bytes)):
                    raise ModelTypeError(f"{where}shared group {gi}: entry {entry!r} must look like ('F', i, j) or ('h', i)")
                e = tuple(entry)
                if not e or e[0] not in ("C", "F", "h"):
                    raise ModelError(f"{where}shared group {gi}: entry {entry!r} must start with 'C', 'F' or 'h'")
                mat = getattr(self, "std_" + e[0])
                idx = tuple(int(v) for v in e[1:])
                if len(idx) != mat.ndim or any(not 0 <= v < s for v, s in zip(idx, mat.shape)):
                    raise ModelError(f"{where}shared group {gi}: entry {entry!r} is not an index of {e[0]} with shape {mat.shape}")
                if mat[idx] == 0.0:
                    raise ModelError(f"{where}shared group {gi}: entry {entry!r} has std 0; give it a std in std_{e[0]} or drop it")
                key = (e[0], *idx)
                if key in seen:
                    raise ModelError(f"{where}shared: entry {entry!r} is in more than one group; an entry shares one draw at most")
                seen.add(key)
                entries.append(key)
            if len(entries) < 2:
                raise ModelError(f"{where}shared group {gi} has {len(entries)} entries; a group shares one draw among at least two")
            out.append(tuple(entries))
        return tuple(out)

    def _check_signs(self, signs: Any, where: str) -> tuple[tuple[float, ...], ...]:
        if signs is None:
            return tuple(tuple(1.0 for _ in g) for g in self.shared)
        try:
            out = tuple(tuple(float(v) for v in g) for g in signs)
        except (TypeError, ValueError):
            raise ModelTypeError(f"{where}shared_signs must be lists of +1 and -1, one per entry of each shared "
                                 f"group, got {signs!r}") from None
        if [len(g) for g in out] != [len(g) for g in self.shared]:
            raise ModelError(f"{where}shared_signs must give one sign per entry of each shared group: the groups have "
                             f"{[len(g) for g in self.shared]} entries, the signs {[len(g) for g in out]}")
        if any(v not in (1.0, -1.0) for g in out for v in g):
            raise ModelError(f"{where}shared_signs must be +1 or -1, got {signs!r}")
        return out

    # ------------------------------------------------------------------ sizes
    @property
    def nx(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]

    @property
    def nc(self) -> int:
        """Number of contacts (complementarity pairs)."""
        return self.C.shape[1]

    @property
    def is_stochastic_C(self) -> bool:
        """Whether any entry of C is uncertain (then Σ_Cλ of eq. (13b) is non-zero)."""
        return bool(np.any(self.std_C > 0))

    def uncertain_entries(self) -> tuple[tuple[tuple[Any, ...], ...], np.ndarray]:
        """List the independent draws of the parameter model.

        Returns
        -------
        draws : tuple of tuples of entries
            One tuple per independent standard-normal draw: a shared group, or a single entry.
        stds : ndarray
            For every entry of every draw, in the same flattened order, its std times its
            sign in the group (:attr:`shared_signs`): the change of the entry per unit draw.
        """
        in_group = {e for g in self.shared for e in g}
        draws: list[tuple[tuple[Any, ...], ...]] = list(self.shared)
        signs = [v for g in self.shared_signs for v in g]
        for mname in ("C", "F", "h"):
            std = getattr(self, "std_" + mname)
            for idx in zip(*np.nonzero(std)):
                key = (mname, *(int(v) for v in idx))
                if key not in in_group:
                    draws.append((key,))
        stds = np.array([getattr(self, "std_" + e[0])[e[1:]] for d in draws for e in d], dtype=float)
        stds[:len(signs)] *= np.asarray(signs, dtype=float)
        return tuple(draws), stds

    # ---------------------------------------------------------- constructors
    @classmethod
    def from_continuous(cls, Ac: Any, Bc: Any, Cc: Any, gc: Any, D: Any, E: Any, F: Any, h: Any, dt: float,
                        *, std_Cc: Any = None, **kwargs: Any) -> "SDLCS":
        """Discretize a continuous-time LCS by explicit Euler (Sec. V-A of the paper).

        ``A = I + dt Ac``, ``B = dt Bc``, ``C = dt Cc``, ``g = dt gc``; the contact rows
        D, E, F, h are algebraic and are not scaled.  ``std_Cc`` (the std of the entries of
        ``Cc``) is scaled by ``dt`` like C.  W, V and the other keyword arguments are taken
        as they are, in discrete time.
        """
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise ModelTypeError(f"from_continuous: dt must be a number, got {dt!r}") from None
        if not np.isfinite(dt) or dt <= 0:
            raise ModelError(f"from_continuous: dt must be a positive finite time step, got {dt!r}")
        where = f"SDLCS '{kwargs.get('name', 'system')}' (continuous): "
        Ac_ = _as_2d("Ac", Ac, where)
        nx = Ac_.shape[0]
        if Ac_.shape != (nx, nx):
            raise ModelError(f"{where}Ac must be square (nx, nx), got shape {Ac_.shape}")
        Bc_ = _as_2d("Bc", Bc, where, rows=nx)
        Cc_ = _as_2d("Cc", Cc, where, rows=nx)
        X = _axis("state", kwargs.get("state_names"), nx, "x")
        gc_ = as_vector("gc", gc, nx, where=where, axes=(X,))
        if std_Cc is not None:
            L = _axis("contact", kwargs.get("contact_names"), Cc_.shape[1], "lambda")
            kwargs["std_C"] = dt * as_matrix("std_Cc", std_Cc, Cc_.shape, where=where, axes=(X, L))
        return cls(A=np.eye(nx) + dt * Ac_, B=dt * Bc_, C=dt * Cc_, g=dt * gc_, D=D, E=E, F=F, h=h, **kwargs)

    def replace(self, **changes: Any) -> "SDLCS":
        """Return a copy with some fields changed (validated again).

        New ``shared`` groups without ``shared_signs`` get all signs +1.
        """
        if "shared" in changes and "shared_signs" not in changes:
            changes["shared_signs"] = None
        return replace(self, **changes)

    def arrays(self) -> dict[str, np.ndarray]:
        """All matrices of the system by name (for saving and hashing)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if isinstance(getattr(self, f.name), np.ndarray)}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description of the non-array fields."""
        return {"name": self.name, "nx": self.nx, "nu": self.nu, "nc": self.nc,
                "shared": [[list(e) for e in g] for g in self.shared],
                "shared_signs": [list(g) for g in self.shared_signs],
                "state_names": list(self.state_names), "input_names": list(self.input_names),
                "contact_names": list(self.contact_names)}

    def __repr__(self) -> str:
        return f"SDLCS(name={self.name!r}, nx={self.nx}, nu={self.nu}, nc={self.nc})"


def _axis(what: str, given: Any, n: int, prefix: str) -> Axis:
    """The axis of ``n`` entries named ``given`` if those are ``n`` names, else numbered (for messages only)."""
    if isinstance(given, Sequence) and not isinstance(given, str) and len(given) == n:
        return Axis(what, given)
    return Axis.numbered(what, n, prefix)


def _as_2d(name: str, value: Any, where: str, rows: int | None = None) -> np.ndarray:
    from sdlcs.model.validate import as_array

    arr = as_array(name, value, where=where)
    if arr.ndim == 1 and rows is not None and arr.size == rows:
        arr = arr.reshape(rows, 1)
    if arr.ndim == 0 and rows == 1:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ModelError(f"{where}{name} must be a 2-D matrix, got {arr.ndim}-D with shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ShapeError(f"{where}{name} must have {rows} rows (one per state, nx={rows}), got shape {arr.shape}")
    return arr
