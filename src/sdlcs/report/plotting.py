"""``sdlcs.plot``: one figure of a plan, and of its Monte Carlo evaluation when given.

For each shown state: the planned mean x̄_k, its 99 % band x̄ ± 2.576 σ (from Σ_x of
eq. (13b)), the chance-constraint bounds, and, with an evaluation, the sampled trajectories
(kept with ``keep_trajectories=True``) or else the sampled mean and 99 % band.  Then one
panel per input.  The drawing of the bounds and the band are those of the paper's figures
(:mod:`sdlcs.report.figures`); this function only lays them out for a single plan.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from sdlcs.errors import TaskError
from sdlcs.model.validate import check_type
from sdlcs.report.figures import BAND_Z, draw_bounds, pyplot

__all__ = ["plot", "default_states", "check_pair"]


def _state_index(plan: Any, s: int | str) -> int:
    names = list(plan.system.state_names)
    if isinstance(s, (int, np.integer)) and not isinstance(s, bool):
        if not 0 <= int(s) < len(names):
            raise TaskError(f"plot: state index {s} is outside 0..{len(names) - 1}")
        return int(s)
    if s in names:
        return names.index(str(s))
    if isinstance(s, str) and s[:1] == "x" and s[1:].isdigit() and 1 <= int(s[1:]) <= len(names):
        return int(s[1:]) - 1
    import difflib

    close = difflib.get_close_matches(str(s), names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; the states are {', '.join(names)}"
    raise TaskError(f"plot: no state {s!r}{hint}")


def check_pair(plan: Any, ev: Any = None) -> None:
    """Raise unless ``plan`` is a Plan and ``ev`` (if given) an Evaluation of that plan.

    An evaluation records the plan's x̄ it rolled out (``plan_mean``); it must be that of
    ``plan``, to the last digits, or the figure would mix two plans (or two systems).
    """
    from sdlcs.evaluation.montecarlo import Evaluation
    from sdlcs.plan import Plan

    check_type("plan", plan, Plan, where="plot: ", what="an sdlcs.Plan (from sdlcs.solve or Plan.load)")
    check_type("ev", ev, Evaluation, where="plot: ", what="an sdlcs Evaluation (from sdlcs.evaluate or "
               "Evaluation.load)", optional=True)
    if ev is None:
        return
    pm = np.asarray(ev.plan_mean, dtype=float)
    same = pm.shape == plan.x.shape and bool(np.allclose(pm, plan.x, rtol=1e-9, atol=1e-12))
    if not same:
        ps = ev.plan_summary or {}
        parts = [f"system {ps['system']!r}" if isinstance(ps.get("system"), str) else "",
                 str(ps["method"]) if isinstance(ps.get("method"), str) else "",
                 f"Δ = {ps['delta']:g}" if isinstance(ps.get("delta"), (int, float)) else ""]
        other = ", ".join(p for p in parts if p)
        raise TaskError(f"plot: the evaluation is of another plan ({other or f'x̄ of shape {pm.shape}'}), not of "
                        f"this one (system {plan.system.name!r}, {plan.method}, Δ = {plan.task.delta:g}); give the "
                        "evaluation of this plan (sdlcs evaluate PLAN.npz --out EVAL.npz)")


def default_states(plan: Any) -> list[int]:
    """The states that carry a one-state chance constraint; all states (up to 6) if none do."""
    out = sorted({int(np.flatnonzero(c.a)[0]) for c in plan.task.constraints if np.count_nonzero(c.a) == 1})
    return out or list(range(min(plan.system.nx, 6)))


def plot(plan: Any, ev: Any = None, ax: Any = None, *, states: Sequence[int | str] | None = None,
         dt: float | None = None, inputs: bool = True, max_lines: int = 300) -> Any:
    """Plot a plan (and its evaluation): states with bands and bounds, then inputs.

    Parameters
    ----------
    plan : Plan
    ev : Evaluation, optional
        Its Monte Carlo evaluation; sampled trajectories are drawn when it kept them.
    ax : matplotlib Axes, optional
        Draw only the first shown state into this axes.
    states : sequence of int or str, optional
        States to show, by index or name (default: those with one-state chance constraints).
    dt : float, optional
        Time step (s) for the time axis; default: the axis counts steps k.
    inputs : bool
        Add one panel per input (ignored with ``ax``).
    max_lines : int
        Most sampled trajectories drawn per panel.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into (``ax.figure`` when ``ax`` is given).
    """
    check_pair(plan, ev)
    plt = pyplot()
    idx = [_state_index(plan, s) for s in states] if states is not None else default_states(plan)
    if not idx:
        raise TaskError("plot: give at least one state")
    step = 1.0 if dt is None else float(dt)
    if not np.isfinite(step) or step <= 0:
        raise TaskError(f"plot: dt must be a positive time step, got {dt!r}")
    if ax is not None:
        axes_x, axes_u, fig = [ax], [], ax.figure
        idx = idx[:1]
    else:
        nu = plan.u.shape[1] if inputs else 0
        n = len(idx) + nu
        fig, axs = plt.subplots(n, 1, figsize=(6.0, 1.9 * n + 0.7), sharex=True, squeeze=False)
        axes_x, axes_u = list(axs[: len(idx), 0]), list(axs[len(idx):, 0])
    t = np.arange(plan.N + 1) * step
    names = plan.system.state_names
    traj = getattr(ev, "trajectories", None) if ev is not None else None
    for a, s in zip(axes_x, idx):
        if traj is not None:
            X = traj[:max_lines, :, s]
            a.plot(t, X.T, color="tab:blue", lw=0.4, alpha=0.15)
            a.plot([], [], color="tab:blue", lw=0.8, label=f"{min(len(traj), max_lines)} samples")
        elif ev is not None:
            sd = np.sqrt(np.maximum(ev.cov[:, s, s], 0.0))
            a.fill_between(t, ev.mean[:, s] - BAND_Z * sd, ev.mean[:, s] + BAND_Z * sd, color="tab:blue",
                           alpha=0.2, lw=0, label="sampled 99 % band")
        sd = np.sqrt(np.maximum(plan.Sigma_x[:, s, s], 0.0))
        a.plot(t, plan.x[:, s], color="k", lw=1.2, label="plan x̄")
        if np.any(sd > 0):
            a.plot(t, plan.x[:, s] + BAND_Z * sd, color="tab:red", lw=0.9, label="99 % band")
            a.plot(t, plan.x[:, s] - BAND_Z * sd, color="tab:red", lw=0.9)
        draw_bounds(a, plan.task, s, step)
        a.set_ylabel(f"x{s + 1}: {names[s]}", fontsize=8)
        a.grid(alpha=0.3)
        a.tick_params(labelsize=7)
    for i, a in enumerate(axes_u):
        a.step(t, np.append(plan.u[:, i], plan.u[-1, i]), where="post", color="tab:green", lw=1.2)
        a.set_ylabel(f"u{i + 1}: {plan.system.input_names[i]}", fontsize=8)
        a.grid(alpha=0.3)
        a.tick_params(labelsize=7)
    last = (axes_x + axes_u)[-1]
    last.set_xlabel("step k" if dt is None else "time t (s)")
    axes_x[0].legend(fontsize=7, loc="best")
    title = f"{plan.system.name}: {plan.method} plan, Δ = {plan.task.delta:g}"
    if ev is not None:
        title += f"; {ev.replay} replay, violation {ev.rate:.3g} ({ev.samples} samples)"
    if ax is None:
        fig.suptitle(title, fontsize=9)
        fig.tight_layout()
    else:
        ax.set_title(title, fontsize=8)
    return fig
