"""The ``[system.drake]`` table: a system built from a URDF or SDF model by Drake.

A ``[system]`` with a ``drake`` table has no matrices: it names a robot description, the
contacts (pairs of collision geometries, each with a stiffness and a friction coefficient),
the nominal point, the time step and scheme, and the stds of physical parameters; the
SDLCS comes from :func:`sdlcs.drake.build_system` (docs/drake.md).  ``[system.uncertainty]``
may still give the additive noise ``W`` and ``V``; the parameter stds (``std_C``, ``std_F``,
``std_h``, ``shared``) come from the ``uncertain`` parameters instead.

The model file must resolve, after symlinks, inside the folder of the system file (or a
folder allowed with ``--allow-path``): :func:`sdlcs.io.files.paths.contained_path`, the rule
for every path a file names.  pydrake is imported only
when such a table is read; without it the error says which ``pip install`` fixes it.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sdlcs.errors import ModelError
from sdlcs.io.files.arrays import Context, located, noise_covariances, raw_array, scalar
from sdlcs.io.files.paths import contained_path
from sdlcs.io.files.schema import DrakeModelTable, SystemModel
from sdlcs.model.validate import Axis

if TYPE_CHECKING:  # pragma: no cover
    from sdlcs.drake.spec import DrakeModel
    from sdlcs.model.system import SDLCS

__all__ = ["drake_model", "drake_system", "drake_build"]

#: Keys of [system] that a drake table replaces (the matrices and their time step).
_MATRIX_KEYS = ("A", "B", "C", "g", "Ac", "Bc", "Cc", "gc", "D", "E", "F", "h", "dt", "inputs", "contacts", "file")


def _vector(spec: Any, loc: str, ctx: Context) -> tuple[float, ...] | None:
    if spec is None:
        return None
    arr = raw_array(spec, loc, ctx)
    if arr.ndim != 1:
        raise ctx.fail(loc, f"expected a list of numbers, got an array of shape {arr.shape}", ModelError)
    if not np.all(np.isfinite(arr)):
        raise ctx.fail(loc, "every entry must be a finite number", ModelError)
    return tuple(float(v) for v in arr)


def drake_model(sm: SystemModel, ctx: Context, default_name: str) -> "DrakeModel":
    """The :class:`~sdlcs.drake.spec.DrakeModel` a ``[system.drake]`` table describes (no pydrake needed)."""
    from sdlcs.drake.spec import ContactSpec, DrakeModel, ParameterStd

    d: DrakeModelTable = sm.drake  # type: ignore[assignment]
    loc = "system.drake"
    others = [k for k in _MATRIX_KEYS if k in sm.model_fields_set]
    if others:
        raise ctx.fail("system", f"with a [system.drake] table the model gives the matrices, the inputs and the contact "
                                 f"rows; remove {', '.join(others)} (the time step is system.drake.dt)")
    u = sm.uncertainty
    if u is not None:
        extra = [k for k in ("std_C", "std_Cc", "std_F", "std_h", "shared") if k in u.model_fields_set]
        if extra:
            raise ctx.fail("system.uncertainty", f"with a [system.drake] table the parameter stds become std_C, std_F, "
                                                 f"std_h through the sensitivities; remove {', '.join(extra)} and give "
                                                 "[[system.drake.uncertain]] parameters (W and V stay here)")
    path = contained_path(d.model, ctx.base, what="robot model", where=f"{ctx.where(f'{loc}.model')}: ",
                          allow=ctx.allow, path=ctx.path, field=f"{loc}.model")
    if not path.is_file():
        raise ctx.fail(f"{loc}.model", f"the model file {d.model!r} does not exist (looked for {path}; paths are "
                                       "relative to the folder of the file)")
    if path.suffix.lower() not in (".urdf", ".sdf"):
        raise ctx.fail(f"{loc}.model", f"{d.model!r} is neither a URDF (.urdf) nor an SDF (.sdf) file")
    dt = scalar(d.dt, f"{loc}.dt", ctx)
    if not (math.isfinite(dt) and dt > 0):
        raise ctx.fail(f"{loc}.dt", f"must be a positive time step in seconds, got {dt!r}", ModelError)
    contacts = []
    for i, c in enumerate(d.contacts):
        cl = f"{loc}.contacts#{i + 1}"
        k = math.inf if c.stiffness is None else scalar(c.stiffness, f"{cl}.stiffness", ctx)
        mu = scalar(c.friction, f"{cl}.friction", ctx)
        tan = None if c.tangent is None else _vector(c.tangent, f"{cl}.tangent", ctx)
        with located(ctx, cl):
            contacts.append(ContactSpec(name=c.name, geometry_a=c.between[0], geometry_b=c.between[1], stiffness=k,
                                        friction=mu, directions=c.directions, tangent=tan))  # type: ignore[arg-type]
    params = []
    for i, p in enumerate(d.uncertain):
        pl = f"{loc}.uncertain#{i + 1}"
        with located(ctx, pl):
            params.append(ParameterStd(kind=p.parameter, std=scalar(p.std, f"{pl}.std", ctx),
                                       contacts=tuple(p.contacts or ()), body=p.body, name=p.name or ""))
    with located(ctx, loc):
        return DrakeModel(model=str(path), dt=dt, contacts=tuple(contacts), scheme=d.scheme,
                          q=_vector(d.q, f"{loc}.q", ctx), v=_vector(d.v, f"{loc}.v", ctx),
                          u=_vector(d.u, f"{loc}.u", ctx), inputs=None if d.inputs is None else tuple(d.inputs),
                          parameters=tuple(params), state_names=None if sm.states is None else tuple(sm.states),
                          substeps=d.substeps, contact_solver=d.solver, name=sm.name or default_name)


@functools.lru_cache(maxsize=16)
def _built(model_json: str) -> Any:
    from sdlcs.drake.lcs import build_system
    from sdlcs.drake.spec import DrakeModel

    return build_system(DrakeModel.from_dict(json.loads(model_json)))


def drake_build(model: "DrakeModel") -> Any:
    """The :class:`~sdlcs.drake.lcs.DrakeSystem` of ``model``, built once per process (cached)."""
    return _built(json.dumps(model.to_dict(), sort_keys=True))


def drake_system(sm: SystemModel, ctx: Context, default_name: str) -> tuple["SDLCS", float, "DrakeModel"]:
    """The SDLCS of a ``[system]`` with a ``drake`` table, its time step, and the model.

    Built once per distinct model in a process (the build is cached), then the additive
    noise ``W``, ``V`` of ``[system.uncertainty]`` is added.
    """
    model = drake_model(sm, ctx, default_name)
    with located(ctx, "system.drake"):
        ds = drake_build(model)
    system = ds.system
    u = sm.uncertainty
    if u is not None:
        kw = noise_covariances(u, ctx, Axis("state", system.state_names), Axis("contact", system.contact_names))
        if kw:
            with located(ctx):
                system = system.replace(**kw)
    return system, float(model.dt), model
