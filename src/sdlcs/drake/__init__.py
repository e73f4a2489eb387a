"""LCS models from Drake ``MultibodyPlant``s, and the replay of plans in Drake's own simulator.

Behind the extra ``drake`` (``pip install 'sdlcs[drake]'``).  ``import sdlcs`` does not import
pydrake; this package imports it only when one of its functions runs, and a missing pydrake
raises :class:`DrakeNotAvailableError` with the ``pip install`` that fixes it.

- :func:`lcs_from_plant`: an SDLCS, eq. (3), linearized from a plant and its contact
  geometry (Stewart-Trinkle time stepping, or the paper's explicit Euler), see
  :mod:`sdlcs.drake.lcs`;
- :class:`DrakeModel`, :class:`ContactSpec`, :class:`ParameterStd`: a system described by a
  URDF/SDF file, its contacts and the stds of physical parameters (what a ``[system.drake]``
  table of a system file holds);
- :func:`build_system`: the SDLCS of a :class:`DrakeModel`, with the parameter stds mapped on
  std_C, std_F, std_h and shared draws through the sensitivities;
- :class:`DrakeSimulator`: the plant as a simulator object (reset to x0 with one sample's
  parameters; step x, u -> x'), :func:`evaluate_drake`, the Monte Carlo of a plan in it, and
  :func:`drake_plant`, the plant of the closed-loop harness (controllers stepped in Drake).
"""

from __future__ import annotations

from typing import Any

from sdlcs.drake.spec import (INSTALL_HINT, PARAMETER_KINDS, SCHEMES, ContactSpec, DrakeModel, DrakeNotAvailableError,
                              ParameterStd, require_pydrake)

__all__ = ["lcs_from_plant", "build_system", "DrakeSystem", "DrakeModel", "ContactSpec", "ParameterStd",
           "DrakeSimulator", "evaluate_drake", "DrakePlant", "drake_plant", "DrakeNotAvailableError", "require_pydrake", "SCHEMES",
           "PARAMETER_KINDS", "INSTALL_HINT"]

_LAZY = {"lcs_from_plant": "sdlcs.drake.lcs", "build_system": "sdlcs.drake.lcs", "DrakeSystem": "sdlcs.drake.lcs",
         "DrakeSimulator": "sdlcs.drake.simulate", "evaluate_drake": "sdlcs.drake.simulate",
         "DrakePlant": "sdlcs.drake.simulate", "drake_plant": "sdlcs.drake.simulate"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sdlcs.drake' has no attribute {name!r}")
