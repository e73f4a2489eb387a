"""Figures of the closed-loop harness: the latency histogram and sampled trajectories.

``sdlcs closed-loop ... --out DIR`` writes both; ``benchmarks/mpc.py --docs-only`` draws the
ones in ``docs/mpc.md``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["plot_latency", "plot_trajectories"]


def plot_latency(results: Sequence[Any], ax: Any = None) -> Any:
    """Histogram of every step's latency (ms, log scale) per controller, the deadline marked.

    Parameters
    ----------
    results : sequence of ClosedLoopResult
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Figure
    """
    import matplotlib.pyplot as plt

    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
    lat_all = np.concatenate([np.asarray(r.latency, float).ravel() for r in results])
    lat_all = lat_all[lat_all > 0]
    lo = max(float(lat_all.min()) * 1e3 if lat_all.size else 1e-3, 1e-3)
    deadlines = [r.deadline for r in results if r.deadline is not None]
    hi = max(float(lat_all.max()) * 1e3 if lat_all.size else 1.0, *(1e3 * d for d in deadlines), lo * 10)
    bins = np.geomspace(lo, hi * 1.05, 60)
    for r in results:
        lat = np.asarray(r.latency, float).ravel() * 1e3
        ax.hist(lat[lat > 0], bins=bins, histtype="step", lw=1.4, label=f"{r.controller} ({lat.size} steps)")
    for d in sorted(set(deadlines)):
        ax.axvline(1e3 * d, color="k", ls="--", lw=1.2, label=f"deadline {1e3 * d:g} ms")
    ax.set_xscale("log")
    ax.set_xlabel("step latency (ms)")
    ax.set_ylabel("steps")
    ax.set_title(f"{results[0].system}: latency per step")
    ax.legend(fontsize=8)
    if fig is not None:
        fig.tight_layout()
    return fig if fig is not None else ax.figure


def plot_trajectories(result: Any, task: Any, *, episodes: int = 30, states: Sequence[int] | None = None) -> Any:
    """Sampled closed-loop state trajectories against the task's (untightened) bounds.

    Parameters
    ----------
    result : ClosedLoopResult
        With its trajectories kept.
    task : Task
        For the bounds (one-sided rows on a single state are drawn as lines).
    episodes : int
        How many episodes to draw (violating ones in red).
    states : sequence of int, optional
        Which states (default: those the task constrains, else all).

    Returns
    -------
    matplotlib Figure
    """
    import matplotlib.pyplot as plt

    X = np.asarray(result.trajectories, float)
    ineq = task.inequalities()
    single = [(int(np.flatnonzero(a)[0]), float(np.sign(a[np.flatnonzero(a)[0]])), b / abs(a[np.flatnonzero(a)[0]]), k)
              for a, b, k in zip(ineq.a, ineq.b, ineq.k) if np.count_nonzero(a) == 1]
    if states is None:
        states = sorted({j for j, *_ in single}) or list(range(X.shape[2] if X.ndim == 3 else 0))
    n = max(len(states), 1)
    fig, axes = plt.subplots(n, 1, figsize=(6.4, 2.2 * n + 0.6), sharex=True, squeeze=False)
    bad = np.zeros(X.shape[0], bool)
    if X.ndim == 3 and X.shape[1]:
        vals = np.einsum("slj,lj->sl", np.nan_to_num(X[:, ineq.k, :]), ineq.a)
        bad = (vals > ineq.b + 1e-9 * np.maximum(1.0, np.abs(ineq.b))).any(axis=1)
    show = np.arange(min(episodes, X.shape[0]))
    for ax, j in zip(axes[:, 0], states):
        if X.ndim == 3 and X.shape[1]:
            for e in show:
                ax.plot(X[e, :, j], color="tab:red" if bad[e] else "tab:blue", lw=0.7, alpha=0.6)
        for jj, sg, bound, k in single:
            if jj == j:
                ax.plot([k], [sg * bound], marker="_", color="k", ms=9, mew=1.6)
        ax.set_ylabel(f"x{j + 1}")
    axes[-1, 0].set_xlabel("step k")
    axes[0, 0].set_title(f"{result.system}: {result.controller}, {len(show)} episodes (red: violating); "
                         "black: bounds", fontsize=9)
    fig.tight_layout()
    return fig
