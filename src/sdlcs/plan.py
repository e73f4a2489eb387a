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
from typing import TYPE_CHECKING, Any

import numpy as np

from sdlcs.io.npz import jsonable, load_npz, save_npz
from sdlcs.errors import PlanFileError, SdlcsError
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task

if TYPE_CHECKING:  # pragma: no cover
    from sdlcs.io.manifests import PlanManifest

__all__ = ["Plan", "PLAN_FORMAT", "MAX_PLAN_BYTES", "MAX_PLAN_MAGNITUDE", "LOAD_TOL_FACTOR",
           "library_version", "system_from_arrays"]

#: Version of the plan file layout; a file with another major version is refused.
PLAN_FORMAT = "1.0"
#: Largest plan file read, unpacked (bytes): a horizon of 1000 steps with 100 states takes 80 MB.
MAX_PLAN_BYTES = 512 * 2 ** 20
#: Largest magnitude of a number in a loaded plan (that of system files' entries).
MAX_PLAN_MAGNITUDE = 1e100
#: A loaded plan must meet the model checks to this multiple of the tolerance it was verified with.
LOAD_TOL_FACTOR = 10.0

_ARRAYS = ("x", "u", "lam", "z", "y", "Sigma_x", "psi", "tightening", "alpha", "kappa")
#: The system's arrays in a plan file, with their dimensions.
_SYSTEM_ARRAYS = {"A": ("nx", "nx"), "B": ("nx", "nu"), "C": ("nx", "nc"), "g": ("nx",), "D": ("nc", "nx"),
                  "E": ("nc", "nu"), "F": ("nc", "nc"), "h": ("nc",), "W": ("nx", "nx"), "V": ("nc", "nc"),
                  "std_C": ("nx", "nc"), "std_F": ("nc", "nc"), "std_h": ("nc",)}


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
        """Read a plan written by :meth:`save`, and check that it is one.

        The manifest (inside the ``.npz``, and the ``.json`` beside it when it is there) is
        checked field by field, the arrays against the sizes it states, the system and the
        task are rebuilt (and so validated), every number must be finite and at most 1e100
        in size, and the plan must still satisfy the model it was verified against when it
        was made: x̄_0 = x0, the dynamics (14b), the input box and λ bounds (14d), and
        ȳ = D x̄ + E u + F λ + h, to the tolerance it was verified with.

        Raises
        ------
        PlanFileError
            Missing or corrupt file, a plan of an incompatible format version, a manifest
            that is incomplete or disagrees with the arrays (or with the ``.json``), or
            arrays that are not a plan of that system.  The message names the file and
            what is wrong, not the values found.
        """
        from sdlcs.io.manifests import PlanManifest, validate_manifest

        arrays, man = load_npz(path, "plan", PLAN_FORMAT, f"create one with 'sdlcs solve SYSTEM --out {path}'",
                               max_bytes=MAX_PLAN_BYTES)
        name = repr(str(path))
        return cls._from_parts(arrays, man, validate_manifest(man, PlanManifest, name), name)

    @classmethod
    def _from_parts(cls, arrays: dict[str, np.ndarray], man: dict[str, Any], m: PlanManifest, name: str) -> "Plan":
        bad = f"{name}: "
        corrupt = "; the file is corrupt or mixes two plans"
        missing = [k for k in (*_ARRAYS, *(f"system.{a}" for a in _SYSTEM_ARRAYS)) if k not in arrays]
        if missing:
            raise PlanFileError(f"{bad}lacks the arrays {missing}; the file is truncated or corrupt")
        si = m.system
        sizes = {"nx": si.nx, "nu": si.nu, "nc": si.nc}
        for key, dims in _SYSTEM_ARRAYS.items():
            want = tuple(sizes[d] for d in dims)
            got = arrays[f"system.{key}"].shape
            if got != want:
                raise PlanFileError(f"{bad}the manifest describes system {si.name!r} with nx={si.nx}, nu={si.nu}, "
                                    f"nc={si.nc}, but its {key} is {_shape(got)}, not {_shape(want)}{corrupt}")
        for what, names, n in (("state", si.state_names, si.nx), ("input", si.input_names, si.nu),
                               ("contact", si.contact_names, si.nc)):
            if len(names) != n:
                raise PlanFileError(f"{bad}the manifest names {len(names)} {what}s of system {si.name!r}, but the "
                                    f"system has {n}{corrupt}")
        try:
            system = system_from_arrays(man["system"], arrays)
        except SdlcsError as exc:
            raise PlanFileError(f"{bad}its system is not valid: {exc}{corrupt}") from None
        try:
            task = Task.from_dict(man["task"])
            task.check_against(system)
        except (SdlcsError, TypeError, ValueError) as exc:
            raise PlanFileError(f"{bad}its task is not a valid task of system {si.name!r}: "
                                f"{str(exc) if isinstance(exc, SdlcsError) else type(exc).__name__}{corrupt}") from None
        N, L = task.N, len(task.inequalities())
        want = {"x": (N + 1, si.nx), "u": (N, si.nu), "lam": (N, si.nc), "z": (N, si.nc), "y": (N, si.nc),
                "Sigma_x": (N + 1, si.nx, si.nx), "psi": (N, si.nc), "tightening": (L,), "alpha": (L,), "kappa": (L,)}
        for key, shape in want.items():
            got = arrays[key].shape
            if got != shape:
                raise PlanFileError(f"{bad}the array {key} is {_shape(got)}, but a plan of N={N} steps of system "
                                    f"{si.name!r} (nx={si.nx}, nu={si.nu}, nc={si.nc}, {L} state inequalities) has "
                                    f"{_shape(shape)}{corrupt}")
        for key in want:
            a = np.asarray(arrays[key], dtype=float)
            ok = np.isfinite(a) & (np.abs(a) <= MAX_PLAN_MAGNITUDE)
            if not ok.all():
                idx = tuple(int(i) for i in np.argwhere(~ok)[0])
                what = "not finite" if not np.isfinite(a[idx]) else f"larger than {MAX_PLAN_MAGNITUDE:g} in size"
                raise PlanFileError(f"{bad}{key}{list(idx)} is {what}; a plan's numbers are finite and of a sensible "
                                    "size: this is not a plan that sdlcs made, re-create it with 'sdlcs solve'")
        if not np.isin(arrays["z"], (0.0, 1.0)).all():
            raise PlanFileError(f"{bad}the modes z are not all 0 or 1{corrupt}")
        for key in ("zeta", "eta", "theta"):
            if not np.isfinite(getattr(m, key)):
                raise PlanFileError(f"{bad}the manifest's {key} is not finite{corrupt}")
        cls._check_model(arrays, system, task, m, bad)
        return cls(method=m.method, **{k: arrays[k] for k in _ARRAYS}, zeta=m.zeta, eta=m.eta, theta=m.theta,
                   status=m.status, objective=_unnum(m.objective), bound=_unnum(m.bound), gap=_unnum(m.gap),
                   nodes=m.nodes, build_time=m.build_time, solve_time=m.solve_time, solver=m.solver,
                   solver_version=m.solver_version, system=system, task=task, library_version=m.library_version,
                   options=man.get("options", {}), settings=man.get("settings", {}),
                   verification=man.get("verification", {}), info=man.get("info", {}))

    @staticmethod
    def _check_model(arrays: dict[str, np.ndarray], system: SDLCS, task: Task, m: PlanManifest, bad: str) -> None:
        """Hold a loaded plan to the model checks it passed when it was made (:func:`sdlcs.verify.model_checks`)."""
        from sdlcs.verify import VERIFY_TOL, model_checks, scaled_violations

        x, u, lam = arrays["x"], arrays["u"], arrays["lam"]
        u_min, u_max, lam_u, _ = task.bounds(system)
        checks = model_checks(system, task, x, u, lam, u_min, u_max, lam_u)
        y = x[:-1] @ system.D.T + u @ system.E.T + lam @ system.F.T + system.h
        checks["planned gaps y = D x + E u + F λ + h"] = (np.abs(arrays["y"] - y), y)
        recorded = m.verification.get("tol") if isinstance(m.verification, dict) else None
        tol = LOAD_TOL_FACTOR * max(VERIFY_TOL, float(recorded) if isinstance(recorded, (int, float)) else 0.0)
        _, worst, worst_v = scaled_violations(checks)
        if worst_v > tol:
            raise PlanFileError(f"{bad}the plan does not satisfy its own model: {worst} exceeds {tol:g}; it was "
                                "edited, or its system or task is not the one it was made for: re-create it with "
                                "'sdlcs solve'")


def system_from_arrays(sd: dict[str, Any], arrays: dict[str, np.ndarray], prefix: str = "system.") -> SDLCS:
    """Rebuild an :class:`SDLCS` from its saved arrays and its ``to_dict`` description."""
    sys_arrays = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    return SDLCS(**sys_arrays, shared=[[tuple(e) for e in g] for g in sd.get("shared", [])],
                 shared_signs=sd.get("shared_signs"),
                 state_names=sd.get("state_names"), input_names=sd.get("input_names"),
                 contact_names=sd.get("contact_names"), name=sd.get("name", "system"))


def _shape(shape: tuple[int, ...]) -> str:
    return "×".join(str(d) for d in shape) if shape else "a number"


def _num(v: float) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def _unnum(v: float | None) -> float:
    return float("nan") if v is None else float(v)
