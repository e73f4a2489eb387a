"""The paper's three benchmark systems (Sec. V-B), pinned as in BENCHMARKS.md.

Each preset is a function returning a :class:`Preset`: the system, the task at a given Δ,
the Δ values of the paper's table, and the paper's reported violation rates.  Every value
the paper leaves open is a keyword argument whose default is the pinned choice;
``docs/benchmarks.md`` lists them as interpretations.
"""

from __future__ import annotations

from typing import Any, Callable

from sdlcs.errors import SdlcsError, TaskError
from sdlcs.model.preset import Preset
from sdlcs.presets.cartpole import cartpole
from sdlcs.presets.dual_manipulators import dual_manipulators
from sdlcs.presets.sliding_box import sliding_box

__all__ = ["PRESETS", "BUILDERS", "get_preset"]


#: name -> the function that builds the preset; its keyword arguments are the preset's choices.
BUILDERS: dict[str, Callable[..., Preset]] = {"cartpole": cartpole, "sliding_box": sliding_box,
                                              "dual_manipulators": dual_manipulators}

#: The preset names, in the paper's order (Tables I-III).
PRESETS: tuple[str, ...] = tuple(BUILDERS)


def get_preset(name: str, **choices: Any) -> Preset:
    """Build the preset ``name`` with optional interpretation overrides.

    ``name`` may also be the path of a system file (``*.toml``); then ``choices`` override
    its ``[parameters]`` and the preset comes from :func:`sdlcs.io.files.load_preset`.

    Raises
    ------
    TaskError
        For an unknown name (the message lists the known ones) or an unknown keyword.
    """
    if str(name).lower().endswith(".toml") or "/" in str(name) or "\\" in str(name):
        from sdlcs.io.files import load_preset  # a system file (see sdlcs.io.files.is_problem_file)

        return load_preset(name, **choices)
    reg = BUILDERS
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
        if isinstance(exc, SdlcsError):  # a choice of the wrong type, already named by the preset
            raise
        raise TaskError(f"preset {key!r}: {exc}") from None
