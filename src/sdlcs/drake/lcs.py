"""An SDLCS, eq. (3), from a Drake ``MultibodyPlant``: linearized dynamics and contact rows from geometry.

State and input
---------------
``x = [q; v]`` (the plant's positions and velocities, in its order; the joints must have
``q̇ = v``: prismatic, revolute, planar, no quaternion floating bodies), ``u`` the chosen
actuators.  The force λ of each row is a force (N), as in the paper (``C = dt·Cc``).

Dynamics, linearized at (q*, v*, u*)
------------------------------------
``M(q) v̇ = τ_g(q) + B u − C(q, v) v − d ⊙ v + J(q)ᵀ λ`` gives
``a(q, v, u) = M⁻¹(τ_g + B u − C v − d ⊙ v) ≈ c + A_q q + A_v v + B_u u`` (central finite
differences, checked against a step four times longer), with ``M⁻¹ Jᵀ`` taken at the
nominal point.  The velocity update is ``v⁺ = v + dt (c + A_q q + A_v v + B_u u) + dt M⁻¹ Jᵀ λ``.

Contacts, from the geometry
---------------------------
For each named pair of collision geometries (A, B), Drake's signed distance φ (with its
witness points and the normal n from B to A) gives ``J_n = nᵀ (J_A − J_B)``, the derivative
of φ with respect to q.  With friction μ > 0 the cone is a polyhedron of ``d`` edges
``e_j`` in the tangent plane, ``J_j = e_jᵀ (J_A − J_B)``, and the rows of one contact are
(Stewart and Trinkle's LCP, with forces instead of impulses)::

    normal  0 <= λ_n ⊥ φ_next + λ_n / k                >= 0
    slip    0 <= γ   ⊥ μ λ_n − Σ_j λ_j                 >= 0
    edge j  0 <= λ_j ⊥ J_j v⁺ + γ                      >= 0

where ``1/k`` is the compliance of a soft contact (the paper's soft walls, ``F_ii = 1/k``;
0 for a rigid one) and γ (m/s) is the slip speed.  The rows' units are those of the terms:
metres for a normal row, newtons for a slip row, metres per second for an edge row (the
relaxation ε of eq. (12) is read in each row's unit).

Schemes
-------
``"stewart-trinkle"`` (default, the time stepping of Stewart and Trinkle and of C3's
``LCSFactory``): semi-implicit Euler, ``q⁺ = q + dt v⁺``, and the gap at the next step,
``φ_next = φ(q) + dt J_n v⁺``.

``"euler"`` (the paper's eqs. (1)-(3), Sec. V-A): explicit Euler, ``q⁺ = q + dt v``, and
the gap at the current state, ``φ_next = φ(q)`` (eq. (1b): ``y_{k+1} = D x_k + ...``).  It
needs a stiffness on every contact.  The paper's cartpole is this scheme exactly.

Either way, with ``P`` the position rows (``J_n`` on normal rows), ``R`` the velocity rows
(``J_j`` on edge rows, and ``dt J_n`` on normal rows for Stewart-Trinkle) and ``F_0``
the direct terms above::

    D = [P + dt R A_q,  R (I + dt A_v)],   E = dt R B_u,   F = F_0 + dt R M⁻¹ Jᵀ,
    h = φ* − P q* + dt R c.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from sdlcs.drake.spec import ContactSpec, DrakeModel, require_pydrake
from sdlcs.errors import ModelError
from sdlcs.model.system import SDLCS

__all__ = ["lcs_from_plant", "LcsArrays", "linearize", "arrays_at", "checked_jacobian", "DrakeSystem", "build_system",
           "sensitivities", "FD_STEP", "FD_TOL"]

log = logging.getLogger(__name__)

#: Relative step of the central finite differences.
FD_STEP = 1e-6
#: A derivative is refused when two step sizes disagree by more than this (relative).
FD_TOL = 1e-5

_ARRAY_NAMES = ("A", "B", "C", "g", "D", "E", "F", "h")


@dataclass(frozen=True, eq=False)
class LcsArrays:
    """The matrices of eq. (3) built from a plant, and what they were built from.

    Attributes
    ----------
    matrices : dict of str to ndarray
        A, B, C, g, D, E, F, h.
    normals : dict
        The contact normal (world, from B to A) of each contact at the nominal point.
    gaps : dict
        The signed distance φ* of each contact at the nominal point.
    row_names, state_names, input_names : tuple of str
    """

    matrices: dict[str, np.ndarray]
    normals: dict[str, np.ndarray]
    gaps: dict[str, float]
    row_names: tuple[str, ...]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    def arrays(self) -> dict[str, np.ndarray]:
        """The eight matrices by name (a copy of the dict)."""
        return dict(self.matrices)


def checked_jacobian(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, what: str) -> np.ndarray:
    """Central finite-difference Jacobian of ``f`` at ``x0``, checked against a step four times longer.

    The check also compares the forward and backward differences (a kink at ``x0`` itself,
    which central differences of every step size hide).

    Raises
    ------
    ModelError
        Where the two estimates disagree by more than :data:`FD_TOL` (relative to the
        largest entry): ``f`` is not smooth at ``x0`` (a contact switching, a joint limit).
    """
    x0 = np.asarray(x0, dtype=float)
    f0 = np.asarray(f(x0), dtype=float).ravel()
    J1 = np.empty((f0.size, x0.size))
    J4 = np.empty_like(J1)
    kink = np.empty_like(J1)
    for i in range(x0.size):
        h = FD_STEP * max(1.0, abs(x0[i]))
        for J, s in ((J1, h), (J4, 4 * h)):
            xp, xm = x0.copy(), x0.copy()
            xp[i] += s
            xm[i] -= s
            fp, fm = np.asarray(f(xp), float).ravel(), np.asarray(f(xm), float).ravel()
            J[:, i] = (fp - fm) / (2 * s)
            if s == h:
                kink[:, i] = (fp - 2 * f0 + fm) / h   # forward minus backward difference: h f'' if smooth
    scale = max(1.0, float(np.abs(J1).max(initial=0.0)))
    err = max(float(np.abs(J1 - J4).max(initial=0.0)), 1e-2 * float(np.abs(kink).max(initial=0.0)))
    if not np.all(np.isfinite(J1)) or err > FD_TOL * scale:
        raise ModelError(f"{what}: the finite differences of two step sizes disagree by {err:.3g} (relative "
                         f"{err / scale:.3g}); the model is not smooth at the nominal point (a joint limit, a contact "
                         "that switches?): move the nominal point")
    return J1


def _tangents(n: np.ndarray, d: int, hint: Sequence[float] | None) -> np.ndarray:
    """(d, 3) edges of the friction cone: unit vectors at angles 2πj/d in the plane normal to ``n``."""
    ref = np.array(hint, float) if hint is not None else (np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else
                                                           np.array([0, 1.0, 0]))
    t1 = ref - n * (n @ ref)
    if np.linalg.norm(t1) < 1e-9:
        raise ModelError(f"the tangent direction {list(ref)} is along the contact normal {list(np.round(n, 6))}; give "
                         "another tangent")
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    ang = 2 * np.pi * np.arange(d) / d
    return np.cos(ang)[:, None] * t1[None, :] + np.sin(ang)[:, None] * t2[None, :]


def _pairs_from_names(plant: Any, context: Any, contacts: Sequence[ContactSpec]) -> list[tuple[Any, Any]]:
    from pydrake.geometry import Role

    inspector = plant.get_geometry_query_input_port().Eval(context).inspector()
    geoms = {inspector.GetName(g): g for g in inspector.GetAllGeometryIds(Role.kProximity)}
    out = []
    for c in contacts:
        ids = []
        for nm in (c.geometry_a, c.geometry_b):
            hits = [g for k, g in geoms.items() if k == nm or k.split("::")[-1] == nm]
            if len(hits) != 1:
                known = ", ".join(sorted({k.split("::")[-1] for k in geoms})) or "none"
                raise ModelError(f"contact {c.name!r}: no single collision geometry named {nm!r} in the plant "
                                 f"(its collision geometries: {known})")
            ids.append(hits[0])
        out.append((ids[0], ids[1]))
    return out


def linearize(plant: Any, context: Any, contacts: Sequence[ContactSpec], pairs: Sequence[tuple[Any, Any]], *,
              dt: float, scheme: str = "stewart-trinkle", u: Sequence[float] | None = None,
              actuators: Sequence[int] | None = None, offsets: Mapping[str, float] | None = None) -> LcsArrays:
    """The matrices of eq. (3) at the state in ``context`` and the input ``u`` (see the module docstring).

    Parameters
    ----------
    plant : MultibodyPlant (finalized, connected to a SceneGraph)
    context : Context
        The plant's context (a sub-context of its diagram's), holding the nominal q*, v*.
    contacts : sequence of ContactSpec
    pairs : sequence of (GeometryId, GeometryId)
        Geometry A and B of each contact.
    dt : float
    scheme : {"stewart-trinkle", "euler"}
    u : sequence of float, optional
        Nominal input (default 0).
    actuators : sequence of int, optional
        Actuator indices in the order of u (default: all).
    offsets : mapping, optional
        A shift of a contact's signed distance (m), by contact name.
    """
    from pydrake.multibody.tree import JacobianWrtVariable

    nq, nv = plant.num_positions(), plant.num_velocities()
    q0 = np.array(plant.GetPositions(context), float)
    v0 = np.array(plant.GetVelocities(context), float)
    if nq != nv:
        raise ModelError(f"the plant has {nq} positions and {nv} velocities; an LCS state [q; v] needs q̇ = v "
                         "(prismatic, revolute or planar joints; no floating body with a quaternion: use planar joints)")
    for i in range(nv):
        e = np.zeros(nv)
        e[i] = 1.0
        if not np.allclose(plant.MapVelocityToQDot(context, e), e):
            raise ModelError("the plant's q̇ is not v (a ball or floating joint?); an LCS state [q; v] needs "
                             "prismatic, revolute or planar joints")
    Bfull = np.asarray(plant.MakeActuationMatrix(), float)
    act = list(range(Bfull.shape[1])) if actuators is None else list(actuators)
    Bact = Bfull[:, act]
    nu = Bact.shape[1]
    u0 = np.zeros(nu) if u is None else np.asarray(u, float)
    if u0.shape != (nu,):
        raise ModelError(f"the nominal input u has {u0.size} entries; the model has {nu} actuators")
    damping = np.zeros(nv)
    for ji in plant.GetJointIndices():
        j = plant.get_joint(ji)
        if j.num_velocities() > 0:
            damping[j.velocity_start():j.velocity_start() + j.num_velocities()] = j.default_damping_vector()

    def accel(z: np.ndarray) -> np.ndarray:
        q, v, uu = z[:nq], z[nq:nq + nv], z[nq + nv:]
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        M = plant.CalcMassMatrix(context)
        tau = plant.CalcGravityGeneralizedForces(context) + Bact @ uu - plant.CalcBiasTerm(context) - damping * v
        return np.linalg.solve(M, tau)

    z0 = np.concatenate([q0, v0, u0])
    try:
        a0 = accel(z0)
        Jz = checked_jacobian(accel, z0, "the multibody dynamics")
    finally:
        plant.SetPositions(context, q0)
        plant.SetVelocities(context, v0)
    Aq, Av, Bu = Jz[:, :nq], Jz[:, nq:nq + nv], Jz[:, nq + nv:]
    c = a0 - Aq @ q0 - Av @ v0 - Bu @ u0
    Minv = np.linalg.inv(plant.CalcMassMatrix(context))
    # contact kinematics at the nominal point
    query = plant.get_geometry_query_input_port().Eval(context)
    inspector = query.inspector()
    world = plant.world_frame()
    rows_J, rows_P, rows_R, phi_rows, names = [], [], [], [], []
    F0_blocks: list[tuple[int, int, float]] = []
    normals: dict[str, np.ndarray] = {}
    gaps: dict[str, float] = {}
    offsets = dict(offsets or {})
    for cs, (ga, gb) in zip(contacts, pairs):
        try:
            sdp = query.ComputeSignedDistancePairClosestPoints(ga, gb)
        except Exception as exc:
            sa, sb = (type(inspector.GetShape(g)).__name__ for g in (ga, gb))
            raise ModelError(f"contact {cs.name!r}: Drake computes no signed distance between a {sa} and a {sb} "
                             f"({str(exc).splitlines()[0][:120]}); use a sphere, a box or a half space on one side") \
                from None
        if sdp.id_A == ga:
            pA, pB, n = np.array(sdp.p_ACa), np.array(sdp.p_BCb), np.array(sdp.nhat_BA_W)
        else:
            pA, pB, n = np.array(sdp.p_BCb), np.array(sdp.p_ACa), -np.array(sdp.nhat_BA_W)
        Js = []
        for gid, p_G in ((ga, pA), (gb, pB)):
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            p_B = inspector.GetPoseInFrame(gid) @ p_G
            Js.append(np.asarray(plant.CalcJacobianTranslationalVelocity(
                context, JacobianWrtVariable.kV, body.body_frame(), p_B, world, world), float))
        Jrel = Js[0] - Js[1]
        phi = float(sdp.distance) + float(offsets.get(cs.name, 0.0))
        normals[cs.name] = n
        gaps[cs.name] = phi
        Jn = n @ Jrel
        base = len(names)
        names.append(cs.name)
        rows_J.append(Jn)
        rows_P.append(Jn)
        rows_R.append(dt * Jn if scheme == "stewart-trinkle" else np.zeros(nv))
        phi_rows.append(phi)
        if math.isfinite(cs.stiffness):
            F0_blocks.append((base, base, 1.0 / cs.stiffness))
        if cs.friction > 0:
            edges = _tangents(n, int(cs.directions), cs.tangent)
            slip = base + 1
            names += list(cs.row_names[1:])
            rows_J.append(np.zeros(nv))
            rows_P.append(np.zeros(nv))
            rows_R.append(np.zeros(nv))
            phi_rows.append(0.0)
            F0_blocks.append((slip, base, cs.friction))
            for j, e in enumerate(edges):
                r = slip + 1 + j
                Jt = e @ Jrel
                rows_J.append(Jt)
                rows_P.append(np.zeros(nv))
                rows_R.append(Jt)
                phi_rows.append(0.0)
                F0_blocks += [(r, slip, 1.0), (slip, r, -1.0)]
    Jc = np.array(rows_J).reshape(-1, nv)
    P = np.array(rows_P).reshape(-1, nv)
    R = np.array(rows_R).reshape(-1, nv)
    nc = Jc.shape[0]
    F0 = np.zeros((nc, nc))
    for i, j, val in F0_blocks:
        F0[i, j] += val
    MJ = Minv @ Jc.T
    I = np.eye(nv)
    st = scheme == "stewart-trinkle"
    A = np.block([[I + dt * dt * Aq if st else I, dt * I + dt * dt * Av if st else dt * I], [dt * Aq, I + dt * Av]])
    B = np.vstack([dt * dt * Bu if st else np.zeros_like(Bu), dt * Bu])
    C = np.vstack([dt * dt * MJ if st else np.zeros_like(MJ), dt * MJ])
    g = np.concatenate([dt * dt * c if st else np.zeros(nq), dt * c])
    D = np.hstack([P + dt * R @ Aq, R @ (I + dt * Av)])
    E = dt * R @ Bu
    F = F0 + dt * R @ MJ
    h = np.array(phi_rows) - P @ q0 + dt * R @ c
    # Drake's names without the model-instance prefix ("slider_x", "slider_v"), with it where that is ambiguous
    xnames = tuple(plant.GetPositionNames(add_model_instance_prefix=False)
                   + plant.GetVelocityNames(add_model_instance_prefix=False))
    if len(set(xnames)) != len(xnames):
        xnames = tuple(plant.GetPositionNames() + plant.GetVelocityNames())
    act_names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    unames = tuple(act_names[i] for i in act)
    return LcsArrays(matrices={"A": A, "B": B, "C": C, "g": g, "D": D, "E": E, "F": F, "h": h}, normals=normals,
                     gaps=gaps, row_names=tuple(names),
                     state_names=xnames, input_names=unames)


def lcs_from_plant(plant: Any, context: Any, contacts: Sequence[ContactSpec], *, dt: float,
                   scheme: str = "stewart-trinkle", u: Sequence[float] | None = None,
                   actuators: Sequence[int] | None = None, pairs: Sequence[tuple[Any, Any]] | None = None,
                   W: Any = None, V: Any = None, state_names: Sequence[str] | None = None,
                   name: str = "drake system") -> SDLCS:
    """An SDLCS, eq. (3), linearized from a Drake ``MultibodyPlant`` at the state in ``context``.

    The dynamics are linearized at the plant context's q*, v* and the input ``u``; the contact
    rows come from the geometry (signed distances, normal and tangential Jacobians) with the
    polyhedral friction cone and compliance of each :class:`~sdlcs.drake.spec.ContactSpec`,
    in the time-stepping ``scheme`` (module docstring; docs/drake.md).  The result is
    deterministic apart from ``W`` and ``V``; :func:`build_system` adds the parameter stds.

    Parameters
    ----------
    plant : MultibodyPlant
        Finalized and connected to a SceneGraph (built with ``AddMultibodyPlantSceneGraph``).
    context : Context
        The plant's context, a sub-context of its diagram's, at the nominal state.
    contacts : sequence of ContactSpec
        The contacts; their geometry names are looked up in the plant's SceneGraph unless
        ``pairs`` gives the GeometryIds.
    dt : float
        Time step.
    scheme : {"stewart-trinkle", "euler"}
    u : sequence of float, optional
        Nominal input.
    actuators : sequence of int, optional
        Actuator indices in the order of u (default: all).
    pairs : sequence of (GeometryId, GeometryId), optional
    W, V : array_like, optional
        Additive noise covariances (see :class:`~sdlcs.model.system.SDLCS`).
    state_names : sequence of str, optional
        Default: Drake's position and velocity names.
    name : str

    Returns
    -------
    SDLCS
    """
    require_pydrake()
    if scheme not in ("stewart-trinkle", "euler"):
        raise ModelError(f"scheme must be 'stewart-trinkle' or 'euler', got {scheme!r}")
    contacts = tuple(contacts)
    if pairs is None:
        pairs = _pairs_from_names(plant, context, contacts)
    L = linearize(plant, context, contacts, pairs, dt=dt, scheme=scheme, u=u, actuators=actuators)
    return SDLCS(**L.arrays(), W=W, V=V, state_names=tuple(state_names) if state_names else L.state_names,
                 input_names=L.input_names, contact_names=L.row_names, name=name)


@dataclass(frozen=True, eq=False)
class DrakeSystem:
    """An SDLCS built from a :class:`DrakeModel`, with the sensitivities behind its stds.

    Attributes
    ----------
    system : SDLCS
    model : DrakeModel
    nominal : dict
        The nominal value of each uncertain parameter, by label.
    sensitivity : dict
        For each parameter label, the derivative of every matrix of eq. (3) (dict of arrays).
    dropped : dict
        For each parameter label, the matrices among A, B, g, D, E that it moves, which the
        SDLCS of eq. (3) holds deterministic (so its effect there is not in the stds; the
        Drake replay has it), with the largest relative change per unit std.
    normals, gaps : dict
        Contact normals and nominal signed distances.
    """

    system: SDLCS
    model: DrakeModel
    nominal: dict[str, float]
    sensitivity: dict[str, dict[str, np.ndarray]]
    dropped: dict[str, dict[str, float]] = field(default_factory=dict)
    normals: dict[str, np.ndarray] = field(default_factory=dict)
    gaps: dict[str, float] = field(default_factory=dict)


def _nominal_values(model: DrakeModel, plant: Any, context: Any) -> dict[str, float]:
    out: dict[str, float] = {}
    for p in model.parameters:
        if p.kind == "mass":
            try:
                body = plant.GetBodyByName(p.body)
            except Exception:
                from pydrake.multibody.tree import BodyIndex

                names = sorted(plant.get_body(BodyIndex(i)).name() for i in range(1, plant.num_bodies()))
                raise ModelError(f"parameter {p.label!r}: no body named {p.body!r} in "
                                 f"{model.model.rsplit('/', 1)[-1]}; its bodies are {', '.join(names)}") from None
            out[p.label] = float(body.get_mass(context))
        else:
            vals = {c: {"friction": model.contact(c).friction, "stiffness": model.contact(c).stiffness,
                        "offset": 0.0}[p.kind] for c in p.contacts}
            if len(set(vals.values())) > 1:
                raise ModelError(f"parameter {p.label!r}: its contacts have different {p.kind} values {vals}; one "
                                 "parameter (one draw) has one value: give them the same value or one parameter each")
            out[p.label] = next(iter(vals.values()))
    return out


def arrays_at(model: DrakeModel, built: Any, values: Mapping[str, float]) -> LcsArrays:
    """The LCS of ``model`` built in ``built`` with some parameters at other values, by label.

    Masses are set in the plant context and restored; contact values replace the contacts'.
    """
    contacts = list(model.contacts)
    offsets: dict[str, float] = {}
    restore = []
    for p in model.parameters:
        if p.label not in values:
            continue
        val = float(values[p.label])
        if p.kind == "mass":
            body = built.plant.GetBodyByName(p.body)
            restore.append((body, body.get_mass(built.plant_context)))
            body.SetMass(built.plant_context, val)
        for cname in p.contacts:
            i = [c.name for c in contacts].index(cname)
            if p.kind == "offset":
                offsets[cname] = val
            else:
                contacts[i] = _replace_contact(contacts[i], **{p.kind: val})
    try:
        return linearize(built.plant, built.plant_context, contacts, built.pairs, dt=model.dt, scheme=model.scheme,
                         u=model.u, actuators=built.actuators, offsets=offsets)
    finally:
        for body, m in restore:
            body.SetMass(built.plant_context, m)


def _replace_contact(c: ContactSpec, **kw: float) -> ContactSpec:
    from dataclasses import replace

    return replace(c, **kw)


def sensitivities(model: DrakeModel, built: Any, nominal: Mapping[str, float]) -> dict[str, dict[str, np.ndarray]]:
    """Derivatives of the matrices of eq. (3) with respect to each uncertain parameter.

    Central finite differences of the whole construction (:func:`linearize`) with the step
    ``1e-4`` times the parameter's size (its nominal value, or ten stds for an offset), checked
    against a step four times longer (:data:`FD_TOL`).
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    for p in model.parameters:
        p0 = float(nominal[p.label])
        size = abs(p0) if p.kind != "offset" else max(10 * p.std, 1e-6)
        est = []
        for step in (1e-4 * size, 4e-4 * size):
            hi = arrays_at(model, built, {p.label: p0 + step}).arrays()
            lo = arrays_at(model, built, {p.label: p0 - step}).arrays()
            est.append({k: (hi[k] - lo[k]) / (2 * step) for k in _ARRAY_NAMES})
        scale = max(max(float(np.abs(v).max(initial=0.0)) for v in est[0].values()), 1e-300)
        err = max(float(np.abs(est[0][k] - est[1][k]).max(initial=0.0)) for k in _ARRAY_NAMES)
        if err > 1e-4 * scale:
            raise ModelError(f"parameter {p.label!r}: the finite differences of two step sizes disagree (relative "
                             f"{err / scale:.3g}); the model is not smooth in it at the nominal point")
        out[p.label] = est[0]
    return out


def build_system(model: DrakeModel) -> DrakeSystem:
    """The SDLCS of a :class:`DrakeModel`, with the parameter stds mapped onto std_C, std_F, std_h.

    Each parameter θ with std σ moves the entries of C, F and h by ``σ ∂(C, F, h)/∂θ``
    (:func:`sensitivities`).  An entry moved by one parameter alone gets that std; a
    parameter that moves several entries is one shared draw of them, with the sign of each
    derivative (:attr:`SDLCS.shared_signs`).  An entry moved by two parameters cannot be
    written in eq. (3)'s model (one draw per entry) and is refused.  What a parameter moves in
    A, B, g, D or E is reported in :attr:`DrakeSystem.dropped` and logged.
    """
    from sdlcs.drake.build import build_plant

    built = build_plant(model)
    pc = built.plant_context
    plant = built.plant
    nq, nv = plant.num_positions(), plant.num_velocities()
    for nm, val, n in (("q", model.q, nq), ("v", model.v, nv)):
        if val is not None and len(val) != n:
            raise ModelError(f"drake model {model.name!r}: the nominal {nm} has {len(val)} entries; the plant has {n} "
                             f"({', '.join(plant.GetPositionNames() if nm == 'q' else plant.GetVelocityNames())})")
    plant.SetPositions(pc, np.zeros(nq) if model.q is None else np.asarray(model.q, float))
    plant.SetVelocities(pc, np.zeros(nv) if model.v is None else np.asarray(model.v, float))
    nominal = _nominal_values(model, plant, pc)
    L = arrays_at(model, built, {})
    sens = sensitivities(model, built, nominal) if model.parameters else {}
    mats = L.arrays()
    nc, nx = mats["C"].shape[1], mats["A"].shape[0]
    std = {"C": np.zeros((nx, nc)), "F": np.zeros((nc, nc)), "h": np.zeros(nc)}
    owner: dict[tuple, str] = {}
    shared: list[list[tuple]] = []
    signs: list[list[float]] = []
    dropped: dict[str, dict[str, float]] = {}
    for p in model.parameters:
        S = sens[p.label]
        load = {k: S[k] * p.std for k in ("C", "F", "h")}
        big = max(float(np.abs(v).max(initial=0.0)) for v in load.values())
        entries, sg = [], []
        for k, arr in load.items():
            for idx in zip(*np.nonzero(np.abs(arr) > 1e-9 * big)) if big > 0 else ():
                key = (k, *(int(i) for i in idx))
                if key in owner:
                    ax = {"C": (L.state_names, L.row_names), "F": (L.row_names, L.row_names), "h": (L.row_names,)}[k]
                    entry = f"{k}[{', '.join(names[int(i)] for names, i in zip(ax, idx))}]"
                    raise ModelError(f"parameters {owner[key]!r} and {p.label!r} both move {entry}; the SDLCS of "
                                     "eq. (3) drives an entry by one draw: drop one of the two stds (with "
                                     "scheme = \"euler\" a mass moves C only)")
                owner[key] = p.label
                std[k][idx] = abs(arr[idx])
                entries.append(key)
                sg.append(1.0 if arr[idx] > 0 else -1.0)
        if len(entries) > 1:
            shared.append(entries)
            signs.append(sg)
        rel = {}
        for k in ("A", "B", "g", "D", "E"):
            ref = max(float(np.abs(mats[k]).max(initial=0.0)), 1e-300)
            ch = float(np.abs(S[k]).max(initial=0.0)) * p.std
            if ch > 1e-12 * ref:
                rel[k] = ch / ref
        if rel:
            dropped[p.label] = rel
            log.info("parameter %s also moves %s (by up to %s of their largest entries per std), which eq. (3) holds "
                     "deterministic; the Drake replay has that effect", p.label, ", ".join(rel),
                     ", ".join(f"{v:.2g}" for v in rel.values()))
    kw: dict[str, Any] = {}
    if model.W is not None:
        kw["W"] = np.asarray(model.W, float)
    if model.V is not None:
        kw["V"] = np.asarray(model.V, float)
    names = tuple(model.state_names) if model.state_names else L.state_names
    system = SDLCS(**L.arrays(), std_C=std["C"], std_F=std["F"], std_h=std["h"], shared=shared,
                   shared_signs=signs, state_names=names, input_names=L.input_names, contact_names=L.row_names,
                   name=model.name, **kw)
    return DrakeSystem(system=system, model=model, nominal=nominal, sensitivity=sens, dropped=dropped,
                       normals=L.normals, gaps=L.gaps)
