"""The machine a result was measured on, and JSON output: used by sweeps and by the scripts under ``benchmarks/``."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["machine_info", "write_json", "write_results", "write_between_markers"]


def machine_info() -> dict[str, Any]:
    """Describe the machine a benchmark ran on (CPU model, cores, memory, Python, packages)."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = None
    try:
        with open("/proc/meminfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("MemTotal"):
                    mem = round(int(line.split()[1]) / 1024 ** 2, 1)
                    break
    except OSError:
        pass
    versions = {}
    for mod in ("numpy", "scipy", "numba", "pyscipopt", "gurobipy", "casadi"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - optional packages
            versions[mod] = None
    from sdlcs._version import __version__

    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem, "platform": platform.platform(),
            "python": sys.version.split()[0], "sdlcs": __version__, "packages": versions,
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def write_json(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (with a ``machine`` entry added) as indented JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine_info(), **payload}
    path.write_text(json.dumps(payload, indent=1, default=str) + "\n", encoding="utf-8")
    return path


def write_results(path: str | Path, payload: dict[str, Any] | None, markdown: Any) -> str:
    """A benchmark's two outputs: ``path`` (JSON with the machine, when ``payload`` is given)
    and ``path`` with suffix ``.md``, the Markdown table ``markdown(doc)`` made from the JSON
    that is on disk (so ``--docs-only`` rebuilds the table without measuring); returns it."""
    path = Path(path)
    if payload is not None:
        write_json(path, payload)
    text = markdown(json.loads(path.read_text(encoding="utf-8")))
    path.with_suffix(".md").write_text(text, encoding="utf-8")
    return text



def write_between_markers(path: str | Path, begin: str, end: str, body: str) -> Path:
    """Replace what stands between the lines ``begin`` and ``end`` of the text file ``path``
    by ``body`` (a generated table of a page under docs/); the markers stay.

    Raises
    ------
    OutputError
        If either marker is missing: the page says where its table goes by the markers.
    """
    from sdlcs.errors import OutputError

    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if begin not in text or end not in text:
        raise OutputError(f"{path}: the markers {begin} and {end} are missing; add both lines where the table "
                          "should go")
    pre, rest = text.split(begin, 1)
    _, post = rest.split(end, 1)
    path.write_text(f"{pre}{begin}\n\n{body}\n\n{end}{post}", encoding="utf-8")
    return path
