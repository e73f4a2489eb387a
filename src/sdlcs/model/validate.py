"""Shared input validation: shapes, finiteness, symmetry and definiteness.

Each helper names the offending array, what was expected and how to fix it, and raises one
of the classes of :mod:`sdlcs.errors`.  They are used by :mod:`sdlcs.model.system` and
:mod:`sdlcs.model.task`, so every public constructor reports bad input the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdlcs.errors import ModelError, ModelTypeError, ShapeError

__all__ = ["as_array", "as_vector", "as_matrix", "check_psd", "check_nonneg", "check_pd"]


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


def _check_finite(name: str, arr: np.ndarray, where: str, error: type[Exception]) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise error(
            f"{where}{name} has a non-finite entry ({arr[idx]!r} at index {idx}); "
            "replace NaN/inf with finite numbers"
        )


def as_matrix(name: str, value: Any, shape: tuple[int, int], *, where: str = "", fix: str = "",
              error: type[Exception] = ShapeError) -> np.ndarray:
    """Return ``value`` as a finite float matrix of exactly ``shape``.

    A scalar is accepted for a (1, 1) matrix and a length-n vector for an (n, 1) or (1, n)
    one; anything else must match exactly.
    """
    arr = as_array(name, value, where=where)
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1 and arr.size == shape[0] * shape[1] and 1 in shape:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        hint = f" {fix}" if fix else ""
        raise error(f"{where}{name} must have shape {shape}, got {arr.shape}.{hint}")
    _check_finite(name, arr, where, ModelError if error is ShapeError else error)
    return arr


def as_vector(name: str, value: Any, n: int, *, where: str = "", fix: str = "",
              error: type[Exception] = ShapeError, allow_inf: bool = False) -> np.ndarray:
    """Return ``value`` as a float vector of length ``n``; a scalar is broadcast."""
    arr = as_array(name, value, where=where)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.shape != (n,):
        hint = f" {fix}" if fix else ""
        raise error(f"{where}{name} must be a vector of length {n} (or a scalar), got shape {arr.shape}.{hint}")
    if allow_inf:
        if np.isnan(arr).any():
            i = int(np.argwhere(np.isnan(arr))[0, 0])
            raise (ModelError if error is ShapeError else error)(f"{where}{name}[{i}] is NaN; give a number or ±inf")
    else:
        _check_finite(name, arr, where, ModelError if error is ShapeError else error)
    return arr


def check_symmetric(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError) -> None:
    """Raise if ``arr`` is not symmetric to a relative 1e-9."""
    with np.errstate(over="ignore", invalid="ignore"):
        scale = max(1.0, float(np.abs(arr).max(initial=0.0)))
        asym = float(np.abs(arr - arr.T).max(initial=0.0))
    if asym > 1e-9 * scale:
        i, j = (int(v) for v in np.unravel_index(np.argmax(np.abs(arr - arr.T)), arr.shape))
        raise error(
            f"{where}{name} must be symmetric, but {name}[{i},{j}]={arr[i, j]!r} differs from "
            f"{name}[{j},{i}]={arr[j, i]!r}; pass (M + M.T)/2 or fix the entry"
        )


def check_psd(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError) -> np.ndarray:
    """Raise unless ``arr`` is symmetric positive semidefinite; return its symmetrized copy."""
    check_symmetric(name, arr, where=where, error=error)
    if arr.size and float(np.abs(arr).max()) > 1e150:
        raise error(f"{where}{name} has entries of size {float(np.abs(arr).max()):.3g}; rescale the problem "
                    "(entries above 1e150 cannot be checked for definiteness)")
    sym = 0.5 * (arr + arr.T)
    if sym.size:
        lam_min = float(np.linalg.eigvalsh(sym).min())
        scale = max(1.0, float(np.abs(sym).max()))
        if lam_min < -1e-10 * scale:
            raise error(
                f"{where}{name} must be positive semidefinite, but its smallest eigenvalue is {lam_min:.3g}; "
                "a covariance or cost weight cannot have negative eigenvalues"
            )
    return sym


def check_pd(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError) -> np.ndarray:
    """Raise unless ``arr`` is symmetric positive definite; return its symmetrized copy."""
    sym = check_psd(name, arr, where=where, error=error)
    if sym.size:
        lam_min = float(np.linalg.eigvalsh(sym).min())
        if lam_min <= 0.0:
            raise error(
                f"{where}{name} must be positive definite (eq. (14): R = R' > 0), but its smallest "
                f"eigenvalue is {lam_min:.3g}; give every input a positive weight"
            )
    return sym


def check_nonneg(name: str, arr: np.ndarray, *, where: str = "", error: type[Exception] = ModelError) -> None:
    """Raise if any entry of ``arr`` is negative (standard deviations, bounds)."""
    if (arr < 0).any():
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise error(f"{where}{name} must be non-negative, but entry {idx} is {arr[idx]!r}; a standard deviation is >= 0")
