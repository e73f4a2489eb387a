"""Saving values as ``.npz`` (arrays) with an embedded JSON manifest, and a ``.json`` beside it.

Shared by :class:`~sdlcs.plan.Plan` and :class:`~sdlcs.evaluation.montecarlo.Evaluation`.  No pickle:
files are read with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sdlcs.errors import PlanFileError
from sdlcs.io.outputs import atomic_open, atomic_write_text

__all__ = ["save_npz", "load_npz", "jsonable", "npz_paths"]


def jsonable(obj: Any) -> Any:
    """Convert numpy values, tuples and non-finite floats into JSON-ready values."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


def npz_paths(path: str | Path) -> tuple[Path, Path]:
    """The two files :func:`save_npz` writes for ``path``: the ``.npz`` (``.npz`` appended
    when ``path`` has another suffix) and the ``.json`` beside it."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    return path, path.with_suffix(".json")


def save_npz(path: str | Path, arrays: dict[str, np.ndarray], manifest: dict[str, Any]) -> Path:
    """Write ``path`` (.npz with ``__manifest__``) and ``path`` with suffix .json, each atomically.

    Each file is written to a temporary named ``NAME.sdlcs-tmp-PID`` and renamed over its
    target (:func:`sdlcs.io.outputs.atomic_open`), so a killed run leaves either the old or
    the new file, never a torn one; its temporary is removed by the next write into the folder.
    """
    path, json_path = npz_paths(path)
    text = json.dumps(jsonable(manifest), indent=1, sort_keys=True)
    data = dict(arrays)
    data["__manifest__"] = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, **data)
    atomic_write_text(json_path, text + "\n")
    return path


def load_npz(path: str | Path, kind: str, fmt: str, create_hint: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a file written by :func:`save_npz` and check its kind and major format version.

    Raises
    ------
    PlanFileError
        Missing, unreadable or truncated file, wrong kind, incompatible version.
    """
    path = Path(path)
    if not path.exists():
        raise PlanFileError(f"{kind} file {str(path)!r} does not exist; {create_hint}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as exc:  # zipfile / format errors raised by numpy
        raise PlanFileError(f"{str(path)!r} is not a readable sdlcs {kind} (.npz): {exc}") from None
    if "__manifest__" not in arrays:
        raise PlanFileError(f"{str(path)!r} has no sdlcs manifest; it was not written by sdlcs")
    try:
        man = json.loads(arrays.pop("__manifest__").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanFileError(f"{str(path)!r}: the manifest is corrupt ({exc})") from None
    if man.get("kind") != f"sdlcs.{kind}":
        raise PlanFileError(f"{str(path)!r} is a {man.get('kind')!r} file, not an sdlcs {kind}")
    got = str(man.get("format", "?"))
    if got.split(".")[0] != fmt.split(".")[0]:
        from sdlcs._version import __version__

        raise PlanFileError(f"{str(path)!r} has {kind} format {got}, this sdlcs ({__version__}) reads format {fmt}; "
                            f"re-create it with this version")
    return arrays, man
