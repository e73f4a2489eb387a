"""Prediction against measurement: the planned std of every state and step against the Monte Carlo std.

:func:`spread_report` puts side by side, for each state x_i and step k,

- the std the plan's margins were sized with (``plan.Sigma_x``: eq. 13 for the paper's
  propagation, the mode-aware one for a mode-aware plan);
- the mode-aware prediction for the plan's own modes and forces, with the one-sided
  closure of its isolated contacts as each replay sees them
  (:func:`sdlcs.model.propagation.propagate_mode_aware`, docs/modeaware.md);
- the measured std of each evaluation given (one per replay: ``sdlcs evaluate --spread``
  runs both, the exact and the ε-consistent one).

The ratio measured / planned shows how far the margins are from the spread they meant to
cover.  ``sdlcs evaluate PLAN --spread`` prints the terminal step of the constrained
states, ``--json`` carries every step, and ``--spread-plot FIG`` draws
:func:`sdlcs.report.figures.plot_spread`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from sdlcs.model.propagation import propagate_mode_aware
from sdlcs.plan import Plan

__all__ = ["SpreadReport", "spread_report", "constrained_states"]


def constrained_states(plan: Plan) -> list[int]:
    """The states that some state chance constraint of the plan's task involves."""
    ineq = plan.task.inequalities()
    if not len(ineq):
        return list(range(plan.system.nx))
    return [int(i) for i in np.flatnonzero(np.any(np.asarray(ineq.a) != 0.0, axis=0))]


def _std(cov: np.ndarray) -> np.ndarray:
    """The std of every state at every step; a variance that rounding made negative counts as 0."""
    d = np.diagonal(np.asarray(cov, float), axis1=-2, axis2=-1)
    return np.sqrt(np.where(np.isfinite(d), np.maximum(d, 0.0), np.nan))


@dataclass(frozen=True, eq=False)
class SpreadReport:
    """Planned against measured std, per state and step.

    Attributes
    ----------
    states : tuple of str
        All state names; ``constrained`` indexes the ones the task constrains.
    constrained : tuple of int
    planned : ndarray (N + 1, nx)
        sqrt(diag plan.Sigma_x): what the margins were sized with.
    planned_propagation : str
        "paper" (eq. 13) or "mode-aware".
    mode_aware : ndarray (N + 1, nx)
        The mode-aware prediction for the plan's modes and forces (every contact holding its mode).
    measured : dict of str to ndarray (N + 1, nx)
        The Monte Carlo std per replay.
    samples : dict of str to int
    predicted : dict of str to ndarray (N + 1, nx)
        The mode-aware prediction per replay: the one-sided closure with that replay's gaps.
    predicted_mean : dict of str to ndarray (N + 1, nx)
        The mean state error E[x_k] − x̄_k the same closure predicts.
    measured_mean : dict of str to ndarray (N + 1, nx)
        The Monte Carlo mean minus the planned mean, per replay.
    """

    states: tuple[str, ...]
    constrained: tuple[int, ...]
    planned: np.ndarray
    planned_propagation: str
    mode_aware: np.ndarray
    measured: dict[str, np.ndarray] = field(default_factory=dict)
    samples: dict[str, int] = field(default_factory=dict)
    predicted: dict[str, np.ndarray] = field(default_factory=dict)
    predicted_mean: dict[str, np.ndarray] = field(default_factory=dict)
    measured_mean: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def N(self) -> int:
        """Horizon."""
        return int(self.planned.shape[0] - 1)

    def ratio(self, replay: str, prediction: str = "planned") -> np.ndarray:
        """measured / predicted std (N + 1, nx); inf where the prediction is 0 and the measurement is not.

        ``prediction``: "planned" (what the margins used), "mode-aware" (the plan's modes held)
        or "closure" (the one-sided closure of that replay's contacts).
        """
        if prediction not in ("planned", "mode-aware", "closure"):
            raise ValueError(f"prediction must be 'planned', 'mode-aware' or 'closure', got {prediction!r}")
        pred = {"planned": self.planned, "mode-aware": self.mode_aware}.get(prediction)
        if pred is None:
            pred = self.predicted.get(replay, self.mode_aware)
        meas = self.measured[replay]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = meas / pred
        return np.where((pred == 0) & (meas == 0), 1.0, r)

    def terminal_rows(self) -> list[dict[str, Any]]:
        """One row per constrained state at k = N: planned, mode-aware and measured std and the ratios."""
        N = self.N
        out = []
        for i in self.constrained:
            row: dict[str, Any] = {"state": self.states[i], "step": N, "planned": float(self.planned[N, i]),
                                   "mode_aware": float(self.mode_aware[N, i])}
            for rep, m in self.measured.items():
                row[f"measured_{rep}"] = float(m[N, i])
                row[f"ratio_{rep}"] = float(self.ratio(rep)[N, i])
                row[f"ratio_mode_aware_{rep}"] = float(self.ratio(rep, "mode-aware")[N, i])
                if rep in self.predicted:
                    row[f"closure_{rep}"] = float(self.predicted[rep][N, i])
                    row[f"ratio_closure_{rep}"] = float(self.ratio(rep, "closure")[N, i])
                if rep in self.predicted_mean:
                    row[f"mean_error_predicted_{rep}"] = float(self.predicted_mean[rep][N, i])
                if rep in self.measured_mean:
                    row[f"mean_error_measured_{rep}"] = float(self.measured_mean[rep][N, i])
            out.append(row)
        return out

    def lines(self) -> list[str]:
        """The terminal step of the constrained states, as the CLI prints it."""
        reps = list(self.measured)
        head = (f"  spread at k = {self.N} (std; planned = {self.planned_propagation} propagation, mode-aware = "
                "through the plan's own modes; per replay: the one-sided closure of that replay's contacts, and the "
                "measurement with its ratio to planned)")
        cols = "".join(f"  {'closure ' + r:>22}  {'measured ' + r:>22}" for r in reps)
        out = [head, f"    {'state':<22}{'planned':>11}{'mode-aware':>12}{cols}"]
        for row in self.terminal_rows():
            cells = "".join(f"  {row.get(f'closure_{r}', float('nan')):>22.4g}  {row[f'measured_{r}']:>10.4g} "
                            f"({row[f'ratio_{r}']:>6.3g}x)" for r in reps)
            out.append(f"    {row['state'][:22]:<22}{row['planned']:>11.4g}{row['mode_aware']:>12.4g}{cells}")
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: every state and step."""
        def arr(a: np.ndarray) -> list[list[float | None]]:
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in np.asarray(a, float)]
        return {"states": list(self.states), "constrained": list(self.constrained),
                "planned_propagation": self.planned_propagation, "planned": arr(self.planned),
                "mode_aware": arr(self.mode_aware), "measured": {k: arr(v) for k, v in self.measured.items()},
                "predicted": {k: arr(v) for k, v in self.predicted.items()},
                "predicted_mean": {k: arr(v) for k, v in self.predicted_mean.items()},
                "measured_mean": {k: arr(v) for k, v in self.measured_mean.items()},
                "samples": dict(self.samples), "terminal": self.terminal_rows()}


def spread_report(plan: Plan, evaluations: Sequence[Any]) -> SpreadReport:
    """Build the :class:`SpreadReport` of ``plan`` from its evaluations (one per replay).

    Parameters
    ----------
    plan : Plan
    evaluations : sequence of Evaluation
        Each contributes its ``cov`` and ``mean`` under its ``replay``; a later one of the
        same replay wins.
    """
    kw = {"psi_model": plan.task.psi_model, "y": plan.y}
    pred = {rep: propagate_mode_aware(plan.system, plan.task.Sigma0, plan.z, plan.lam, closure=rep, **kw)
            for rep in ("linear", "eps-consistent", "exact")}
    linear = pred.pop("linear")
    return SpreadReport(states=tuple(plan.system.state_names), constrained=tuple(constrained_states(plan)),
                        planned=_std(plan.Sigma_x),
                        planned_propagation=str(plan.options.get("propagation", "paper")),
                        mode_aware=_std(linear.Sigma_x),
                        measured={ev.replay: _std(ev.cov) for ev in evaluations},
                        samples={ev.replay: int(ev.samples) for ev in evaluations},
                        predicted={rep: _std(sp.Sigma_x) for rep, sp in pred.items()},
                        predicted_mean={rep: np.asarray(sp.mean, float) for rep, sp in pred.items()},
                        measured_mean={ev.replay: np.asarray(ev.mean, float) - np.asarray(plan.x, float)
                                       for ev in evaluations})
