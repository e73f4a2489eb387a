"""Writing a system (and a task) as the text of a system file: :func:`dumps`.

The file is in discrete-time form with every matrix written out, floats with ``repr``, so
``loads(dumps(system, task))`` builds the same matrices bit for bit.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from sdlcs.io.files.schema import FILE_FORMAT
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.model.validate import check_type

__all__ = ["dumps"]


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, np.ndarray):
        return _toml_value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_matrix(arr: np.ndarray) -> str:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim < 2:
        return _toml_value(arr)
    return "[\n" + "".join(f"    {_toml_value(r)},\n" for r in arr) + "]"


def dumps(system: SDLCS, task: Task | None = None, *, dt: float | None = None, name: str | None = None) -> str:
    """Write a system (and a task) as the text of a file in discrete-time form.

    ``loads(dumps(system, task))`` builds the same matrices bit for bit (floats are written
    with ``repr``).
    """
    check_type("system", system, SDLCS, where="dumps: ", what="an sdlcs.SDLCS")
    check_type("task", task, Task, where="dumps: ", what="an sdlcs.Task", optional=True)
    X, L = list(system.state_names), list(system.contact_names)
    out = ["# written by sdlcs", f"format = {FILE_FORMAT}", ""]
    if name:
        out += [f"name = {_toml_value(name)}", ""]
    out += ["[system]", f"name = {_toml_value(system.name)}", f"states = {_toml_value(list(X))}",
            f"inputs = {_toml_value(list(system.input_names))}", f"contacts = {_toml_value(list(L))}"]
    if dt is not None:
        out.append(f"dt = {_toml_value(float(dt))}")
    for nm in ("A", "B", "C", "g", "D", "E", "F", "h"):
        out.append(f"{nm} = {_toml_matrix(getattr(system, nm))}")
    out += ["", "[system.uncertainty]"]
    for nm in ("W", "V", "std_C", "std_F", "std_h"):
        arr = getattr(system, nm)
        if np.any(arr != 0):
            out.append(f"{nm} = {_toml_matrix(arr)}")
    if system.shared:
        def ent(e: tuple, sign: float) -> str:
            return f"{'-' if sign < 0 else ''}{e[0]}[{','.join(str(i + 1) for i in e[1:])}]"
        out.append(f"shared = {_toml_value([[ent(e, s) for e, s in zip(g, sg)] for g, sg in zip(system.shared, system.shared_signs)])}")
    if task is not None:
        out += ["", "[task]", f"N = {task.N}", f"x0 = {_toml_value(task.x0)}", f"Sigma0 = {_toml_matrix(task.Sigma0)}",
                f"Q = {_toml_matrix(task.Q)}", f"R = {_toml_matrix(task.R)}", f"delta = {_toml_value(task.delta)}",
                f"eps = {_toml_value(task.eps)}", f"M = {_toml_value(task.M)}"]
        for nm in ("lambda_u", "lambda_wc", "u_min", "u_max"):
            v = getattr(task, nm)
            if v is not None:
                out.append(f"{nm} = {_toml_value(np.asarray(v, dtype=float) if np.ndim(v) else float(v))}")
        out.append(f"psi_model = {_toml_value(task.psi_model)}")
        if task.comp_share is not None:
            out.append(f"comp_share = {_toml_value(task.comp_share)}")
        for c in task.constraints:
            out += ["", "[[task.constraints]]", f"name = {_toml_value(c.name)}", f"a = {_toml_value(c.a)}"]
            if c.hi is not None:
                out.append(f"le = {_toml_value(c.hi)}")
            if c.lo is not None:
                out.append(f"ge = {_toml_value(c.lo)}")
            out += [f"steps = {_toml_value(list(c.steps))}", f"share = {_toml_value(c.share)}"]
    return "\n".join(out) + "\n"
