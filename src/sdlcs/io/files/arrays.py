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
import re
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from sdlcs.errors import ModelError, SdlcsError, ShapeError
from sdlcs.io.files.expressions import evaluate_expression
from sdlcs.io.files.messages import FileFormatError, kind, short
from sdlcs.io.files.paths import contained_path
from sdlcs.model.validate import Axis, as_matrix, as_vector, check_finite, check_nonneg, check_pd, check_psd

__all__ = ["Context", "MATRIX_SUFFIXES", "MAX_FILE_BYTES", "MAX_MAGNITUDE", "scalar", "raw_array", "matrix", "vector",
           "psd", "nonneg", "located", "load_matrix_file", "noise_covariances", "parse_number_table", "strip_bom"]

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
    allow : tuple of Path
        Folders besides ``base`` that the files it names may be in (``allow_paths``,
        ``--allow-path``; see :mod:`sdlcs.io.files.paths`).
    """

    path: str | None
    base: Path
    names: dict[str, float]
    depth: int = 0
    allow: tuple[Path, ...] = ()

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


#: A number in a .csv or .txt matrix file (NaN and ±inf are read, then refused by the entry checks).
_TEXT_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan)", re.IGNORECASE)


def strip_bom(text: str) -> str:
    """``text`` without a leading UTF-8 byte-order mark (editors on Windows write one)."""
    return text[1:] if text.startswith("\ufeff") else text


def parse_number_table(text: str, delimiter: str | None) -> np.ndarray:
    """The numbers of a text matrix: one row per line, ``#`` starts a comment, blank lines are skipped.

    ``delimiter`` is ``","`` (.csv) or None (whitespace, .txt).  One row or one column gives
    a vector (as :func:`numpy.loadtxt` with ``ndmin=1`` does).  Errors name the line (1-based,
    as an editor counts it) and the column (the position of the number in its line), never
    the text found there, so that a file which is not a matrix is not shown in a message.

    Raises
    ------
    ValueError
        ``"line 3, column 2: is not a number"``, ``"line 4 has 3 columns, line 1 has 2"``,
        ``"holds no numbers"``.
    """
    rows: list[list[float]] = []
    first = 0
    for ln, line in enumerate(strip_bom(text).splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(delimiter)] if delimiter else line.split()
        row = []
        for j, c in enumerate(cells, start=1):
            if not _TEXT_NUMBER.fullmatch(c):
                what = "is empty" if not c else "is not a number"
                raise ValueError(f"line {ln}, column {j}: {what}")
            row.append(float(c))
        if rows and len(row) != len(rows[0]):
            raise ValueError(f"line {ln} has {len(row)} columns, line {first} has {len(rows[0])}; every row of a "
                             "matrix has the same number of columns")
        if not rows:
            first = ln
        rows.append(row)
    if not rows:
        raise ValueError("holds no numbers")
    arr = np.array(rows, dtype=float)
    return arr.ravel() if 1 in arr.shape else arr


def _npy_problem(exc: Exception) -> str:
    """What is wrong with an .npy/.npz that numpy cannot read, without quoting its bytes."""
    text = str(exc)
    if "pickle" in text:
        return "holds Python objects (pickled data), which sdlcs never loads; save plain numbers with numpy.save"
    if isinstance(exc, zipfile.BadZipFile):
        return "is not a valid .npz (zip) archive"
    return "is not a valid numpy file (its header or its data cannot be read; is it truncated?)"


def load_matrix_file(name: str, key: str | None, loc: str, ctx: Context) -> np.ndarray:
    """The array in the matrix file ``name`` (the array ``key`` of an ``.npz``), as a 1- or 2-D float array.

    The path must lie inside the folder of the file (or an allowed folder), after symlinks:
    :func:`~sdlcs.io.files.paths.contained_path`.  Messages name the file, and for text
    files the line and column, but never quote what the file holds.
    """
    p = contained_path(name, ctx.base, what="matrix file", where=f"{ctx.where(loc)}: ", allow=ctx.allow,
                       path=ctx.path, field=loc)
    rel = f"(looked for {p}; paths are relative to the folder of the file)"
    if not p.is_file():
        raise ctx.fail(loc, f"matrix file {name!r} not found {rel}" if not p.exists() else
                            f"matrix file {name!r} is not a file")
    suffix = p.suffix.lower()
    if suffix not in MATRIX_SUFFIXES:
        raise ctx.fail(loc, f"matrix file {name!r}: use .npy, .npz, .csv or .txt")
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise ctx.fail(loc, f"matrix file {name!r} is larger than {MAX_FILE_BYTES >> 20} MB")
        if suffix in (".csv", ".txt"):
            data = p.read_bytes()
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ctx.fail(loc, f"matrix file {name!r} is not UTF-8 text (byte {exc.start}); write numbers "
                                    "separated by " + ("commas" if suffix == ".csv" else "spaces")) from None
            try:
                arr = parse_number_table(text, "," if suffix == ".csv" else None)
            except ValueError as exc:
                sep = "commas" if suffix == ".csv" else "spaces"
                raise ctx.fail(loc, f"matrix file {name!r}, {exc}; write one row per line, numbers separated by "
                                    f"{sep} ('#' starts a comment)", ShapeError if "columns" in str(exc)
                               else FileFormatError) from None
        elif suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        else:
            with zipfile.ZipFile(p) as zf:  # the arrays unpacked, not the archive, must fit the limit
                if sum(m.file_size for m in zf.infolist()) > MAX_FILE_BYTES:
                    raise ctx.fail(loc, f"matrix file {name!r} unpacks to more than {MAX_FILE_BYTES >> 20} MB")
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
    except SdlcsError:
        raise
    except OSError as exc:
        raise ctx.fail(loc, f"cannot read matrix file {name!r}: {exc.strerror or type(exc).__name__}") from None
    except Exception as exc:  # numpy raises many kinds for corrupt files; their text may quote the file
        raise ctx.fail(loc, f"matrix file {name!r} {_npy_problem(exc)}") from None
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


@contextmanager
def _in_field(ctx: Context, loc: str) -> Iterator[None]:
    """Give the errors of :mod:`sdlcs.model.validate` their ``path`` and ``field``, as :meth:`Context.fail` does.

    Their messages already name the file and the field: they are called with
    ``where=ctx.prefix`` and ``name=loc``.  An error about one entry names it
    ``<loc>[<row>, <column>]``, and that is its ``field`` (names cannot contain ``]``).
    """
    try:
        yield
    except SdlcsError as exc:
        if getattr(exc, "path", None) is None:
            setattr(exc, "path", ctx.path)
        if getattr(exc, "field", None) is None:
            text = str(exc)[len(ctx.prefix):]
            entry = text.startswith(f"{loc}[") and "]" in text
            setattr(exc, "field", text[:text.index("]") + 1] if entry else loc)
        raise


def matrix(spec: Any, loc: str, ctx: Context, rows: Axis, cols: Axis, *, identity: bool = False,
           error: type[Exception] = ShapeError, raw: np.ndarray | None = None) -> np.ndarray:
    """The (len(rows), len(cols)) matrix that the field ``loc`` writes as ``spec`` (or ``raw``, already read).

    A number is c·I if ``identity`` (covariances and weights, where a list is the diagonal
    too), else every entry.  A wrong shape raises ``error``; a NaN, ±inf or an entry above
    :data:`MAX_MAGNITUDE` raises :class:`~sdlcs.errors.ModelError` (``error`` if that is not
    :class:`~sdlcs.errors.ShapeError`), naming the entry by its row and column.
    """
    arr = raw_array(spec, loc, ctx) if raw is None else raw
    with _in_field(ctx, loc):
        return as_matrix(loc, arr, (len(rows), len(cols)), where=ctx.prefix, error=error, axes=(rows, cols),
                         scalar="identity" if identity else "fill", max_abs=MAX_MAGNITUDE)


def vector(spec: Any, loc: str, ctx: Context, axis: Axis, *, error: type[Exception] = ShapeError,
           allow_inf: bool = False, keep_scalar: bool = False) -> np.ndarray | float:
    """The vector of ``len(axis)`` entries that the field ``loc`` writes; a number is every entry.

    With ``keep_scalar`` a number is returned as a float (``lambda_u = 10`` stays a number
    in the task); ``allow_inf`` accepts ±inf (input bounds).  Errors as for :func:`matrix`.
    """
    arr = raw_array(spec, loc, ctx)
    with _in_field(ctx, loc):
        if keep_scalar and arr.ndim == 0:
            check_finite(loc, arr, where=ctx.prefix, error=ModelError if error is ShapeError else error,
                         allow_inf=allow_inf, max_abs=MAX_MAGNITUDE)
            return float(arr)
        return as_vector(loc, arr, len(axis), where=ctx.prefix, error=error, axes=(axis,), allow_inf=allow_inf,
                         max_abs=MAX_MAGNITUDE)


def psd(arr: np.ndarray, loc: str, ctx: Context, axis: Axis, error: type[Exception], definite: bool = False) -> None:
    """Raise ``error`` unless the matrix of the field ``loc`` is symmetric positive semidefinite (definite)."""
    with _in_field(ctx, loc):
        (check_pd if definite else check_psd)(loc, arr, where=ctx.prefix, error=error, axes=(axis, axis))


def nonneg(arr: np.ndarray, loc: str, ctx: Context, axes: Sequence[Axis]) -> None:
    """Raise :class:`~sdlcs.errors.ModelError` if an entry of the stds of the field ``loc`` is negative."""
    with _in_field(ctx, loc):
        check_nonneg(loc, arr, where=ctx.prefix, error=ModelError, axes=axes)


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


def noise_covariances(u: Any, ctx: Context, X: Axis, L: Axis) -> dict[str, np.ndarray]:
    """``W`` and ``V`` of a ``[system.uncertainty]`` table ``u`` (those it gives), checked symmetric PSD."""
    out = {}
    for nm, axis in (("W", X), ("V", L)):
        spec = getattr(u, nm)
        if spec is not None:
            arr = matrix(spec, f"system.uncertainty.{nm}", ctx, axis, axis, identity=True)
            psd(arr, f"system.uncertainty.{nm}", ctx, axis, ModelError)
            out[nm] = arr
    return out

