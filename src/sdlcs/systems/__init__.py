"""The paper's three benchmark systems (Sec. V-B), pinned as in BENCHMARKS.md.

Each preset is a function returning a :class:`Preset`: the system, the task at a given Δ,
the Δ values of the paper's table, and the paper's reported violation rates.  Every value
the paper leaves open is a keyword argument whose default is the pinned choice;
``docs/benchmarks.md`` lists them as interpretations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from ..errors import TaskError
from ..system import SDLCS
from ..task import Task

__all__ = ["Preset", "PRESETS", "get_preset"]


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


def _registry() -> dict[str, Callable[..., Preset]]:
    from .cartpole import cartpole
    from .dual_manipulators import dual_manipulators
    from .sliding_box import sliding_box

    return {"cartpole": cartpole, "sliding_box": sliding_box, "dual_manipulators": dual_manipulators}


PRESETS: tuple[str, ...] = ("cartpole", "sliding_box", "dual_manipulators")


def get_preset(name: str, **choices: Any) -> Preset:
    """Build the preset ``name`` with optional interpretation overrides.

    ``name`` may also be the path of a system file (``*.toml``); then ``choices`` override
    its ``[parameters]`` and the preset comes from :func:`sdlcs.files.load_preset`.

    Raises
    ------
    TaskError
        For an unknown name (the message lists the known ones) or an unknown keyword.
    """
    if str(name).lower().endswith(".toml") or "/" in str(name) or "\\" in str(name):
        from ..files import load_preset  # a system file (see sdlcs.files.is_problem_file)

        return load_preset(name, **choices)
    reg = _registry()
    key = name.replace("-", "_")
    if key == "cartpole_softwalls":
        key = "cartpole"
    if key not in reg:
        import difflib

        close = difflib.get_close_matches(key, reg, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise TaskError(f"unknown system {name!r}; the presets are {', '.join(reg)}.{hint}")
    try:
        return reg[key](**choices)
    except TypeError as exc:
        raise TaskError(f"preset {key!r}: {exc}") from None
