"""What a Drake-built system is made of, as plain values (no pydrake needed).

A :class:`DrakeModel` names a robot description (URDF or SDF), the contacts to model (pairs
of collision geometries, each with a stiffness and a friction coefficient), the nominal
point of the linearization, the time step and scheme, and the standard deviations of
physical parameters (:class:`ParameterStd`).  System files write it as a ``[system.drake]``
table (:mod:`sdlcs.io.files.drake`); :func:`sdlcs.drake.build_system` turns it into an
:class:`~sdlcs.model.system.SDLCS`, and :class:`sdlcs.drake.DrakeSimulator` replays plans
in Drake's own simulator from the same value.

Everything here is JSON-ready (:meth:`DrakeModel.to_dict`), so a plan file can carry the
model it was made for.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from sdlcs.errors import DrakeNotAvailableError, ModelError

__all__ = ["SCHEMES", "CONTACT_SOLVERS", "PARAMETER_KINDS", "ContactSpec", "ParameterStd", "DrakeModel",
           "DrakeNotAvailableError", "require_pydrake", "INSTALL_HINT"]

#: Time-stepping schemes of :func:`sdlcs.drake.lcs_from_plant` (docs/drake.md gives their equations).
SCHEMES = ("stewart-trinkle", "euler")
#: Drake's discrete contact solvers (``DiscreteContactApproximation``) the replay may use.
CONTACT_SOLVERS = ("tamsi", "lagged", "sap", "similar")
#: Physical parameters whose std a model may give.
PARAMETER_KINDS = ("friction", "stiffness", "offset", "mass")
#: What fixes a missing pydrake.
INSTALL_HINT = "pip install 'sdlcs[drake]' (or pip install drake)"


def require_pydrake() -> Any:
    """Import pydrake, or raise :class:`DrakeNotAvailableError` with the install command."""
    try:
        import pydrake  # noqa: F401
        import pydrake.multibody.plant  # noqa: F401
    except ImportError as exc:
        raise DrakeNotAvailableError(f"Drake models need pydrake, which is not installed ({exc}); "
                                     f"{INSTALL_HINT}") from None
    return pydrake


@dataclass(frozen=True)
class ContactSpec:
    """One contact: a pair of collision geometries of the model.

    Attributes
    ----------
    name : str
        Names the contact's rows (the normal row is ``name``).
    geometry_a, geometry_b : str
        A collision geometry (its name in the URDF/SDF, with or without the model's scope)
        or a body with exactly one collision geometry.  The signed distance is measured from
        B to A; the contact force pushes A out of B.
    stiffness : float
        Compliance ``F_nn = 1/k`` (N/m); ``inf`` for a rigid contact.
    friction : float
        Coulomb coefficient μ; 0 gives a frictionless contact (no tangential rows).
    directions : int
        Edges of the polyhedral friction cone (2 for planar motion, along ``tangent``).
    tangent : tuple of float or None
        A world direction whose projection on the tangent plane is the first edge (default:
        the world x axis, or y where the normal is along x).
    """

    name: str
    geometry_a: str
    geometry_b: str
    stiffness: float = math.inf
    friction: float = 0.0
    directions: int = 2
    tangent: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        where = f"contact {self.name!r}: "
        if not (self.stiffness > 0):
            raise ModelError(f"{where}stiffness must be positive (N/m), got {self.stiffness!r}; omit it for a rigid "
                             "contact")
        if not (math.isfinite(self.friction) and self.friction >= 0):
            raise ModelError(f"{where}friction must be a coefficient >= 0, got {self.friction!r}")
        if self.friction > 0 and (int(self.directions) != self.directions or self.directions < 2):
            raise ModelError(f"{where}directions must be an integer >= 2 (edges of the friction cone), "
                             f"got {self.directions!r}")
        if self.tangent is not None and (len(self.tangent) != 3 or not all(math.isfinite(t) for t in self.tangent)):
            raise ModelError(f"{where}tangent must be a world direction [x, y, z], got {self.tangent!r}")

    @property
    def row_names(self) -> tuple[str, ...]:
        """The names of this contact's complementarity rows: normal, then slip and the cone edges."""
        if self.friction == 0:
            return (self.name,)
        edges = ("t+", "t-") if self.directions == 2 else tuple(f"t{j + 1}" for j in range(self.directions))
        return (self.name, f"{self.name} slip", *(f"{self.name} {e}" for e in edges))


@dataclass(frozen=True)
class ParameterStd:
    """The std of one physical parameter, which becomes one draw of the SDLCS.

    Attributes
    ----------
    kind : {"friction", "stiffness", "offset", "mass"}
        ``friction``: μ of the contacts; ``stiffness``: k (N/m) of the contacts; ``offset``:
        a shift (m) of the contacts' signed distances (a geometry moved along the normal);
        ``mass``: the mass (kg) of a body.
    std : float
        Standard deviation, in the parameter's unit.
    contacts : tuple of str
        The contacts it acts on (one value shared by all of them: one draw).
    body : str or None
        For ``mass``: the body.
    name : str
        Used in reports (default: kind and target).
    """

    kind: str
    std: float
    contacts: tuple[str, ...] = ()
    body: str | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in PARAMETER_KINDS:
            raise ModelError(f"parameter {self.name or self.kind!r}: kind must be one of {', '.join(PARAMETER_KINDS)}, "
                             f"got {self.kind!r}")
        if not (math.isfinite(self.std) and self.std >= 0):
            raise ModelError(f"parameter {self.label!r}: std must be a finite number >= 0, got {self.std!r}")
        if self.kind == "mass":
            if not self.body or self.contacts:
                raise ModelError(f"parameter {self.label!r}: a mass names one body (body = \"...\") and no contacts")
        elif not self.contacts or self.body is not None:
            raise ModelError(f"parameter {self.label!r}: a {self.kind} names the contacts it acts on "
                             "(contacts = [\"...\"]) and no body")

    @property
    def label(self) -> str:
        """A readable name: ``name``, else ``kind(target)``."""
        if self.name:
            return self.name
        return f"{self.kind}({self.body if self.kind == 'mass' else ', '.join(self.contacts)})"


@dataclass(frozen=True)
class DrakeModel:
    """A system built from a Drake ``MultibodyPlant`` (see the module docstring).

    Attributes
    ----------
    model : str
        Path of the URDF or SDF file (absolute once resolved by the file loader).
    dt : float
        Time step of the LCS (and of the Drake replay, divided by ``substeps``).
    contacts : tuple of ContactSpec
    scheme : {"stewart-trinkle", "euler"}
        See :func:`sdlcs.drake.lcs_from_plant`.
    q, v, u : tuple of float or None
        Nominal positions, velocities and inputs of the linearization (default 0).
    inputs : tuple of str or None
        Actuators, in the order of u (default: all, in the plant's order).
    parameters : tuple of ParameterStd
    W, V : list or None
        Covariances of the additive noise (as for any SDLCS), nested lists.
    state_names : tuple of str or None
        Names of the states [q; v] (default: Drake's position and velocity names).
    substeps : int
        Drake steps per LCS step in the replay.
    contact_solver : {"tamsi", "lagged", "sap", "similar"}
        Drake's discrete contact solver in the replay (docs/drake.md: SAP's and "similar"'s
        convex approximation lifts a sliding body off its support, at μ times its speed).
    name : str
    """

    model: str
    dt: float
    contacts: tuple[ContactSpec, ...]
    scheme: str = "stewart-trinkle"
    q: tuple[float, ...] | None = None
    v: tuple[float, ...] | None = None
    u: tuple[float, ...] | None = None
    inputs: tuple[str, ...] | None = None
    parameters: tuple[ParameterStd, ...] = ()
    W: Any = None
    V: Any = None
    state_names: tuple[str, ...] | None = None
    substeps: int = 1
    contact_solver: str = "tamsi"
    name: str = "drake system"

    def __post_init__(self) -> None:
        where = f"drake model {self.name!r}: "
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ModelError(f"{where}dt must be a positive time step in seconds, got {self.dt!r}")
        if self.scheme not in SCHEMES:
            raise ModelError(f"{where}scheme must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")
        if not self.contacts:
            raise ModelError(f"{where}needs at least one contact (a pair of collision geometries)")
        names = [c.name for c in self.contacts]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ModelError(f"{where}the contact name {dup[0]!r} appears twice; names must be unique")
        if self.contact_solver not in CONTACT_SOLVERS:
            raise ModelError(f"{where}contact_solver must be one of {', '.join(CONTACT_SOLVERS)}, got "
                             f"{self.contact_solver!r}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ModelError(f"{where}substeps must be a positive integer, got {self.substeps!r}")
        if self.scheme == "euler":
            rigid = [c.name for c in self.contacts if not math.isfinite(c.stiffness)]
            if rigid:
                raise ModelError(f"{where}the euler scheme measures the gap at the current state (eq. (1b)), which "
                                 f"leaves a rigid contact's force undetermined; give contact {rigid[0]!r} a stiffness "
                                 "or use scheme = \"stewart-trinkle\"")
        known = set(names)
        for p in self.parameters:
            for c in p.contacts:
                if c not in known:
                    raise ModelError(f"{where}parameter {p.label!r} names the contact {c!r}; the contacts are "
                                     f"{', '.join(names)}")
            if p.kind == "stiffness":
                rigid = [c for c in p.contacts if not math.isfinite(self.contact(c).stiffness)]
                if rigid:
                    raise ModelError(f"{where}parameter {p.label!r}: contact {rigid[0]!r} is rigid; give it a "
                                     "stiffness to make the stiffness uncertain")
            if p.kind == "friction":
                fl = [c for c in p.contacts if self.contact(c).friction == 0]
                if fl:
                    raise ModelError(f"{where}parameter {p.label!r}: contact {fl[0]!r} is frictionless (friction = 0); "
                                     "give it a friction coefficient to make it uncertain")

    def contact(self, name: str) -> ContactSpec:
        """The contact called ``name``."""
        for c in self.contacts:
            if c.name == name:
                return c
        raise ModelError(f"drake model {self.name!r}: no contact {name!r}; the contacts are "
                         f"{', '.join(c.name for c in self.contacts)}")

    @property
    def row_names(self) -> tuple[str, ...]:
        """Names of all complementarity rows, contact by contact."""
        return tuple(r for c in self.contacts for r in c.row_names)

    @property
    def suffix(self) -> str:
        """``.urdf`` or ``.sdf`` (lower case)."""
        return Path(self.model).suffix.lower()

    def replace(self, **changes: Any) -> "DrakeModel":
        """A copy with some fields changed (checked again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (see :meth:`from_dict`)."""
        d = asdict(self)
        for c in d["contacts"]:
            c["stiffness"] = None if not math.isfinite(c["stiffness"]) else c["stiffness"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "DrakeModel":
        """The model written by :meth:`to_dict`."""
        try:
            contacts = tuple(ContactSpec(**{**c, "stiffness": math.inf if c.get("stiffness") is None else c["stiffness"],
                                            "tangent": None if c.get("tangent") is None else tuple(c["tangent"])})
                             for c in d["contacts"])
            params = tuple(ParameterStd(**{**p, "contacts": tuple(p.get("contacts", ()))})
                           for p in d.get("parameters", ()))
            tup = {k: (None if d.get(k) is None else tuple(d[k])) for k in ("q", "v", "u", "inputs", "state_names")}
            rest = {k: d[k] for k in ("model", "dt", "scheme", "W", "V", "substeps", "contact_solver", "name") if k in d}
            return cls(contacts=contacts, parameters=params, **tup, **rest)
        except (KeyError, TypeError) as exc:
            raise ModelError(f"a stored Drake model lacks or garbles {exc}; re-create the plan from its system file") \
                from None

