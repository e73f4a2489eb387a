"""Building the arrays of a system file from what it writes, with messages that name the entry.

A matrix field may be written as rows of numbers, one list (a vector, or the diagonal of a
covariance or weight), one number (every entry, or c·I for a covariance or weight),
``{ diag = [...] }``, or a matrix file (``.npy``, ``.npz``, ``.csv``, ``.txt``, relative to
the folder of the system file); any entry may be an expression of the ``[parameters]``.
:func:`raw_array` turns such a value into an array, and :func:`matrix` and :func:`vector`
give it its shape and check its entries, naming rows and columns by the states, inputs
and contacts.  A :class:`Context` carries the file, its folder and the parameters; its
:meth:`Context.fail` makes the error, with ``path`` and ``field`` set.
"""

from __future__ import annotations

import json
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from sdlcs.errors import ModelError, SdlcsError, ShapeError
from sdlcs.io.files.expressions import evaluate_expression
from sdlcs.io.files.messages import FileFormatError, kind, short

__all__ = ["Context", "MATRIX_SUFFIXES", "MAX_FILE_BYTES", "MAX_MAGNITUDE", "scalar", "raw_array", "matrix", "vector",
           "psd", "nonneg", "located", "load_matrix_file", "shape_desc", "check_entries"]

#: Largest file read (bytes), for system files and matrix files alike.
MAX_FILE_BYTES = 64 * 2 ** 20
#: Suffixes of matrix files that a matrix field may name.
MATRIX_SUFFIXES = (".npy", ".npz", ".csv", ".txt")
#: Largest magnitude of a finite matrix entry (larger ones overflow the propagation).
MAX_MAGNITUDE = 1e100


@dataclass
class Context:
    """Where we are: the file (for messages), its folder (for matrix files) and the names in scope.

    Attributes
    ----------
    path : str or None
        The file, or None for text given to :func:`~sdlcs.io.files.loads`.
    base : Path
        The folder that matrix files and included system files are relative to.
    names : dict
        The values of the ``[parameters]`` read so far, for expressions.
    depth : int
        How many ``[system] file = ...`` includes led here (to stop cycles).
    """

    path: str | None
    base: Path
    names: dict[str, float]
    depth: int = 0

    @property
    def prefix(self) -> str:
        """``"robot.toml: "``, or ``""`` without a file."""
        return f"{self.path}: " if self.path else ""

    def where(self, loc: str) -> str:
        """The prefix and the field, e.g. ``"robot.toml: task.x0"``."""
        return f"{self.prefix}{loc}"

    def fail(self, loc: str, msg: str, error: type[Exception] = FileFormatError) -> Exception:
        """The error ``error("<file>: <loc>: <msg>")`` with its ``path`` and ``field`` set (to raise)."""
        text = f"{self.where(loc)}: {msg}"
        if error is FileFormatError:
            return FileFormatError(text, path=self.path, field=loc)
        exc = error(text)
        setattr(exc, "path", self.path)
        setattr(exc, "field", loc)
        return exc


def scalar(v: Any, loc: str, ctx: Context) -> float:
    """The number that the value ``v`` of the field ``loc`` writes: a number or an expression."""
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ctx.fail(loc, f"expected a number, got {kind(v)} {short(v)}")
    if isinstance(v, str):
        return evaluate_expression(v, ctx.names, ctx.where(loc))
    try:
        return float(v)
    except OverflowError:
        raise ctx.fail(loc, f"the integer {short(v)} is too large for a float") from None


def load_matrix_file(name: str, key: str | None, loc: str, ctx: Context) -> np.ndarray:
    """The array in the matrix file ``name`` (the array ``key`` of an ``.npz``), as a 1- or 2-D float array."""
    p = Path(name)
    if not p.is_absolute():
        p = ctx.base / p
    rel = f"(looked for {p}; paths are relative to the folder of the file)"
    if not p.is_file():
        raise ctx.fail(loc, f"matrix file {name!r} not found {rel}")
    suffix = p.suffix.lower()
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise ctx.fail(loc, f"matrix file {name!r} is larger than {MAX_FILE_BYTES >> 20} MB")
        if suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                keys = list(z.files)
                if key is None:
                    if len(keys) != 1:
                        raise ctx.fail(loc, f"{name!r} holds the arrays {keys}; say which with "
                                            f"{{ file = {json.dumps(name)}, key = \"...\" }}")
                    key = keys[0]
                if key not in keys:
                    raise ctx.fail(loc, f"{name!r} has no array {key!r}; it holds {keys}")
                arr = z[key]
        elif suffix in (".csv", ".txt"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                arr = np.loadtxt(p, delimiter="," if suffix == ".csv" else None, comments="#", dtype=float, ndmin=1)
        else:
            raise ctx.fail(loc, f"matrix file {name!r}: use .npy, .npz, .csv or .txt")
    except SdlcsError:
        raise
    except Exception as exc:  # numpy raises many kinds for corrupt files
        detail = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        raise ctx.fail(loc, f"cannot read matrix file {name!r}: {detail}") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "iuf":
        kind = getattr(arr, "dtype", type(arr))
        raise ctx.fail(loc, f"matrix file {name!r} holds {kind} values; it must hold real numbers")
    if arr.ndim > 2:
        raise ctx.fail(loc, f"matrix file {name!r} holds a {arr.ndim}-D array of shape {arr.shape}; give a matrix "
                            "or a vector", ShapeError)
    return np.atleast_1d(np.asarray(arr, dtype=float))


def raw_array(spec: Any, loc: str, ctx: Context) -> np.ndarray:
    """The array a matrix field describes, before its shape is checked (0-, 1- or 2-D)."""
    if isinstance(spec, bool):
        raise ctx.fail(loc, "expected a matrix, got a boolean")
    if isinstance(spec, (int, float)):
        return np.array(scalar(spec, loc, ctx))
    if isinstance(spec, str):
        if spec.strip().lower().endswith(MATRIX_SUFFIXES):
            return load_matrix_file(spec.strip(), None, loc, ctx)
        return np.array(scalar(spec, loc, ctx))
    if isinstance(spec, dict):
        if "file" in spec:
            return load_matrix_file(str(spec["file"]), spec.get("key"), loc, ctx)
        v = raw_array(spec.get("diag"), f"{loc}.diag", ctx)
        if v.ndim > 1:
            raise ctx.fail(f"{loc}.diag", f"expected a list of numbers, got a {v.shape[0]}×{v.shape[1]} matrix",
                           ShapeError)
        return np.diag(np.atleast_1d(v))
    if isinstance(spec, list):
        if not spec:
            return np.zeros((0,))
        if all(not isinstance(e, list) for e in spec):
            return np.array([scalar(e, f"{loc}[{i + 1}]", ctx) for i, e in enumerate(spec)], dtype=float)
        if not all(isinstance(e, list) for e in spec):
            raise ctx.fail(loc, "mixes numbers and rows; write a matrix as a list of rows [[...], [...]]", ShapeError)
        lengths = [len(r) for r in spec]
        if len(set(lengths)) != 1:
            i = next(i for i, n in enumerate(lengths) if n != lengths[0])
            raise ctx.fail(loc, f"rows have different lengths: row 1 has {lengths[0]} entries, row {i + 1} has "
                                f"{lengths[i]}", ShapeError)
        out = np.empty((len(spec), lengths[0]))
        for i, r in enumerate(spec):
            for j, e in enumerate(r):
                if isinstance(e, list):
                    raise ctx.fail(loc, "is nested deeper than a matrix (a list of rows of numbers)", ShapeError)
                out[i, j] = scalar(e, f"{loc}[{i + 1},{j + 1}]", ctx)
        return out
    raise ctx.fail(loc, f"expected a matrix, got {kind(spec)}")


def _names_desc(names: Sequence[str], what: str) -> str:
    shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
    return f"one per {what}: {shown}" if names else f"no {what}s"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def shape_desc(arr: np.ndarray) -> str:
    if arr.ndim == 0:
        return "a number"
    if arr.ndim == 1:
        return f"a list of {arr.shape[0]} numbers"
    return f"a {arr.shape[0]}×{arr.shape[1]} matrix"


def _entry(loc: str, idx: tuple[int, ...], axes: Sequence[Sequence[str]]) -> str:
    return f"{loc}[{', '.join(str(axes[d][i]) for d, i in enumerate(idx))}]"


def check_entries(arr: np.ndarray, loc: str, ctx: Context, axes: Sequence[Sequence[str]], error: type[Exception],
                   allow_inf: bool = False) -> None:
    """Every entry finite (or ±inf where ``allow_inf``) and at most :data:`MAX_MAGNITUDE` in size."""
    bad = np.isnan(arr) | (np.abs(np.nan_to_num(arr, posinf=0.0, neginf=0.0)) > MAX_MAGNITUDE)
    if not allow_inf:
        bad |= np.isinf(arr)
    if not bad.any():
        return
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    label = _entry(loc, idx, axes) if arr.ndim and axes else loc
    v = arr[idx]
    if np.isnan(v):
        why = "every entry must be a number" + (" or ±inf" if allow_inf else " (no NaN)")
    elif np.isinf(v):
        why = "every entry must be a finite number (no ±inf)"
    else:
        why = f"entries larger than {MAX_MAGNITUDE:g} in size are refused (check the units)"
    raise ctx.fail(label, f"is {float(v)!r}; {why}", error)


def matrix(spec: Any, loc: str, ctx: Context, rows: Sequence[str], cols: Sequence[str], rwhat: str, cwhat: str, *,
            identity: bool = False, error: type[Exception] = ShapeError, raw: np.ndarray | None = None) -> np.ndarray:
    """A (len(rows), len(cols)) matrix; a number means c·I if ``identity`` else every entry."""
    r, c = len(rows), len(cols)
    arr = raw_array(spec, loc, ctx) if raw is None else raw
    if arr.ndim == 0:
        arr = float(arr) * np.eye(r) if identity else np.full((r, c), float(arr))
    elif arr.ndim == 1:
        if identity and arr.size == r:
            arr = np.diag(arr)
        elif (r == 1 or c == 1) and arr.size == r * c:
            arr = arr.reshape(r, c)
    if arr.shape != (r, c):
        alt = " (or a number c for c·I, or a list for the diagonal)" if identity else ""
        raise ctx.fail(loc, f"must be {r}×{c}{alt}: {_plural(r, 'row')} ({_names_desc(rows, rwhat)}) and "
                            f"{_plural(c, 'column')} ({_names_desc(cols, cwhat)}); got {shape_desc(arr)}", error)
    check_entries(arr, loc, ctx, (rows, cols), error if error is not ShapeError else ModelError)
    return arr


def vector(spec: Any, loc: str, ctx: Context, names: Sequence[str], what: str, *, error: type[Exception] = ShapeError,
            allow_inf: bool = False, keep_scalar: bool = False) -> np.ndarray | float:
    arr = raw_array(spec, loc, ctx)
    if arr.ndim == 0:
        val = float(arr)
        check_entries(np.array(val), loc, ctx, (), error if error is not ShapeError else ModelError, allow_inf)
        return val if keep_scalar else np.full(len(names), val)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.shape != (len(names),):
        raise ctx.fail(loc, f"must be a list of {len(names)} numbers ({_names_desc(names, what)}) or one number; got "
                            f"{shape_desc(arr)}", error)
    check_entries(arr, loc, ctx, (names,), error if error is not ShapeError else ModelError, allow_inf)
    return arr


def psd(arr: np.ndarray, loc: str, ctx: Context, names: Sequence[str], error: type[Exception],
         definite: bool = False) -> None:
    """Symmetric and positive semidefinite (definite), with the entries named."""
    if not arr.size:
        return
    if not np.any(arr):
        if definite:
            raise ctx.fail(loc, "must be positive definite (eq. (14): R = R' > 0), but it is zero; give every "
                                "input a positive weight", error)
        return
    scale = float(np.abs(arr).max())
    asym = np.abs(arr / scale - arr.T / scale)
    if float(asym.max()) > 1e-9:
        i, j = (int(v) for v in np.unravel_index(np.argmax(asym), arr.shape))
        raise ctx.fail(loc, f"must be symmetric, but {_entry(loc, (i, j), (names, names))} = {float(arr[i, j])!r} and "
                            f"{_entry(loc, (j, i), (names, names))} = {float(arr[j, i])!r}; a covariance or weight is "
                            "symmetric (use (M + M')/2 or fix the entry)", error)
    s = arr / scale
    try:
        lam = float(np.linalg.eigvalsh(0.5 * (s + s.T)).min()) * scale
    except np.linalg.LinAlgError:
        raise ctx.fail(loc, "its eigenvalues cannot be computed; check the entries", error) from None
    lam = 0.0 if abs(lam) <= 1e-14 * scale else lam
    if lam < -1e-10 * scale:
        raise ctx.fail(loc, f"must be positive semidefinite, but its smallest eigenvalue is {lam:.3g}; a covariance or "
                            "cost weight cannot have negative eigenvalues (check the signs of the off-diagonal "
                            "entries)", error)
    if definite and lam <= 0.0:
        raise ctx.fail(loc, f"must be positive definite (eq. (14): R = R' > 0), but its smallest eigenvalue is "
                            f"{lam:.3g}; give every input a positive weight", error)


def nonneg(arr: np.ndarray, loc: str, ctx: Context, axes: Sequence[Sequence[str]]) -> None:
    if (arr < 0).any():
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise ctx.fail(_entry(loc, idx, axes), f"is {float(arr[idx])!r}, negative; a standard deviation is >= 0",
                       ModelError)


@contextmanager
def located(ctx: Context, loc: str | None = None) -> Iterator[None]:
    """Prefix the file (and the field ``loc``) to errors raised by the model classes."""
    try:
        yield
    except SdlcsError as exc:
        prefix = f"{ctx.where(loc)}: " if loc else ctx.prefix
        if prefix and not str(exc).startswith(prefix):
            exc.args = (f"{prefix}{exc}", *exc.args[1:])
        if getattr(exc, "path", None) is None:
            setattr(exc, "path", ctx.path)
        if loc and getattr(exc, "field", None) is None:
            setattr(exc, "field", loc)
        raise
