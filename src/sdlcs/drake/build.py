"""Build a Drake diagram (MultibodyPlant + SceneGraph) from a :class:`~sdlcs.drake.spec.DrakeModel`.

One function, :func:`build_plant`, serves both halves of :mod:`sdlcs.drake`: the
linearization (:mod:`sdlcs.drake.lcs`) and the replay in Drake's simulator
(:mod:`sdlcs.drake.simulate`).  Physical parameter values (masses, stiffnesses, friction
coefficients, gap offsets) other than the nominal ones are set in the diagram's context by
:func:`apply_values`, so one diagram serves every Monte Carlo sample of the replay.

Contact in the plant is Drake's compliant *point* contact with the discrete solver the
model names (``DrakeModel.contact_solver``, default TAMSI), no dissipation, and collisions
only between the pairs the model names.  Drake combines the stiffness of two geometries in series,
``k = k_a k_b / (k_a + k_b)``, and their friction as ``2 μ_a μ_b / (μ_a + μ_b)``; each
geometry gets the value that makes every named pair's combination the contact's own
(:func:`geometry_materials`).  A rigid contact (no stiffness) gets :data:`RIGID_STIFFNESS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sdlcs.drake.spec import DrakeModel, require_pydrake
from sdlcs.errors import ModelError

__all__ = ["BuiltPlant", "build_plant", "apply_values", "geometry_materials", "RIGID_STIFFNESS", "HUB_FACTOR"]

#: Point-contact stiffness (N/m) that Drake's replay gives a contact the model calls rigid.
RIGID_STIFFNESS = 1e6
#: A geometry in several contacts gets this many times the largest of their values.
HUB_FACTOR = 1e3


@dataclass
class BuiltPlant:
    """A finalized plant with its diagram, and the geometries of each contact.

    Attributes
    ----------
    diagram, plant, scene_graph : pydrake objects
    context : pydrake Context
        The diagram's context, with the parameter values applied.
    plant_context : pydrake Context
        The plant's sub-context of ``context``.
    pairs : list of (GeometryId, GeometryId)
        Geometry A and B of each contact, in the model's order.
    actuators : list of int
        Actuator indices in the order of u.
    masses : dict
        The default mass of each body whose mass is uncertain.
    poses : dict
        The pose of each contact's geometry B in its frame, as built.
    normals : dict
        The contact normals at the nominal point (needed for offsets).
    """

    diagram: Any
    plant: Any
    scene_graph: Any
    context: Any
    plant_context: Any
    pairs: list[tuple[Any, Any]]
    actuators: list[int]
    masses: dict[str, float]
    poses: dict[Any, Any]
    normals: dict[str, np.ndarray]

    def query(self) -> Any:
        """The geometry QueryObject at the plant context's current state."""
        return self.plant.get_geometry_query_input_port().Eval(self.plant_context)


def geometry_materials(model: DrakeModel, pairs: list[tuple[Any, Any]], stiffness: Mapping[str, float],
                       friction: Mapping[str, float]) -> dict[Any, tuple[float, float]]:
    """Per-geometry (point stiffness, friction) whose pairwise combinations are the contacts' values.

    A geometry in one contact shares the value with the other geometry of that contact
    (``2k`` each; ``μ`` each); a geometry in several contacts (a "hub", say a fingertip
    touching two walls) gets :data:`HUB_FACTOR` times the largest value, and its partners
    the value that gives their contact's exact combination.  Two hubs in one contact have no
    such solution and are refused.
    """
    count: dict[Any, int] = {}
    for a, b in pairs:
        count[a] = count.get(a, 0) + 1
        count[b] = count.get(b, 0) + 1
    out: dict[Any, list[float]] = {}
    hubs = {g for g, n in count.items() if n > 1}
    k_hub = HUB_FACTOR * max(stiffness.values())
    mu_hub = HUB_FACTOR * max(max(friction.values()), 1.0)
    for (a, b), c in zip(pairs, model.contacts):
        k, mu = stiffness[c.name], friction[c.name]
        if a in hubs and b in hubs:
            raise ModelError(f"contact {c.name!r}: both of its geometries are in other contacts too, so Drake's "
                             "pairwise combination of stiffness and friction cannot give every contact its own value; "
                             "give each contact a geometry of its own")
        if a not in hubs and b not in hubs:
            out[a] = [2.0 * k, mu]
            out[b] = [2.0 * k, mu]
            continue
        hub, other = (a, b) if a in hubs else (b, a)
        out[hub] = [k_hub, mu_hub]
        out[other] = [k * k_hub / (k_hub - k), 0.0 if mu == 0 else mu * mu_hub / (2.0 * mu_hub - mu)]
    for (a, b), c in zip(pairs, model.contacts):  # a hub's friction must give 0 where a contact is frictionless
        if friction[c.name] == 0 and (a in hubs or b in hubs):
            hub = a if a in hubs else b
            if any(friction[o.name] > 0 for (p, q), o in zip(pairs, model.contacts) if hub in (p, q)):
                other = b if hub == a else a
                out[other][1] = 0.0
    return {g: (v[0], v[1]) for g, v in out.items()}


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:300] if text else type(exc).__name__


def _find_geometry(name: str, geoms: dict[str, Any], bodies: dict[str, list[Any]], contact: str,
                   model: DrakeModel) -> Any:
    """The GeometryId that ``name`` means: a collision geometry (scoped or not) or a body with one."""
    if name in geoms:
        return geoms[name]
    short = {k.split("::")[-1]: v for k, v in geoms.items()}
    matches = [k for k in geoms if k.split("::")[-1] == name]
    if len(matches) == 1:
        return short[name]
    if name in bodies:
        gl = bodies[name]
        if len(gl) == 1:
            return gl[0]
        if not gl:
            raise ModelError(f"contact {contact!r}: the body {name!r} of {Path(model.model).name} has no collision "
                             "geometry; add a <collision> to it or name a geometry that has one")
        raise ModelError(f"contact {contact!r}: the body {name!r} has {len(gl)} collision geometries; name one of "
                         f"them: {', '.join(sorted(k.split('::')[-1] for k, v in geoms.items() if v in gl))}")
    known = sorted({k.split("::")[-1] for k in geoms})
    import difflib

    close = difflib.get_close_matches(name, known + sorted(bodies), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    listed = ", ".join(known) if known else "none"
    raise ModelError(f"contact {contact!r}: no collision geometry or body named {name!r} in "
                     f"{Path(model.model).name}{hint} (its collision geometries: {listed})")


def build_plant(model: DrakeModel, values: Mapping[str, float] | None = None, *, time_step: float = 0.0,
                offsets_normals: Mapping[str, np.ndarray] | None = None) -> BuiltPlant:
    """Parse the model, set the contact materials and parameter values, and finalize the diagram.

    Parameters
    ----------
    model : DrakeModel
    values : mapping, optional
        Values of physical parameters by :attr:`ParameterStd.label` other than the nominal
        ones (a mass in kg, a stiffness in N/m, a friction coefficient, an offset in m).
    time_step : float
        0 for a continuous plant (the linearization), else the discrete step of the replay.
    offsets_normals : mapping, optional
        The contact normal (world) of each contact at the nominal point; needed to apply an
        offset (geometry B is moved by the offset along minus the normal).
    """
    require_pydrake()
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, Role, RoleAssign
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ContactModel, DiscreteContactApproximation
    from pydrake.systems.framework import DiagramBuilder

    values = dict(values or {})
    path = Path(model.model)
    if not path.is_file():
        raise ModelError(f"drake model {model.name!r}: the robot description {str(path)!r} does not exist; give the "
                         "path of a URDF or SDF file (relative to the system file's folder)")
    if model.suffix not in (".urdf", ".sdf"):
        raise ModelError(f"drake model {model.name!r}: {path.name!r} is neither a URDF (.urdf) nor an SDF (.sdf) file")
    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(builder, time_step=float(time_step))
    try:
        Parser(plant).AddModels(str(path))
    except Exception as exc:  # Drake's parser raises RuntimeError with a long text
        raise ModelError(f"drake model {model.name!r}: Drake cannot read {path.name}: {_short(exc)}") from None
    inspector = sg.model_inspector()
    geoms: dict[str, Any] = {}
    bodies: dict[str, list[Any]] = {}
    for gid in inspector.GetAllGeometryIds(Role.kProximity):
        geoms[inspector.GetName(gid)] = gid
    from pydrake.multibody.tree import BodyIndex

    for bi in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(bi))
        bodies.setdefault(body.name(), [])
        fid = plant.GetBodyFrameIdIfExists(body.index())
        if fid is not None:
            bodies[body.name()] = list(inspector.GetGeometries(fid, Role.kProximity))
    pairs = [(_find_geometry(c.geometry_a, geoms, bodies, c.name, model),
              _find_geometry(c.geometry_b, geoms, bodies, c.name, model)) for c in model.contacts]
    for (a, b), c in zip(pairs, model.contacts):
        if a == b:
            raise ModelError(f"contact {c.name!r}: geometry_a and geometry_b are the same geometry; a contact is "
                             "between two geometries")
    mats = geometry_materials(model, pairs, *_contact_values(model, {})[:2])
    src = plant.get_source_id()
    for gid, (k, mu) in mats.items():
        sg.AssignRole(src, gid, _material(k, mu), RoleAssign.kReplace)
    all_ids = GeometrySet(list(geoms.values()))
    cfm = sg.collision_filter_manager()
    cfm.Apply(CollisionFilterDeclaration().ExcludeWithin(all_ids))
    for a, b in pairs:
        cfm.Apply(CollisionFilterDeclaration().AllowBetween(GeometrySet(a), GeometrySet(b)))
    plant.set_contact_model(ContactModel.kPoint)
    if time_step > 0:
        approx = {"tamsi": DiscreteContactApproximation.kTamsi, "lagged": DiscreteContactApproximation.kLagged,
                  "sap": DiscreteContactApproximation.kSap, "similar": DiscreteContactApproximation.kSimilar}
        plant.set_discrete_contact_approximation(approx[model.contact_solver])
    try:
        plant.Finalize()
    except Exception as exc:
        raise ModelError(f"drake model {model.name!r}: Drake cannot finalize the plant of {path.name}: "
                         f"{_short(exc)}") from None
    # actuators in the order of u
    act_names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    act_idx = list(range(len(act_names)))
    if model.inputs is not None:
        act_idx = []
        for nm in model.inputs:
            if nm not in act_names:
                raise ModelError(f"drake model {model.name!r}: no actuator named {nm!r} in {path.name}; its actuators "
                                 f"are {', '.join(act_names) or 'none'}")
            act_idx.append(act_names.index(nm))
    if not act_idx:
        raise ModelError(f"drake model {model.name!r}: {path.name} has no actuator, so there is nothing to plan; add a "
                         "<transmission> (URDF) or a <drake:joint_actuator> (SDF)")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(context)
    for p in model.parameters:
        if p.kind == "mass" and not plant.HasBodyNamed(p.body):
            raise ModelError(f"parameter {p.label!r}: no body named {p.body!r} in {path.name}; its bodies are "
                             f"{', '.join(sorted(b for b in bodies if b != 'world'))}")
    built = BuiltPlant(diagram=diagram, plant=plant, scene_graph=sg, context=context, plant_context=pc, pairs=pairs,
                       actuators=act_idx, masses={p.body: plant.GetBodyByName(p.body).default_mass()
                                                  for p in model.parameters if p.kind == "mass"},
                       poses={b: inspector.GetPoseInFrame(b) for _, b in pairs}, normals=dict(offsets_normals or {}))
    if values:
        apply_values(built, model, values)
    return built


def _material(k: float, mu: float) -> Any:
    from pydrake.geometry import AddContactMaterial, ProximityProperties
    from pydrake.multibody.plant import CoulombFriction

    props = ProximityProperties()
    AddContactMaterial(dissipation=0.0, point_stiffness=float(k), friction=CoulombFriction(mu, mu), properties=props)
    props.AddProperty("material", "relaxation_time", 0.0)
    return props


def _contact_values(model: DrakeModel, values: Mapping[str, float]) -> tuple[dict[str, float], dict[str, float],
                                                                               dict[str, float], dict[str, float]]:
    """Stiffness (rigid -> :data:`RIGID_STIFFNESS`), friction and offset of each contact, and masses by body."""
    stiff = {c.name: c.stiffness for c in model.contacts}
    fric = {c.name: c.friction for c in model.contacts}
    offset = {c.name: 0.0 for c in model.contacts}
    masses: dict[str, float] = {}
    for p in model.parameters:
        if p.label not in values:
            continue
        val = float(values[p.label])
        if p.kind == "mass":
            masses[p.body] = val  # type: ignore[index]
        for c in p.contacts:
            {"stiffness": stiff, "friction": fric, "offset": offset}[p.kind][c] = val
    for name, k in stiff.items():
        if not k > 0:
            raise ModelError(f"contact {name!r}: a sampled stiffness is {k:g} <= 0; its std is too large for its value")
    for bname, m in masses.items():
        if not m > 0:
            raise ModelError(f"body {bname!r}: a sampled mass is {m:g} <= 0; its std is too large for its value")
    fric = {n: max(mu, 0.0) for n, mu in fric.items()}
    k_use = {n: (RIGID_STIFFNESS if not math.isfinite(k) else k) for n, k in stiff.items()}
    return k_use, fric, offset, masses


def apply_values(built: BuiltPlant, model: DrakeModel, values: Mapping[str, float]) -> None:
    """Set the physical parameters of ``built``'s context: ``values`` by label, the nominal value for the others.

    Masses go into the plant's context (``RigidBody.SetMass``); stiffness and friction into
    the SceneGraph context's proximity properties, offsets into its geometry poses (geometry
    B moved along minus the contact normal), so one diagram serves every Monte Carlo sample.
    """
    from pydrake.geometry import RoleAssign
    from pydrake.math import RigidTransform

    k_use, fric, offset, masses = _contact_values(model, values)
    plant, sg = built.plant, built.scene_graph
    for bname, m0 in built.masses.items():
        plant.GetBodyByName(bname).SetMass(built.plant_context, masses.get(bname, m0))
    sgc = sg.GetMyMutableContextFromRoot(built.context)
    src = plant.get_source_id()
    if any(p.kind in ("stiffness", "friction") for p in model.parameters):
        for gid, (k, mu) in geometry_materials(model, built.pairs, k_use, fric).items():
            sg.AssignRole(sgc, src, gid, _material(k, mu), RoleAssign.kReplace)
    shifted = [c for p in model.parameters if p.kind == "offset" for c in p.contacts]
    if shifted:
        inspector = sg.model_inspector()
        fixed = {b.index() for b in plant.GetBodiesWeldedTo(plant.world_body())}
        for (a, b), c in zip(built.pairs, model.contacts):
            if c.name not in shifted:
                continue
            if c.name not in built.normals:
                raise ModelError(f"contact {c.name!r}: an offset needs the contact normal at the nominal point")
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(b))
            if body.index() not in fixed:
                raise ModelError(f"contact {c.name!r}: an offset moves geometry B, which must be fixed to the world "
                                 "(a wall, a table); name the fixed geometry second")
            R_WB = plant.EvalBodyPoseInWorld(built.plant_context, body).rotation()
            X0 = built.poses[b]
            shift_B = R_WB.inverse() @ (-offset[c.name] * np.asarray(built.normals[c.name], float))
            X_new = RigidTransform(X0.rotation(), X0.translation() + shift_B)
            sg.ChangeShape(sgc, src, b, inspector.GetShape(b), X_new)
