"""Saving values as ``.npz`` (arrays) with an embedded JSON manifest, and a ``.json`` beside it.

Shared by :class:`~sdlcs.plan.Plan` and :class:`~sdlcs.evaluation.montecarlo.Evaluation`.  No pickle:
files are read with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from sdlcs.errors import PlanFileError
from sdlcs.io.outputs import atomic_open, atomic_write_text

__all__ = ["save_npz", "load_npz", "jsonable", "first_difference", "MAX_MANIFEST_BYTES", "npz_paths"]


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


#: Largest manifest read (bytes), embedded or beside the .npz.
MAX_MANIFEST_BYTES = 64 * 2 ** 20


def _json_error(exc: json.JSONDecodeError) -> str:
    """Where a JSON text is broken, without quoting it."""
    return f"line {exc.lineno}, column {exc.colno}: {exc.msg}"


def first_difference(a: Any, b: Any, where: str = "") -> str | None:
    """The first key path (``"task.delta"``, ``"system.state_names[2]"``) where two JSON values differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            sub = f"{where}.{k}" if where else str(k)
            if k not in a or k not in b:
                return sub
            d = first_difference(a[k], b[k], sub)
            if d is not None:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return where or "(top level)"
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{where}[{i}]")
            if d is not None:
                return d
        return None
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b))
    same = a == b and (numbers or type(a) is type(b))
    return None if same else (where or "(top level)")


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def load_npz(path: str | Path, kind: str, fmt: str, create_hint: str, *,
             max_bytes: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a file written by :func:`save_npz`, check its kind and major version, and its ``.json`` twin.

    The ``.json`` beside the ``.npz`` is a copy of the embedded manifest for people and
    tools; when it is there it must be valid JSON and say the same as the embedded one (a
    file may travel without it).  Messages name the file and where it is broken (the array,
    the key, the line and column of a JSON text), never what it holds.

    Parameters
    ----------
    path : str or Path
    kind : str
        ``"plan"`` or ``"evaluation"``.
    fmt : str
        The format version this sdlcs reads; another major version is refused.
    create_hint : str
        How to make such a file, for the message of a missing one.
    max_bytes : int, optional
        Refuse a file whose arrays take more than this many bytes unpacked (a zip bomb, or
        not such a file at all).

    Raises
    ------
    PlanFileError
        Missing, unreadable or truncated file, wrong kind, incompatible version, arrays that
        are not numbers, a ``.json`` that is broken or disagrees with the ``.npz``.
    """
    if not isinstance(path, (str, Path)) or not str(path):
        from sdlcs.errors import ModelTypeError

        raise ModelTypeError(f"expected the path of an sdlcs {kind} file (a str or Path), got {_short(path)}")
    path = Path(path)
    name = repr(str(path))
    if not path.exists():
        sibling = path.with_name(path.name + ".npz")
        hint = f"did you mean {str(sibling)!r}?" if path.suffix != ".npz" and sibling.is_file() else create_hint
        raise PlanFileError(f"{kind} file {name} does not exist; {hint}")
    if not path.is_file():
        raise PlanFileError(f"{name} is a folder, not an sdlcs {kind} file; {create_hint}")
    try:
        with zipfile.ZipFile(path) as zf:
            members = zf.infolist()
        if max_bytes is not None and sum(m.file_size for m in members) > max_bytes:
            raise PlanFileError(f"{name} unpacks to more than {max_bytes >> 20} MB, more than an sdlcs {kind} can "
                                "hold; it is not one")
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except PlanFileError:
        raise
    except Exception as exc:  # zipfile / format errors raised by numpy; their text may quote the file
        if "pickle" in str(exc):
            why = "it holds Python objects (pickled data), which sdlcs never loads"
        elif isinstance(exc, (zipfile.BadZipFile, EOFError)):
            why = "it is not a complete .npz archive (truncated or corrupt?)"
        else:
            why = "an array in it cannot be read (truncated or corrupt?)"
        raise PlanFileError(f"{name} is not a readable sdlcs {kind} (.npz): {why}") from None
    if "__manifest__" not in arrays:
        raise PlanFileError(f"{name} has no sdlcs manifest; it was not written by sdlcs")
    raw = arrays.pop("__manifest__")
    if raw.dtype != np.uint8 or raw.ndim != 1 or raw.size > MAX_MANIFEST_BYTES:
        raise PlanFileError(f"{name}: the manifest is not JSON text; the file is corrupt")
    try:
        man = json.loads(raw.tobytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise PlanFileError(f"{name}: the manifest is not UTF-8 (byte {exc.start}); the file is corrupt") from None
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{name}: the manifest is not valid JSON ({_json_error(exc)}); the file is truncated "
                            "or corrupt") from None
    if not isinstance(man, dict):
        raise PlanFileError(f"{name}: the manifest is not a JSON object; the file is corrupt")
    if man.get("kind") != f"sdlcs.{kind}":
        raise PlanFileError(f"{name} is a {_short(man.get('kind'))} file, not an sdlcs {kind}")
    got = str(man.get("format", "?"))
    if got.split(".")[0] != fmt.split(".")[0]:
        from sdlcs._version import __version__

        raise PlanFileError(f"{name} has {kind} format {_short(got)[1:-1]}, this sdlcs ({__version__}) reads format "
                            f"{fmt}; re-create it with this version")
    for k, a in arrays.items():
        if a.dtype.kind not in "biuf":
            raise PlanFileError(f"{name}: the array {k!r} holds {a.dtype.kind!r}-type values, not numbers; the file "
                                "is corrupt")
    _check_twin(path, man, kind)
    return arrays, man


def _check_twin(path: Path, man: dict[str, Any], kind: str) -> None:
    """Refuse a ``.json`` beside ``path`` that is broken or says something else than the embedded manifest."""
    twin = path.with_suffix(".json")
    if not twin.is_file():
        return
    fix = (f"re-save the {kind}, or delete {twin.name} (a copy of the manifest inside {path.name}, for people and "
           "tools)")
    try:
        if twin.stat().st_size > MAX_MANIFEST_BYTES:
            raise PlanFileError(f"{str(twin)!r} (beside {path.name}) is larger than {MAX_MANIFEST_BYTES >> 20} MB; "
                                f"it is not its manifest; {fix}")
        other = json.loads(twin.read_text(encoding="utf-8"))
    except PlanFileError:
        raise
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{str(twin)!r} (beside {path.name}) is not valid JSON ({_json_error(exc)}); is it "
                            f"truncated? {fix[0].upper()}{fix[1:]}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanFileError(f"{str(twin)!r} (beside {path.name}) cannot be read ({type(exc).__name__}); "
                            f"{fix}") from None
    diff = first_difference(man, other)
    if diff is not None:
        raise PlanFileError(f"{str(twin)!r} disagrees with the manifest inside {path.name} (first at {diff}): one of "
                            f"the two was edited, or they come from different saves; {fix}")
