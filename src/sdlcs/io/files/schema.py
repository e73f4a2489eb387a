"""The structure of a system file, as pydantic models, and its JSON Schema (``sdlcs schema``).

The models check the structure only: which tables and fields exist, which are required,
and the rough type of each value (a number or an expression string, a matrix in one of
its written forms, steps).  The numbers themselves (shapes, finite entries, symmetric and
semidefinite covariances, ...) are checked when the arrays are built
(:mod:`sdlcs.io.files.arrays`).  :class:`ProblemFile` is the whole file; :func:`json_schema`
exports it for editors such as taplo.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, WithJsonSchema

from sdlcs.io.files.messages import custom_error, kind

__all__ = ["FILE_FORMAT", "MAX_HORIZON", "ProblemFile", "SystemModel", "UncertaintyModel", "DrakeModelTable",
           "DrakeContactModel", "DrakeUncertainModel", "TaskModel",
           "ConstraintModel", "ReproduceModel", "PaperRatesModel", "json_schema"]

#: The version of the file format this package reads and writes (the ``format`` key).
FILE_FORMAT = 1
#: Largest horizon a file may ask for (a larger MIQP is far beyond any solver).
MAX_HORIZON = 1_000


def _check_number(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise custom_error(f"expected a number or an expression string, got {kind(v)}")
    return v


def _check_array(v: Any) -> Any:
    if isinstance(v, (int, float, str, list)) and not isinstance(v, bool):
        return v
    if isinstance(v, dict):
        keys = set(v)
        if keys == {"diag"}:
            return v
        if ("file" in keys and keys <= {"file", "key"} and isinstance(v["file"], str)
                and isinstance(v.get("key", ""), str)):
            return v
        raise custom_error("a matrix written as a table is either { diag = [...] } or { file = \"name.npz\", key = \"A\" }, "
                      f"got the keys {sorted(keys)}")
    raise custom_error("expected numbers: a list (of rows), a number, { diag = [...] }, or a file name such as "
                  f"\"A.npy\" / \"A.csv\", got {kind(v)}")


def _check_steps(v: Any) -> Any:
    if isinstance(v, bool):
        raise custom_error("expected steps such as \"0..N-1\", \"N\", 3 or [0, 5, 10], got a boolean")
    if isinstance(v, (int, str)):
        return v
    if isinstance(v, list) and all(isinstance(k, int) and not isinstance(k, bool) for k in v):
        return v
    raise custom_error(f"expected steps such as \"0..N-1\", \"N\", 3 or [0, 5, 10] (integers), got {kind(v)}")


def _check_row(v: Any) -> Any:
    if isinstance(v, dict):
        for k, c in v.items():
            if isinstance(c, bool) or not isinstance(c, (int, float, str)):
                raise custom_error(f"the coefficient of {k!r} must be a number, got {kind(c)}")
        return v
    return _check_array(v)


_NUMBER_SCHEMA = {"anyOf": [{"type": "number"}, {"type": "string", "description": "an arithmetic expression of "
                                                                                   "[parameters], e.g. \"g*m/k\""}]}
_ENTRY_SCHEMA = _NUMBER_SCHEMA
_ARRAY_SCHEMA = {"anyOf": [
    {"type": "number", "description": "a scalar (Q, R, W, V, Sigma0: times the identity; other matrices: every entry)"},
    {"type": "string", "description": "a matrix file (.npy, .npz, .csv, .txt) relative to this file, or an expression"},
    {"type": "array", "items": {"anyOf": [*_NUMBER_SCHEMA["anyOf"], {"type": "array", "items": _ENTRY_SCHEMA}]},
     "description": "rows of numbers, or one list of numbers for a vector"},
    {"type": "object", "properties": {"diag": {"type": "array", "items": _ENTRY_SCHEMA}}, "required": ["diag"],
     "additionalProperties": False},
    {"type": "object", "properties": {"file": {"type": "string"}, "key": {"type": "string"}}, "required": ["file"],
     "additionalProperties": False},
]}
_STEPS_SCHEMA = {"anyOf": [{"type": "integer"}, {"type": "array", "items": {"type": "integer"}},
                           {"type": "string", "description": "ranges like \"0..N-1\", \"N\", \"1..N, 0\" or \"all\""}]}
_ROW_SCHEMA = {"anyOf": [*_ARRAY_SCHEMA["anyOf"][1:3],
                         {"type": "object", "additionalProperties": _NUMBER_SCHEMA,
                          "description": "coefficients by state name, e.g. { position = 1, velocity = 0.5 }"}]}

Number = Annotated[Any, BeforeValidator(_check_number), WithJsonSchema(_NUMBER_SCHEMA)]
ArrayLike = Annotated[Any, BeforeValidator(_check_array), WithJsonSchema(_ARRAY_SCHEMA)]
Steps = Annotated[Any, BeforeValidator(_check_steps), WithJsonSchema(_STEPS_SCHEMA)]
RowLike = Annotated[Any, BeforeValidator(_check_row), WithJsonSchema(_ROW_SCHEMA)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class UncertaintyModel(_Model):
    """``[system.uncertainty]``: the Gaussian noise and parameter uncertainty of eq. (3)."""

    W: ArrayLike | None = Field(None, description="covariance of the additive state noise w_k (nx×nx, discrete time)")
    V: ArrayLike | None = Field(None, description="covariance of the additive contact noise v_k (nc×nc)")
    std_C: ArrayLike | None = Field(None, description="std of each entry of the discrete C (nx×nc)")
    std_Cc: ArrayLike | None = Field(None, description="std of each entry of the continuous Cc (nx×nc), scaled by dt")
    std_F: ArrayLike | None = Field(None, description="std of each entry of F (nc×nc)")
    std_h: ArrayLike | None = Field(None, description="std of each entry of h (nc)")
    shared: list[list[str]] = Field(default_factory=list, description="groups of entries driven by one draw, "
                                                                      "e.g. [[\"F[1,1]\", \"F[2,2]\"]]; a leading "
                                                                      "- moves an entry against the draw")


class DrakeContactModel(_Model):
    """``[[system.drake.contacts]]``: one contact, a pair of collision geometries of the model."""

    name: str = Field(description="the contact's name (its normal row; friction rows add ' slip', ' t+', ...)")
    between: list[str] = Field(description="[geometry A, geometry B]: collision geometries (or bodies with one); the "
                                           "force pushes A out of B", min_length=2, max_length=2)
    stiffness: Number | None = Field(None, description="contact stiffness k (N/m), F_nn = 1/k; omit for rigid")
    friction: Number = Field(0.0, description="Coulomb coefficient μ (0: frictionless, no tangential rows)")
    directions: int = Field(2, description="edges of the polyhedral friction cone (2 for planar motion)")
    tangent: list[Number] | None = Field(None, description="world direction of the first cone edge, [x, y, z]")


class DrakeUncertainModel(_Model):
    """``[[system.drake.uncertain]]``: the std of one physical parameter (one draw of the SDLCS)."""

    parameter: Literal["friction", "stiffness", "offset", "mass"] = Field(
        description="friction μ, stiffness k (N/m) or gap offset (m) of contacts, or the mass (kg) of a body")
    std: Number = Field(description="its standard deviation, in its unit")
    contacts: list[str] | None = Field(None, description="the contacts it acts on (one shared value)")
    body: str | None = Field(None, description="for a mass: the body")
    name: str | None = Field(None, description="a name for reports")


class DrakeModelTable(_Model):
    """``[system.drake]``: the SDLCS built from a URDF or SDF model (docs/drake.md)."""

    model: str = Field(description="the URDF (.urdf) or SDF (.sdf) file, inside this file's folder")
    dt: Number = Field(description="time step (s)")
    scheme: Literal["stewart-trinkle", "euler"] = Field(
        "stewart-trinkle", description="time stepping: Stewart-Trinkle (semi-implicit, gap at the next step) or the "
                                       "paper's explicit Euler (gap at the current state)")
    q: ArrayLike | None = Field(None, description="nominal positions of the linearization (default 0)")
    v: ArrayLike | None = Field(None, description="nominal velocities (default 0)")
    u: ArrayLike | None = Field(None, description="nominal inputs (default 0)")
    inputs: list[str] | None = Field(None, description="actuators in the order of u (default: all)")
    substeps: int = Field(1, description="Drake steps per step in the replay (sdlcs evaluate --simulator drake)")
    solver: Literal["tamsi", "lagged", "sap", "similar"] = Field(
        "tamsi", description="Drake's discrete contact solver in the replay (docs/drake.md)")
    contacts: list[DrakeContactModel] = Field(description="the contacts to model")
    uncertain: list[DrakeUncertainModel] = Field(default_factory=list, description="stds of physical parameters")


class SystemModel(_Model):
    """``[system]``: the SDLCS of eq. (3)."""

    file: str | None = Field(None, description="take the [system] of another file (relative path); no other keys")
    name: str | None = Field(None, description="a short name of the system")
    description: str | None = None
    states: list[str] | None = Field(None, description="names of the states (nx of them)")
    inputs: list[str] | None = Field(None, description="names of the inputs (nu of them)")
    contacts: list[str] | None = Field(None, description="names of the contacts (nc of them)")
    dt: Number | None = Field(None, description="time step (s); required with Ac, Bc, Cc")
    A: ArrayLike | None = Field(None, description="discrete-time A (nx×nx)")
    B: ArrayLike | None = Field(None, description="discrete-time B (nx×nu)")
    C: ArrayLike | None = Field(None, description="discrete-time C (nx×nc)")
    g: ArrayLike | None = Field(None, description="discrete-time affine term g (nx), default 0")
    Ac: ArrayLike | None = Field(None, description="continuous-time A: A = I + dt·Ac")
    Bc: ArrayLike | None = Field(None, description="continuous-time B: B = dt·Bc")
    Cc: ArrayLike | None = Field(None, description="continuous-time C: C = dt·Cc")
    gc: ArrayLike | None = Field(None, description="continuous-time g: g = dt·gc, default 0")
    D: ArrayLike | None = Field(None, description="contact rows D (nc×nx)")
    E: ArrayLike | None = Field(None, description="contact rows E (nc×nu), default 0")
    F: ArrayLike | None = Field(None, description="contact rows F (nc×nc)")
    h: ArrayLike | None = Field(None, description="contact offsets h (nc), default 0")
    uncertainty: UncertaintyModel | None = None
    drake: DrakeModelTable | None = Field(None, description="build the system from a URDF/SDF model with Drake "
                                                            "instead of writing its matrices")


class ConstraintModel(_Model):
    """``[[task.constraints]]``: ``Pr(ge <= a'x_k <= le) >= 1 - share`` at each step k, eq. (9)."""

    name: str | None = Field(None, description="used in tables, plots and errors (default: the row)")
    row: str | None = Field(None, description="a state by name, or x1, x2, ... (1-based)")
    a: RowLike | None = Field(None, description="a general row: [a1, ..., anx] or { state = coefficient }")
    le: Number | None = Field(None, description="upper bound: a'x <= le")
    ge: Number | None = Field(None, description="lower bound: a'x >= ge")
    b: Number | None = Field(None, description="same as le (the a'x <= b form)")
    steps: Steps = Field("0..N", description="the steps k where it holds, e.g. \"0..N-1\", \"N\", [0, 5]")
    share: Number | None = Field(None, description="risk of one step, e.g. \"Delta/(4N)\" (a number is a fraction "
                                                   "of Δ); default: an even split of what is left of Δ/2")


class TaskModel(_Model):
    """``[task]``: the chance-constrained planning task, problem (5)/(14)."""

    description: str | None = None
    N: int = Field(description=f"horizon (number of steps), 1..{MAX_HORIZON}")
    x0: ArrayLike = Field(description="mean of the initial state (nx)")
    Sigma0: ArrayLike | None = Field(None, description="covariance of x0 (nx×nx), default 0")
    Q: ArrayLike | None = Field(None, description="state cost weight, Q = Q' >= 0, default 0")
    R: ArrayLike = Field(description="input cost weight, R = R' > 0")
    delta: Number = Field(0.1, description="joint violation budget Δ in (0, 0.5], eq. (5c)")
    eps: Number = Field(1e-3, description="complementarity relaxation ε > 0, eq. (12)")
    M: Number = Field(100.0, description="big-M of eq. (14g)-(14i), at least lambda_u")
    lambda_u: ArrayLike = Field(100.0, description="upper bound of λ (nc or a number), eq. (14d)")
    lambda_wc: ArrayLike | None = Field(None, description="worst-case λ for propagation, eq. (13); default lambda_u")
    u_min: ArrayLike = Field(-math.inf, description="input lower bounds (nu or a number), may be -inf")
    u_max: ArrayLike = Field(math.inf, description="input upper bounds (nu or a number), may be inf")
    psi_model: Literal["state", "param", "full", "none"] = Field("full", description="sources of ψ, the std of y "
                                                                             "(\"none\": ψ = 0)")
    comp_share: Number | None = Field(None, description="risk of one complementarity pair as a fraction of Δ; "
                                                        "default 1/(2 N nc)")
    constraints: list[ConstraintModel] = Field(default_factory=list)


class PaperRatesModel(_Model):
    """``[reproduce.paper_rates]``: reference violation rates to print beside ours."""

    miqpcc: list[float | None] | None = None
    erm: list[float | None] | None = None
    ccc: float | None = None


class ReproduceModel(_Model):
    """``[reproduce]``: what ``sdlcs reproduce --systems FILE`` runs."""

    deltas: list[float] | None = Field(None, description="the Δ of the table (default: the task's Δ)")
    erm_betas: list[float] | None = Field(None, description="ERM weights β (default 1e3, 1e4, 1e5)")
    ccc_delta_z: float | None = Field(None, description="Δ_z of the [14] baseline (default 0.5)")
    constrained_state: str | None = Field(None, description="the state shown in the sample figure")
    table: str | None = Field(None, description="title of the table")
    paper_rates: PaperRatesModel | None = None


class ProblemFile(_Model):
    """An sdlcs system/task file."""

    model_config = ConfigDict(extra="forbid", strict=True, title="sdlcs system and task file")

    format: int | None = Field(None, description=f"file format version (this sdlcs reads {FILE_FORMAT})")
    name: str | None = None
    description: str | None = None
    parameters: dict[str, Number] = Field(default_factory=dict, description="named numbers usable in expressions")
    system: SystemModel | None = None
    task: TaskModel | None = None
    reproduce: ReproduceModel | None = None


def json_schema() -> dict[str, Any]:
    """The JSON Schema of the file format (``sdlcs schema``), for editors such as taplo."""
    schema = _drop_null(ProblemFile.model_json_schema())
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


def _drop_null(node: Any) -> Any:
    """TOML has no null: drop ``{"type": "null"}`` alternatives and ``"default": null``."""
    if isinstance(node, list):
        return [_drop_null(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {k: _drop_null(v) for k, v in node.items() if not (k == "default" and v is None)}
    if "anyOf" in out:
        alts = [a for a in out["anyOf"] if a != {"type": "null"}]
        if len(alts) == 1:
            del out["anyOf"]
            out = {**alts[0], **out}
        else:
            out["anyOf"] = alts
    return out
