"""The Plan: what a solve produces, with its provenance; saved as ``.npz`` + JSON manifest.

No pickle is used: arrays go into the ``.npz`` (loaded with ``allow_pickle=False``) and
everything else into a JSON manifest stored inside it (and beside it as ``PLAN.json`` for
people and tools).
"""

from __future__ import annotations

import html

import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sdlcs.io.npz import jsonable, load_npz, save_npz
from sdlcs.errors import PlanFileError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task

__all__ = ["Plan", "PLAN_FORMAT", "library_version", "system_from_arrays"]

#: Version of the plan file layout; a file with another major version is refused.
PLAN_FORMAT = "1.0"

_ARRAYS = ("x", "u", "lam", "z", "y", "Sigma_x", "psi", "tightening", "alpha", "kappa")


def library_version() -> str:
    """The installed version of sdlcs."""
    from sdlcs._version import __version__

    return __version__


@dataclass(frozen=True, eq=False)
class Plan:
    """A verified open-loop plan.

    Attributes
    ----------
    method : str
        "miqpcc", "deterministic", "erm" or "ccc-nlp".
    x : ndarray (N + 1, nx)
        Mean states x̄.
    u : ndarray (N, nu)
        Inputs.
    lam : ndarray (N, nc)
        Planned λ_1..λ_N.
    z : ndarray (N, nc)
        Modes, 1 = contact (for NLP methods: 1 where λ > 0).
    y : ndarray (N, nc)
        Planned mean gaps ȳ_{k+1}.
    Sigma_x : ndarray (N + 1, nx, nx)
        Covariances of eq. (13b) (zeros for the deterministic twin).
    psi : ndarray (N, nc)
        Std of y used by the margins.
    tightening, alpha, kappa : ndarray (L,)
        State margins of eq. (14e), one per one-sided inequality.
    zeta, eta, theta : float
        Complementarity margins and the risk of one pair.
    status : str
        Termination: "optimal" or "feasible" (with ``gap``).
    objective, bound, gap : float
    nodes : int
    build_time, solve_time : float
        Seconds: compile + solver model building, and solving.
    solver, solver_version, library_version : str
    system : SDLCS
    task : Task
    options : dict
        The method's options.
    settings : dict
        The solver settings.
    verification : dict
        Largest scaled violation per check family and the tolerance.
    info : dict
        Method- or solver-specific extras (IPOPT iterations, certificate, ...).
    point : ndarray or None
        The solver's flat variable vector of the compiled model the plan came from, for a
        warm start of the same model (``sdlcs.api.solve_compiled(..., start=plan.point)``).
        Not saved to files: a loaded plan has None.
    """

    method: str
    x: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    z: np.ndarray
    y: np.ndarray
    Sigma_x: np.ndarray
    psi: np.ndarray
    tightening: np.ndarray
    alpha: np.ndarray
    kappa: np.ndarray
    zeta: float
    eta: float
    theta: float
    status: str
    objective: float
    bound: float
    gap: float
    nodes: int
    build_time: float
    solve_time: float
    solver: str
    solver_version: str
    system: SDLCS
    task: Task
    library_version: str = field(default_factory=library_version)
    options: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    verification: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    point: np.ndarray | None = field(default=None, repr=False)

    @property
    def N(self) -> int:
        """Horizon."""
        return int(self.u.shape[0])

    @property
    def delta(self) -> float:
        """The Δ the plan was made for."""
        return self.task.delta

    def summary(self) -> dict[str, Any]:
        """Scalars for tables and ``--json``."""
        def f(v: float) -> float | None:
            return None if v is None or not np.isfinite(v) else float(v)
        return {"system": self.system.name, "method": self.method, "delta": self.task.delta, "status": self.status,
                "objective": f(self.objective), "bound": f(self.bound), "gap": f(self.gap), "nodes": self.nodes,
                "solver": self.solver, "solver_version": self.solver_version, "build_time": self.build_time,
                "solve_time": self.solve_time}

    def __repr__(self) -> str:
        return (f"Plan(system={self.system.name!r}, method={self.method!r}, Δ={self.task.delta:g}, "
                f"status={self.status!r}, objective={self.objective:.6g}, gap={self.gap:.2g}, solver={self.solver!r})")

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><th style='text-align:left'>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                       for k, v in self.summary().items())
        return f"<table><caption>sdlcs Plan</caption>{rows}</table>"

    # ------------------------------------------------------------------ I/O
    def manifest(self) -> dict[str, Any]:
        """The JSON manifest (everything but the arrays)."""
        return {
            "format": PLAN_FORMAT, "kind": "sdlcs.plan", "method": self.method, "status": self.status,
            "objective": _num(self.objective), "bound": _num(self.bound), "gap": _num(self.gap), "nodes": self.nodes,
            "build_time": self.build_time, "solve_time": self.solve_time, "solver": self.solver,
            "solver_version": self.solver_version, "library_version": self.library_version,
            "python": platform.python_version(), "zeta": self.zeta, "eta": self.eta, "theta": self.theta,
            "system": self.system.to_dict(), "task": self.task.to_dict(), "options": jsonable(self.options),
            "settings": jsonable(self.settings), "verification": jsonable(self.verification),
            "info": jsonable(self.info),
        }

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz, arrays and embedded manifest) and ``path`` with suffix .json.

        Returns the path of the ``.npz``.
        """
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAYS}
        arrays.update({f"system.{k}": v for k, v in self.system.arrays().items()})
        return save_npz(path, arrays, self.manifest())

    @classmethod
    def load(cls, path: str | Path) -> "Plan":
        """Read a plan written by :meth:`save`.

        Raises
        ------
        PlanFileError
            Missing or corrupt file, or a plan of an incompatible format version.
        """
        arrays, man = load_npz(path, "plan", PLAN_FORMAT, f"create one with 'sdlcs solve SYSTEM --out {path}'")
        missing = [k for k in _ARRAYS if k not in arrays]
        if missing:
            raise PlanFileError(f"{str(path)!r} lacks arrays {missing}; the file is truncated or corrupt")
        try:
            system = system_from_arrays(man["system"], arrays)
            task = Task.from_dict(man["task"])
            return cls(method=man["method"], **{k: arrays[k] for k in _ARRAYS}, zeta=man["zeta"], eta=man["eta"],
                       theta=man["theta"], status=man["status"], objective=_unnum(man["objective"]),
                       bound=_unnum(man["bound"]), gap=_unnum(man["gap"]), nodes=int(man["nodes"]),
                       build_time=man["build_time"], solve_time=man["solve_time"], solver=man["solver"],
                       solver_version=man["solver_version"], system=system, task=task,
                       library_version=man["library_version"], options=man.get("options", {}),
                       settings=man.get("settings", {}), verification=man.get("verification", {}),
                       info=man.get("info", {}))
        except (KeyError, TypeError) as exc:
            raise PlanFileError(f"{str(path)!r}: the manifest lacks or garbles {exc}; the file is corrupt") from None


def system_from_arrays(sd: dict[str, Any], arrays: dict[str, np.ndarray], prefix: str = "system.") -> SDLCS:
    """Rebuild an :class:`SDLCS` from its saved arrays and its ``to_dict`` description."""
    sys_arrays = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    return SDLCS(**sys_arrays, shared=[[tuple(e) for e in g] for g in sd.get("shared", [])],
                 shared_signs=sd.get("shared_signs"),
                 state_names=sd.get("state_names"), input_names=sd.get("input_names"),
                 contact_names=sd.get("contact_names"), name=sd.get("name", "system"))


def _num(v: float) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _unnum(v: float | None) -> float:
    return float("nan") if v is None else float(v)
