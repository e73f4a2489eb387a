"""The machine a result was measured on, and JSON output: used by sweeps and by the scripts under ``benchmarks/``."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["machine_info", "openblas_kernels", "openblas_core", "OPENBLAS_KERNELS", "write_json", "write_results",
           "write_between_markers", "write_generated_table"]


#: OpenBLAS kernels (``OPENBLAS_CORETYPE``) and the CPU flag each needs (Prescott runs on
#: every x86-64): the kernels round differently in the last bits, which is how a model or a
#: tree can depend on the machine (``benchmarks/kernels.py``, ``tests/test_same_model.py``).
OPENBLAS_KERNELS: dict[str, str | None] = {"Prescott": None, "Sandybridge": "avx", "Haswell": "avx2",
                                           "SkylakeX": "avx512f"}


def openblas_kernels(names: list[str] | None = None) -> list[str]:
    """The kernels of ``names`` (default all of :data:`OPENBLAS_KERNELS`) that this CPU can run,
    by the flags of ``/proc/cpuinfo`` (none needing a flag where it cannot be read)."""
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    return [k for k in (names if names is not None else list(OPENBLAS_KERNELS))
            if k in OPENBLAS_KERNELS and (OPENBLAS_KERNELS[k] is None or OPENBLAS_KERNELS[k] in flags)]


def openblas_core() -> list[str]:
    """The OpenBLAS core(s) this process runs (threadpoolctl's ``architecture``; empty without OpenBLAS)."""
    import threadpoolctl

    return sorted({str(i.get("architecture")) for i in threadpoolctl.threadpool_info()
                   if i.get("internal_api") == "openblas"})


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


def _seeds_text(seeds: list[int]) -> str:
    """``[0, 1, 2, 3]`` as "0-3"; a list that is not a run of consecutive seeds as "0, 3, 7"."""
    seeds = [int(x) for x in seeds]
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


def write_generated_table(path: str | Path, begin: str, end: str, *, script: str, source: str,
                          data: dict[str, Any], table: str, detail: str = "", after: str = "") -> Path:
    """Write ``table`` between the markers of ``path`` (:func:`write_between_markers`) under the
    line a benchmark's generated table carries: the command that rebuilds it, the JSON it
    comes from, and that JSON's machine, load before and after and SCIP seeds.

    Parameters
    ----------
    script, source : str
        The script (``benchmarks/x.py``) and its JSON (``benchmarks/results/x.json``).
    data : dict
        The JSON's content: ``machine`` (from :func:`machine_info`), ``load_start``,
        ``load_end`` and ``seeds``.
    detail : str
        More inside the parentheses (e.g. the time limit).
    after : str
        Sentences after them (what the table shows).
    """
    m = data.get("machine", {})
    inside = (f"machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores; load {data.get('load_start', 0):.2f} / "
              f"{data.get('load_end', 0):.2f}; SCIP seeds {_seeds_text(data['seeds'])}" + (f"; {detail}" if detail else ""))
    head = f"Generated by `python {script} --docs-only` from {source} ({inside})." + (f" {after}" if after else "")
    return write_between_markers(path, begin, end, f"{head}\n\n{table}")
