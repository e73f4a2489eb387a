"""The one validation layer of every array a user gives: shape, finite entries, symmetry, definiteness.

:mod:`sdlcs.model.system` (:class:`~sdlcs.model.system.SDLCS`), :mod:`sdlcs.model.task`
(:class:`~sdlcs.model.task.Task`) and the system-file loader (:mod:`sdlcs.io.files`) all
check their arrays with these functions, so a matrix is accepted or refused the same way
whichever way it came in, with the same message.

Messages
    Every message reads ``"<where><name>: <what is wrong>; <how to fix it>"``, one line.
    ``where`` is a prefix such as ``"SDLCS 'cartpole': "`` or ``"robot.toml: "``, ``name``
    the array (``"W"``, ``"system.uncertainty.W"``).  Given the :class:`Axis` of each
    dimension, a message names a bad entry by the names of its row and column
    (``W[position, velocity]``) and says what each row and column stands for
    (``2 rows (one per state: position, velocity)``); without axes an entry is named by
    its 0-based index (``W[0, 1]``).  The error class is a parameter: a wrong shape raises
    ``error`` (default :class:`~sdlcs.errors.ShapeError`), a bad entry raises ``error``
    too, except that a :class:`~sdlcs.errors.ShapeError` becomes a
    :class:`~sdlcs.errors.ModelError` for entries (the shape was right).

Tolerances (relative to the largest entry, so they do not depend on the units)
    Symmetric
        ``max |M - M'| <= SYMMETRY_TOL · max |M|`` with :data:`SYMMETRY_TOL` = 1e-9.
        A symmetric matrix is returned symmetrized, ``(M + M')/2``.
    Positive semidefinite
        ``λ_min((M + M')/2) >= -PSD_TOL · max |M|`` with :data:`PSD_TOL` = 1e-10.
    Positive definite
        ``λ_min((M + M')/2) > PSD_TOL · max |M|``: an eigenvalue within
        ``PSD_TOL · max |M|`` of 0 counts as 0 either way (it is round-off, or a weight
        too small to matter next to the others).

    The eigenvalues are computed of ``M / max |M|``, so any finite matrix can be
    checked; a zero matrix is PSD and not PD.

Magnitude
    The checks of finite entries take an optional ``max_abs``; the file loader refuses
    entries above 1e100 in size (``MAX_MAGNITUDE`` of :mod:`sdlcs.io.files`), the
    Python constructors take any finite number.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np

from sdlcs.errors import ModelError, ModelTypeError, ShapeError, TaskError

__all__ = ["Axis", "SYMMETRY_TOL", "PSD_TOL", "as_array", "as_vector", "as_matrix", "check_finite",
           "check_symmetric", "check_psd", "check_pd", "check_nonneg", "check_type", "describe_shape", "SEED_MAX", "check_seed"]

#: Largest asymmetry ``max |M - M'|`` of a symmetric matrix, relative to ``max |M|``.
SYMMETRY_TOL = 1e-9
#: Eigenvalues within this much of 0, relative to ``max |M|``, count as 0 (PSD and PD checks).
PSD_TOL = 1e-10


@dataclass(frozen=True)
class Axis:
    """One dimension of an array, for messages: what an index stands for, and the names of the indices.

    Parameters
    ----------
    what : str
        What one index is, e.g. ``"state"``, ``"input"``, ``"contact"``.
    names : sequence of str
        One name per index, e.g. the state names; its length is the size of the dimension.

    Examples
    --------
    >>> Axis("state", ["position", "velocity"]).describe()
    'one per state: position, velocity'
    """

    what: str
    names: Sequence[str]

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(str(s) for s in self.names))  # stored as a tuple

    @classmethod
    def numbered(cls, what: str, n: int, prefix: str) -> "Axis":
        """An axis of ``n`` indices named ``<prefix>1 .. <prefix>n`` (the default names of states, inputs, ...)."""
        return cls(what, tuple(f"{prefix}{i + 1}" for i in range(n)))

    def __len__(self) -> int:
        return len(self.names)

    def describe(self) -> str:
        """``"one per state: position, velocity"`` (at most six names shown), or ``"no states"``."""
        shown = ", ".join(self.names[:6]) + (", ..." if len(self.names) > 6 else "")
        return f"one per {self.what}: {shown}" if self.names else f"no {self.what}s"


def describe_shape(arr: np.ndarray) -> str:
    """What an array looks like, for messages: ``"a number"``, ``"a list of 3 numbers"``, ``"a 2×3 matrix"``."""
    if arr.ndim == 0:
        return "a number"
    if arr.ndim == 1:
        return f"a list of {arr.shape[0]} numbers"
    if arr.ndim == 2:
        return f"a {arr.shape[0]}×{arr.shape[1]} matrix"
    return f"an array of shape {arr.shape}"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _label(name: str, idx: tuple[int, ...], axes: Sequence[Axis] | None) -> str:
    """``W[position, velocity]`` for the entry ``idx`` of ``name`` (``W[0, 1]`` without axes)."""
    if not idx:
        return name
    if axes is None:
        return f"{name}[{', '.join(str(i) for i in idx)}]"
    return f"{name}[{', '.join(axes[d].names[i] for d, i in enumerate(idx))}]"


def _entry_error(error: type[Exception]) -> type[Exception]:
    """The class for a bad entry of an array whose shape errors are ``error``."""
    return ModelError if error is ShapeError else error


def as_array(name: str, value: Any, *, where: str = "") -> np.ndarray:
    """Convert ``value`` to a float64 array or raise :class:`ModelTypeError` naming ``name``."""
    if isinstance(value, (str, bytes)):
        raise ModelTypeError(f"{where}{name}: expected a number or an array of numbers, got the string {value!r}")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelTypeError(
            f"{where}{name}: expected a number or an array of numbers, got {type(value).__name__} ({exc})"
        ) from None
    return arr


def check_finite(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError,
                 axes: Sequence[Axis] | None = None, allow_inf: bool = False, max_abs: float | None = None) -> None:
    """Raise ``error`` unless every entry is a finite number (or ±inf where ``allow_inf``).

    Parameters
    ----------
    name : str
        The array, for the message.
    arr : ndarray
    where : str
        Prefix of the message.
    error : type of Exception
    axes : sequence of Axis, optional
        One per dimension, to name the bad entry (``D[wall, velocity]``).
    allow_inf : bool
        Accept ±inf (bounds); NaN is refused anyway.
    max_abs : float, optional
        Refuse finite entries larger than this in size.
    """
    arr = np.asarray(arr, dtype=float)
    bad = np.isnan(arr)
    if not allow_inf:
        bad |= np.isinf(arr)
    if max_abs is not None:
        bad |= np.isfinite(arr) & (np.abs(arr) > max_abs)
    if not bad.any():
        return
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    v = float(arr[idx])
    if np.isnan(v):
        why = "every entry must be a number" + (" or ±inf" if allow_inf else " (no NaN)")
    elif np.isinf(v):
        why = "every entry must be a finite number (no ±inf)"
    else:
        why = f"entries larger than {max_abs:g} in size are refused (check the units)"
    raise error(f"{where}{_label(name, idx, axes)}: is {v!r}; {why}")


def as_matrix(name: str, value: Any, shape: tuple[int, int], *, where: str = "", fix: str = "",
              error: type[Exception] = ShapeError, axes: Sequence[Axis] | None = None,
              scalar: Literal["fill", "identity"] | None = None, max_abs: float | None = None) -> np.ndarray:
    """Return ``value`` as a float matrix of exactly ``shape`` with finite entries.

    A length-n list is accepted for an (n, 1) or (1, n) matrix.  What a number means
    depends on ``scalar``: by default it is accepted only for a (1, 1) matrix; ``"fill"``
    puts it in every entry; ``"identity"`` makes it c·I and a list of n numbers the
    diagonal (covariances and weights in files).

    Parameters
    ----------
    name : str
        The array, for messages.
    value : array_like
    shape : (int, int)
    where : str
        Prefix of the messages.
    fix : str
        Appended to the message of a wrong shape.
    error : type of Exception
        For a wrong shape; a bad entry raises :class:`ModelError` if this is
        :class:`ShapeError`, else ``error``.
    axes : (Axis, Axis), optional
        The rows and columns, for messages; their lengths must be ``shape``.
    scalar : {None, "fill", "identity"}
    max_abs : float, optional
        Refuse finite entries larger than this in size.

    Raises
    ------
    ModelTypeError
        If ``value`` is not numbers.
    """
    arr = as_array(name, value, where=where)
    r, c = shape
    if arr.ndim == 0:
        if scalar == "identity" and r == c:
            arr = np.diag(np.full(r, float(arr)))  # not c * eye: inf * 0 would put NaN off the diagonal
        elif scalar == "fill" or shape == (1, 1):
            arr = np.full(shape, float(arr))
    elif arr.ndim == 1:
        if scalar == "identity" and r == c and arr.size == r:
            arr = np.diag(arr)
        elif 1 in shape and arr.size == r * c:
            arr = arr.reshape(shape)
    if arr.shape != shape:
        alt = " (or a number c for c·I, or a list for the diagonal)" if scalar == "identity" else ""
        parts = (f": {_plural(r, 'row')} ({axes[0].describe()}) and {_plural(c, 'column')} ({axes[1].describe()})"
                 if axes is not None else "")
        hint = f"; {fix.rstrip('.')}" if fix else ""
        raise error(f"{where}{name}: must be {r}×{c}{alt}{parts}; got {describe_shape(arr)}{hint}")
    check_finite(name, arr, where=where, error=_entry_error(error), axes=axes, max_abs=max_abs)
    return arr


def as_vector(name: str, value: Any, n: int, *, where: str = "", fix: str = "", error: type[Exception] = ShapeError,
              axes: Sequence[Axis] | None = None, allow_inf: bool = False,
              max_abs: float | None = None) -> np.ndarray:
    """Return ``value`` as a float vector of length ``n``; a number is put in every entry.

    An (n, 1) or (1, n) matrix is accepted too.  The parameters are those of
    :func:`as_matrix`, with ``axes`` a one-element sequence and ``allow_inf`` to accept ±inf
    (bounds).
    """
    arr = as_array(name, value, where=where)
    entry_error = _entry_error(error)
    if arr.ndim == 0:
        check_finite(name, arr, where=where, error=entry_error, allow_inf=allow_inf, max_abs=max_abs)
        return np.full(n, float(arr))
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.shape != (n,):
        names = f" ({axes[0].describe()})" if axes is not None else ""
        hint = f"; {fix.rstrip('.')}" if fix else ""
        raise error(f"{where}{name}: must be a list of {n} numbers{names} or one number; got {describe_shape(arr)}"
                    f"{hint}")
    check_finite(name, arr, where=where, error=entry_error, axes=axes, allow_inf=allow_inf, max_abs=max_abs)
    return arr


def _square(name: str, arr: Any, where: str, error: type[Exception], axes: Sequence[Axis] | None) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise error(f"{where}{name}: must be a square matrix; got {describe_shape(arr)}")
    check_finite(name, arr, where=where, error=error, axes=axes)
    return arr


def _symmetric(name: str, arr: np.ndarray, where: str, error: type[Exception],
               axes: Sequence[Axis] | None) -> tuple[np.ndarray, float]:
    """Check symmetry; return the symmetrized matrix and ``max |M|``."""
    scale = float(np.abs(arr).max(initial=0.0))
    if scale == 0.0:
        return arr.copy(), scale
    asym = np.abs(arr / scale - arr.T / scale)
    if float(asym.max()) > SYMMETRY_TOL:
        i, j = (int(v) for v in np.unravel_index(np.argmax(asym), arr.shape))
        raise error(f"{where}{name}: must be symmetric, but {_label(name, (i, j), axes)} = {float(arr[i, j])!r} and "
                    f"{_label(name, (j, i), axes)} = {float(arr[j, i])!r}; a covariance or weight is symmetric "
                    "(use (M + M')/2 or fix the entry)")
    if np.array_equal(arr, arr.T):
        return arr.copy(), scale
    with np.errstate(over="ignore"):
        sym = 0.5 * (arr + arr.T)
    if not np.isfinite(sym).all():  # entries near the largest float: halve first
        sym = 0.5 * arr + 0.5 * arr.T
    return sym, scale


def _smallest_eigenvalue(name: str, sym: np.ndarray, scale: float, where: str, error: type[Exception]) -> float:
    s = sym / scale
    try:
        return float(np.linalg.eigvalsh(s).min()) * scale
    except np.linalg.LinAlgError:
        raise error(f"{where}{name}: its eigenvalues cannot be computed; check the entries") from None


def check_symmetric(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError,
                    axes: Sequence[Axis] | None = None) -> None:
    """Raise ``error`` unless ``arr`` is a finite square matrix, symmetric to :data:`SYMMETRY_TOL`."""
    _symmetric(name, _square(name, arr, where, error, axes), where, error, axes)


def _psd(name: str, arr: np.ndarray, where: str, error: type[Exception],
         axes: Sequence[Axis] | None) -> tuple[np.ndarray, float, float]:
    """Check symmetric PSD; return the symmetrized matrix, ``max |M|`` and λ_min (0 for a zero matrix)."""
    sym, scale = _symmetric(name, _square(name, arr, where, error, axes), where, error, axes)
    if scale == 0.0:
        return sym, scale, 0.0
    lam = _smallest_eigenvalue(name, sym, scale, where, error)
    if lam < -PSD_TOL * scale:
        raise error(f"{where}{name}: must be positive semidefinite, but its smallest eigenvalue is {lam:.3g}; a "
                    "covariance or cost weight cannot have negative eigenvalues (check the signs of the "
                    "off-diagonal entries)")
    return sym, scale, lam


def check_psd(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError,
              axes: Sequence[Axis] | None = None) -> np.ndarray:
    """Raise ``error`` unless ``arr`` is symmetric positive semidefinite; return ``(M + M')/2``.

    See the module's docstring for the tolerances; ``axes`` name the entries in messages.
    """
    return _psd(name, arr, where, error, axes)[0]


def check_pd(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError,
             axes: Sequence[Axis] | None = None) -> np.ndarray:
    """Raise ``error`` unless ``arr`` is symmetric positive definite (an input weight R); return ``(M + M')/2``.

    See the module's docstring for the tolerances; ``axes`` name the entries in messages.
    """
    sym, scale, lam = _psd(name, arr, where, error, axes)
    if not sym.size:
        return sym
    what = "must be positive definite (eq. (14): R = R' > 0), but"
    if scale == 0.0:
        raise error(f"{where}{name}: {what} it is zero; give every input a positive weight")
    if lam <= PSD_TOL * scale:
        small = (f", not above {PSD_TOL:g} times its largest entry {scale:.3g}, so it counts as 0" if lam > 0
                 else "")
        raise error(f"{where}{name}: {what} its smallest eigenvalue is {lam:.3g}{small}; give every input a "
                    "positive weight")
    return sym


def check_nonneg(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError,
                 axes: Sequence[Axis] | None = None) -> None:
    """Raise ``error`` if an entry of ``arr`` (standard deviations) is negative, naming the entry."""
    arr = np.asarray(arr, dtype=float)
    if (arr < 0).any():
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise error(f"{where}{_label(name, idx, axes)}: is {float(arr[idx])!r}, negative; a standard deviation "
                    "is >= 0")


def check_type(name: str, value: Any, cls: type | tuple[type, ...], *, where: str = "", what: str = "",
               optional: bool = False) -> None:
    """Raise :class:`ModelTypeError` unless ``value`` is a ``cls`` (or None, if ``optional``).

    For the values the pipeline takes as they are (a system, a task, a plan): ``solve(None,
    task)`` says ``"solve: system must be an sdlcs.SDLCS, got NoneType"`` instead of an
    ``AttributeError`` from deep inside.  ``what`` names the class for the message
    (default ``cls.__name__``).
    """
    if (optional and value is None) or isinstance(value, cls):
        return
    names = what or (cls.__name__ if isinstance(cls, type) else " or ".join(c.__name__ for c in cls))
    raise ModelTypeError(f"{where}{name} must be {names}{' or None' if optional else ''}, got {type(value).__name__}")
#: The largest seed: every random seed of sdlcs (Monte Carlo, solvers, sweeps) is an
#: integer in [0, SEED_MAX], a range that every backend takes as it is (Gurobi's
#: ``Seed`` stops at 2e9, SCIP's and HiGHS's at 2^31 - 1).
SEED_MAX = 2_000_000_000


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` as an int, checked to be an integer in [0, :data:`SEED_MAX`].

    A negative or too large seed is refused rather than wrapped (taken modulo 2^31), so
    that two different seeds never give the same numbers.

    Raises
    ------
    ModelTypeError
        Not an integer (a bool, a float, a string).
    TaskError
        An integer out of range.
    """
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ModelTypeError(f"{name}: must be an integer in [0, {SEED_MAX}], got {seed!r}")
    if not 0 <= int(seed) <= SEED_MAX:
        raise TaskError(f"{name}: must be an integer in [0, {SEED_MAX}], got {int(seed)}; a seed out of range "
                        "is refused, not wrapped")
    return int(seed)
