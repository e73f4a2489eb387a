"""A benchmark preset: a system, a task and the paper's reference numbers (Sec. V-B).

The presets themselves live in :mod:`sdlcs.presets`; system files (:mod:`sdlcs.io.files`)
build the same value, so the CLI and the reproduction treat both alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task

__all__ = ["Preset"]


@dataclass(frozen=True, eq=False)
class Preset:
    """A benchmark: system, task and the paper's reference numbers.

    Attributes
    ----------
    name : str
    system : SDLCS
    task : Task
        At the Δ the preset was asked for.
    table_deltas : tuple of float
        The four Δ of the paper's table for this system.
    paper_rates : dict
        The paper's violation rates (1000 samples): ``{"miqpcc": (...), "erm": (...), "ccc": float}``.
    erm_betas : tuple of float
    ccc_delta_z : float
    choices : dict
        The interpretation keyword arguments used.
    constrained_state : int
        Index of the state that the paper's Figs. 6-8 show.
    """

    name: str
    system: SDLCS
    task: Task
    table_deltas: tuple[float, ...]
    paper_rates: dict[str, Any]
    erm_betas: tuple[float, ...] = (1e3, 1e4, 1e5)
    ccc_delta_z: float = 0.5
    choices: dict[str, Any] = field(default_factory=dict)
    constrained_state: int = 0
    table: str = ""
