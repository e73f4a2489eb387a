"""The manifests of plan and evaluation files, as pydantic models checked on load.

:meth:`sdlcs.plan.Plan.load` and :meth:`sdlcs.evaluation.montecarlo.Evaluation.load` validate
the JSON manifest of a file against these models, and report what is missing or of the
wrong type in the style of system files (:func:`sdlcs.io.files.messages.translate`), before
they check the arrays against the sizes the manifest states.  Fields a model does not
name are ignored, so a later minor version of a format may add some.  Kept apart from
:mod:`sdlcs.plan` so that ``import sdlcs`` does not import pydantic.
"""

from __future__ import annotations

from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sdlcs.errors import PlanFileError
from sdlcs.io.files.messages import translate

__all__ = ["SystemManifest", "PlanManifest", "EvaluationManifest", "validate_manifest"]

M = TypeVar("M", bound=BaseModel)


def validate_manifest(man: dict[str, Any], model: type[M], name: str) -> M:
    """``man`` checked against ``model``; a :class:`~sdlcs.errors.PlanFileError` in the style of system files if not.

    ``name`` is the file, as the messages show it (``"'plan.npz'"``).
    """
    try:
        return model.model_validate(man)
    except ValidationError as exc:
        raise PlanFileError(str(translate(exc, model, f"{name}: the manifest: ", None))
                            + "; the file is corrupt or was edited") from None


class _Manifest(BaseModel):
    model_config = ConfigDict(extra="ignore", strict=True)


class SystemManifest(_Manifest):
    """The ``system`` entry of a plan's manifest (:meth:`sdlcs.model.system.SDLCS.to_dict`)."""

    name: str
    nx: int = Field(ge=1)
    nu: int = Field(ge=1)
    nc: int = Field(ge=1)
    shared: list[list[list[str | int]]] = Field(default_factory=list)
    state_names: list[str]
    input_names: list[str]
    contact_names: list[str]


class PlanManifest(_Manifest):
    """The JSON manifest of a plan file (:meth:`sdlcs.plan.Plan.manifest`), as checked on load.

    Fields this version does not know are ignored (a later minor version may add some);
    the arrays are checked against ``system`` and ``task`` by :meth:`sdlcs.plan.Plan.load`.
    """

    format: str
    kind: str
    method: str
    status: Literal["optimal", "feasible"]
    objective: float | None
    bound: float | None
    gap: float | None
    nodes: int = Field(ge=0)
    build_time: float = Field(ge=0)
    solve_time: float = Field(ge=0)
    solver: str
    solver_version: str
    library_version: str
    zeta: float
    eta: float
    theta: float
    system: SystemManifest
    task: dict[str, Any]
    options: dict[str, Any] = Field(default_factory=dict)
    settings: dict[str, Any] = Field(default_factory=dict)
    verification: dict[str, Any] = Field(default_factory=dict)
    info: dict[str, Any] = Field(default_factory=dict)


class EvaluationManifest(_Manifest):
    """The JSON manifest of an evaluation file (:meth:`sdlcs.evaluation.montecarlo.Evaluation.save`)."""

    format: str
    kind: str
    samples: int = Field(ge=1)
    seed: int = Field(ge=0)
    replay: Literal["exact", "eps-consistent"]
    per_step_params: bool
    terminal_only: bool
    confidence: float = Field(gt=0, lt=1)
    violations: int = Field(ge=0)
    violation_rate: float = Field(ge=0, le=1)
    ci_low: float = Field(ge=0, le=1)
    ci_high: float = Field(ge=0, le=1)
    delta: float
    lcp_unsolved: int = Field(ge=0)
    lcp_choices: int = Field(ge=0)
    lcp_choice_samples: int = Field(ge=0)
    lcp_ambiguous: int = Field(ge=0)
    lcp_ambiguous_samples: int = Field(ge=0)
    inequality_names: list[str]
    certificate: dict[str, float | None]
    elapsed: float = Field(ge=0)
    samples_per_second: float | None
    plan: dict[str, Any] = Field(default_factory=dict)
