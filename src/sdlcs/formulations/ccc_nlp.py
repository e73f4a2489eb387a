r"""Baseline [14]: chance complementarity constraints in an NLP, Drnach, Zhang & Zhao, Frontiers 2021.

[14] keeps the ERM cost of [13] (:mod:`sdlcs.formulations.erm`, the paper's eq. (4)) and
replaces the complementarity of the mean by two chance constraints per pair (k, i), with
λ deterministic and ``y ~ N(ȳ, σ²)``:

.. math::

    \lambda \ge 0, \qquad \Pr(y \ge 0) \ge 1 - \beta_z, \qquad
    \Pr(\lambda\, y \le 0) \ge 1 - \theta_z .

Deterministic form (the algebra, checked in ``tests/test_baselines.py``): with
``Pr(y >= 0) = Φ(ȳ/σ)``,

- ``Pr(y >= 0) >= 1 − β_z ⟺ ȳ/σ >= Φ⁻¹(1 − β_z) ⟺ ȳ >= −σ Φ⁻¹(β_z)``;
- for λ > 0, ``Pr(y <= 0) >= 1 − θ_z ⟺ Φ(ȳ/σ) <= θ_z ⟺ ȳ <= σ Φ⁻¹(θ_z)``; for λ = 0 the
  event holds surely.  Together: ``λ (ȳ − σ Φ⁻¹(θ_z)) <= 0``.

The paper reads [14] with each one-sided probability at least ``1 − Δ_z``, i.e.
``β_z = θ_z = Δ_z`` (option ``delta_z``; a pair ``(β_z, θ_z)`` may be given instead).
Then

- ``Δ_z = 0.5``: ``ȳ >= 0`` and ``λ ȳ <= 0``, plain complementarity on the mean (the
  paper's Tables use this value);
- ``Δ_z > 0.5``: a band — contact needs ``|ȳ| <= σ Φ⁻¹(Δ_z)``, no contact ``ȳ >= −σ Φ⁻¹(Δ_z)``
  (the authors of [14] ran β, θ in 0.51 .. 0.9);
- ``Δ_z < 0.5`` (generally ``β_z + θ_z < 1``): the lower bound ``σ|Φ⁻¹(Δ_z)|`` exceeds the
  upper bound ``−σ|Φ⁻¹(Δ_z)|``, so no contact with uncertainty can carry a force: λ is forced
  to 0 at every uncertain pair.  This is the weakness the paper points out (Sec. IV-B,
  Remark 1: [14] cannot enforce a violation probability below 0.5).  The compiler then
  fixes those λ at 0, says so with an :class:`EmptyContactModeWarning` and a log warning,
  records the pairs in ``Compiled.info["forced_zero_pairs"]`` and adds the explanation to
  any "no plan" error.

Pairs whose gap has no uncertainty (σ ≡ 0) keep plain complementarity at every Δ_z.  All
other choices — σ model, the ERM terms, the Scholtes homotopy, the untightened state
constraints on the mean, the initial guess — are those of :mod:`sdlcs.formulations.erm`.
The complementarity here is [14]'s own (no ε shift).
"""

from __future__ import annotations

import logging
import warnings
from typing import Any

import numpy as np
from scipy.stats import norm

from sdlcs.errors import ModelTypeError, TaskError
from sdlcs.solvers.nlp import GapStd
from sdlcs.model.system import SDLCS
from sdlcs.model.task import Task
from sdlcs.formulations.base import Compiled
from sdlcs.formulations.common import check_options
from sdlcs.formulations.erm import ERM_DEFAULTS, assemble_nlp

__all__ = ["compile_ccc_nlp", "EmptyContactModeWarning", "ccc_bounds", "CCC_DEFAULTS"]

log = logging.getLogger(__name__)

#: Defaults: those of ERM (complementarity excepted) plus Δ_z = 0.5.
CCC_DEFAULTS: dict[str, Any] = {**{k: v for k, v in ERM_DEFAULTS.items() if k != "complementarity"},
                                "delta_z": 0.5}


class EmptyContactModeWarning(UserWarning):
    """[14]'s chance complementarity has an empty contact mode (Δ_z < 0.5): λ is forced to 0."""


def ccc_bounds(ybar_sigma: Any, beta_z: float, theta_z: float) -> tuple[np.ndarray, np.ndarray]:
    """The band of [14]: lower bound ``−σΦ⁻¹(β_z)`` of ȳ and the contact upper bound ``σΦ⁻¹(θ_z)``.

    Parameters
    ----------
    ybar_sigma : array_like
        σ, the std of the gap.
    beta_z, theta_z : float
        Violation probabilities of ``y >= 0`` and of ``λ y <= 0``.

    Returns
    -------
    lower, upper : ndarray
        Contact (λ > 0) is possible iff ``lower <= upper``, i.e. ``β_z + θ_z >= 1`` or σ = 0.
    """
    s = np.asarray(ybar_sigma, dtype=float)
    return -s * norm.ppf(beta_z), s * norm.ppf(theta_z)


def _risks(delta_z: Any) -> tuple[float, float]:
    if isinstance(delta_z, (tuple, list, np.ndarray)):
        if len(delta_z) != 2:
            raise TaskError(f"delta_z must be a number or a pair (β_z, θ_z), got {delta_z!r}")
        vals = tuple(delta_z)
    else:
        vals = (delta_z, delta_z)
    out = []
    for v in vals:
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ModelTypeError(f"delta_z must be a number in (0, 1), got {v!r}") from None
        if not 0.0 < f < 1.0:
            raise TaskError(f"delta_z must be in (0, 1) (a violation probability of [14]'s chance constraints), got {v!r}")
        out.append(f)
    return out[0], out[1]


def compile_ccc_nlp(system: SDLCS, task: Task, **options: Any) -> Compiled:
    """Compile the chance-complementarity NLP of [14] (with the ERM cost of eq. (4)).

    Parameters
    ----------
    system : SDLCS
    task : Task
    delta_z : float or (float, float), default 0.5
        Δ_z, the violation probability of each one-sided chance constraint (β_z = θ_z = Δ_z),
        or the pair (β_z, θ_z).  Values below 0.5 force λ = 0 at every uncertain pair
        (module docstring).
    beta : float, default 1e3
        Weight of the ERM term kept from [13].
    **options
        As for :func:`sdlcs.formulations.erm.compile_erm` (except ``complementarity``).

    Warns
    -----
    EmptyContactModeWarning
        When ``β_z + θ_z < 1`` and some pair has uncertainty.
    """
    check_options(options, set(CCC_DEFAULTS), "ccc-nlp")
    opts = {**CCC_DEFAULTS, **options}
    beta_z, theta_z = _risks(opts["delta_z"])
    lo_coef = -float(norm.ppf(beta_z))     # ȳ >= lo_coef σ
    hi_coef = float(norm.ppf(theta_z))     # λ (ȳ − hi_coef σ) <= 0
    empty = beta_z + theta_z < 1.0 - 1e-15
    nc = system.nc

    def rules(sig: GapStd, _opts: dict[str, Any]) -> dict[str, Any]:
        M = sig.M
        unc = sig.uncertain
        forced = unc & empty
        notes = []
        info: dict[str, Any] = {"beta_z": beta_z, "theta_z": theta_z,
                                "complementarity": "[14]: ȳ >= −σΦ⁻¹(β_z), λ(ȳ − σΦ⁻¹(θ_z)) <= 0",
                                "forced_zero_pairs": []}
        if forced.any():
            pairs = [(int(m // nc), int(m % nc)) for m in np.nonzero(forced)[0]]
            names = sorted({system.contact_names[i] for _, i in pairs})
            msg = (f"ccc-nlp with Δ_z = {opts['delta_z']}: [14]'s chance complementarity has an empty contact mode "
                   f"(β_z + θ_z = {beta_z + theta_z:g} < 1, so −σΦ⁻¹(β_z) > σΦ⁻¹(θ_z) for σ > 0); λ is forced to 0 "
                   f"at all {len(pairs)} uncertain pairs (contacts {', '.join(names)}, every step). This is the "
                   f"weakness the paper points out (Remark 1: [14] cannot enforce a violation probability below 0.5); "
                   f"use Δ_z >= 0.5")
            warnings.warn(msg, EmptyContactModeWarning, stacklevel=5)
            log.warning("%s", msg)
            notes.append(msg)
            info["forced_zero_pairs"] = pairs
        elif not unc.any():
            log.info("ccc-nlp: no complementarity gap has uncertainty; [14]'s constraints are plain complementarity "
                     "for every Δ_z")
        return {"gap_lo": np.zeros(M), "gap_lo_sigma": np.where(unc, lo_coef, 0.0), "comp": ~forced,
                "comp_shift": np.zeros(M), "comp_shift_sigma": np.where(unc & ~forced, hi_coef, 0.0),
                "forced_zero": forced, "info": info, "notes": notes}

    return assemble_nlp(system, task, "ccc-nlp", opts, pair_rules=rules)
