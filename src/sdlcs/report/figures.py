"""Tables (the layout of the paper's Tables I-III), figures (Figs. 3-8) and the written report.

Every function here takes plain values (rows of dicts, plans, evaluations) and writes
files; none of them solves or samples anything.  Figures need matplotlib (the ``plot``
extra); plot functions take ``ax=`` where that makes sense and return their artists.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sdlcs.io.npz import jsonable
from sdlcs.io.outputs import atomic_open, atomic_write_text
from sdlcs.errors import SdlcsError, TaskError

__all__ = ["table_markdown", "write_tables", "plot_plans", "plot_samples", "plot_pareto", "plot_spread",
           "claims_paragraph", "draw_bounds", "save_figure", "pyplot", "BAND_Z"]

#: z-score of the two-sided 99 % band drawn in Figs. 6-8.
BAND_Z = 2.5758293035489004

COLUMNS = ("method", "parameter", "status", "objective", "solve_time", "solver", "exact", "exact_ci",
           "eps_consistent", "eps_ci", "paper")


def _pct(v: float | None) -> str:
    return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.3f}"


def _ci(lo: float | None, hi: float | None) -> str:
    return "—" if lo is None or hi is None else f"[{lo:.3f}, {hi:.3f}]"


def table_markdown(rows: Sequence[dict[str, Any]], title: str) -> str:
    """A Markdown table in the layout of the paper's Tables I-III, one row per plan."""
    out = [f"### {title}", "",
           "| method | parameter | status | objective | solve time (s) | solver | violation, exact replay [95% CI] "
           "| violation, ε-consistent replay [95% CI] | paper |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        obj = "—" if r.get("objective") is None else f"{r['objective']:.6g}"
        st = "—" if r.get("solve_time") is None else f"{r['solve_time']:.2f}"
        out.append(f"| {r['method']} | {r['parameter']} | {r['status']} | {obj} | {st} | {r.get('solver') or '—'} | "
                   f"{_pct(r.get('exact'))} {_ci(r.get('exact_ci_low'), r.get('exact_ci_high'))} | "
                   f"{_pct(r.get('eps'))} {_ci(r.get('eps_ci_low'), r.get('eps_ci_high'))} | {_pct(r.get('paper'))} |")
    return "\n".join(out) + "\n"


def write_tables(rows: Sequence[dict[str, Any]], out: Path, stem: str = "tables") -> dict[str, Path]:
    """Write all rows as ``stem.csv`` and ``stem.json`` (Markdown goes into the report)."""
    out.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    csv_path = out / f"{stem}.csv"
    with atomic_open(csv_path, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    json_path = atomic_write_text(out / f"{stem}.json", json.dumps(jsonable(list(rows)), indent=1) + "\n")
    return {"csv": csv_path, "json": json_path}


def pyplot() -> Any:
    """``matplotlib.pyplot``, or an :class:`SdlcsError` saying which ``pip install`` adds it.

    The backend is not chosen here: that is left to the application (the ``sdlcs`` command
    selects the file-only "Agg").
    """
    try:
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - optional extra
        raise SdlcsError("figures need matplotlib: pip install 'sdlcs[plot]'") from None
    return plt


def _axes(ax: Any, shape: tuple[int, int], figsize: tuple[float, float], **kw: Any) -> tuple[Any, np.ndarray]:
    """The figure and a (rows, cols) array of axes: new ones, or ``ax`` (any array-like of that many)."""
    if ax is None:
        fig, axes = pyplot().subplots(*shape, figsize=figsize, squeeze=False, **kw)
        return fig, axes
    axes = np.asarray(ax, dtype=object).reshape(-1)
    if axes.size != shape[0] * shape[1]:
        raise TaskError(f"ax: this figure needs {shape[0] * shape[1]} axes ({shape[0]} x {shape[1]}), got {axes.size}")
    return axes[0].figure, axes.reshape(shape)


def save_figure(fig: Any, stem: str | Path, suffixes: Sequence[str] = (".png", ".pdf"), dpi: int = 200) -> list[Path]:
    """Write ``fig`` as ``stem`` with each suffix, close it, and return the paths."""
    stem = Path(stem)
    out = [stem.with_suffix(s) for s in suffixes]
    try:
        for f in out:
            with atomic_open(f, "wb") as fh:  # a killed run never leaves a torn figure
                fig.savefig(fh, dpi=dpi, format=f.suffix[1:])
    finally:
        pyplot().close(fig)
    return out


def _bounds_of(task: Any, state: int) -> list[tuple[str, float, list[int]]]:
    """(side, value, steps) of the chance constraints on one coordinate."""
    out = []
    for c in task.constraints:
        nz = np.flatnonzero(c.a)
        if len(nz) == 1 and nz[0] == state:
            sgn = np.sign(c.a[state])
            for side, v in (("hi", c.hi), ("lo", c.lo)):
                if v is not None:
                    val = v / c.a[state]
                    s = side if sgn > 0 else ("lo" if side == "hi" else "hi")
                    out.append((s, float(val), list(c.steps)))
    return out


def draw_bounds(ax: Any, task: Any, state: int, dt: float) -> list[Any]:
    """Draw the chance-constraint bounds of one coordinate: dashed over steps, a bar at a single step."""
    arts = []
    first = True
    for side, val, steps in _bounds_of(task, state):
        t = np.asarray(steps) * dt
        if len(steps) == 1:
            arts.append(ax.plot([t[0] - 0.4 * dt, t[0] + 0.4 * dt], [val, val], color="k", lw=2.0,
                                label="bound" if first else None)[0])
        else:
            arts.append(ax.plot(t, np.full(t.shape, val), color="k", ls="--", lw=1.0,
                                label="bound" if first else None)[0])
        first = False
    return arts


def plot_plans(plans: Sequence[Any], dt: float, title: str = "", ax: Any = None) -> Any:
    """Figs. 3-5: planned states (those with chance constraints) and inputs for each Δ.

    Parameters
    ----------
    plans : sequence of Plan
        The MIQPCC plans, one per Δ.
    dt : float
        Time step (s), for the time axis.
    title : str
    ax : sequence of matplotlib Axes, optional
        One per panel (the constrained states, then the inputs); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import colormaps

    p0 = plans[0]
    states = sorted({int(np.flatnonzero(c.a)[0]) for c in p0.task.constraints if np.count_nonzero(c.a) == 1})
    nu = p0.u.shape[1]
    n = len(states) + nu
    fig, axes = _axes(ax, (n, 1), (3.5, 1.7 * n + 0.6), sharex=True)
    cmap = colormaps["viridis"]
    t_x = np.arange(p0.N + 1) * dt
    t_u = np.arange(p0.N) * dt
    for j, pl in enumerate(plans):
        col = cmap(j / max(len(plans) - 1, 1))
        lab = f"Δ = {pl.task.delta:g}"
        for r, s in enumerate(states):
            axes[r, 0].plot(t_x, pl.x[:, s], color=col, lw=1.2, label=lab)
        for i in range(nu):
            axes[len(states) + i, 0].step(t_u, pl.u[:, i], where="post", color=col, lw=1.2, label=lab)
    names = p0.system.state_names
    for r, s in enumerate(states):
        draw_bounds(axes[r, 0], p0.task, s, dt)
        axes[r, 0].set_ylabel(f"x{s + 1}: {names[s]}", fontsize=7)
    for i in range(nu):
        axes[len(states) + i, 0].set_ylabel(f"u{i + 1}: {p0.system.input_names[i]}", fontsize=7)
    axes[-1, 0].set_xlabel("time t (s)")
    axes[0, 0].legend(fontsize=6, loc="best", ncol=2)
    for ax in axes[:, 0]:
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return fig


def plot_samples(panels: Sequence[tuple[str, Any, Any]], state: int, dt: float, title: str = "", ax: Any = None,
                 max_lines: int = 1000) -> Any:
    """Figs. 6-8: sampled trajectories of one coordinate, with the plan's 99 % band and the bounds.

    Parameters
    ----------
    panels : sequence of (label, Plan, Evaluation)
        Each evaluation must hold trajectories.  Laid out in rows of two.
    state : int
        The coordinate to show.
    dt : float
        Time step (s).
    title : str
    ax : sequence of matplotlib Axes, optional
        ``2 · ceil(len(panels) / 2)`` axes, row by row; default a new figure.
    max_lines : int
        Most sampled trajectories drawn per panel.

    Returns
    -------
    matplotlib.figure.Figure
    """
    ncol = 2
    nrow = -(-len(panels) // ncol)
    fig, axes = _axes(ax, (nrow, ncol), (7.0, 2.3 * nrow + 0.5), sharex=True)
    for idx, (label, plan, ev) in enumerate(panels):
        ax = axes[idx // ncol, idx % ncol]
        t = np.arange(plan.N + 1) * dt
        X = ev.trajectories[:max_lines, :, state]
        ax.plot(t, X.T, color="tab:blue", lw=0.3, alpha=0.15)
        sd = np.sqrt(np.maximum(plan.Sigma_x[:, state, state], 0.0))
        ax.plot(t, plan.x[:, state], color="k", lw=1.0, label="plan x̄")
        ax.plot(t, plan.x[:, state] + BAND_Z * sd, color="tab:red", lw=1.0, label="99 % band")
        ax.plot(t, plan.x[:, state] - BAND_Z * sd, color="tab:red", lw=1.0)
        draw_bounds(ax, plan.task, state, dt)
        lo = min(X.min(), plan.x[:, state].min())
        hi = max(X.max(), plan.x[:, state].max())
        for _, val, _ in _bounds_of(plan.task, state):
            lo, hi = min(lo, val), max(hi, val)
        pad = 0.05 * (hi - lo + 1e-12)
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(f"{label}: violation {ev.rate:.3f}", fontsize=7)
        ax.set_ylabel(f"x{state + 1}: {plan.system.state_names[state]}", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if idx == 0:
            ax.legend(fontsize=6, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)")
    for j in range(len(panels), nrow * ncol):
        axes[j // ncol, j % ncol].axis("off")
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return fig


def _min_slack(plan: Any, state: int) -> float:
    """Smallest distance of x̄ to the running (non-terminal) bounds of ``state``."""
    best = np.inf
    for side, val, steps in _bounds_of(plan.task, state):
        st = [k for k in steps if k < plan.N]
        if not st:
            continue
        v = plan.x[st, state]
        best = min(best, float(np.min(val - v if side == "hi" else v - val)))
    return best


def claims_paragraph(system: str, rows: Sequence[dict[str, Any]], plans: Sequence[Any], state: int) -> str:
    """A paragraph saying which of the paper's four claims hold here, with the numbers."""
    miq = [r for r in rows if r["method"] == "miqpcc" and r["status"] in ("optimal", "feasible")]
    base = [r for r in rows if r["method"] != "miqpcc" and r.get("exact") is not None]
    parts = [f"**{system}.**"]
    for key, name in (("exact", "exact"), ("eps", "ε-consistent")):
        vals = [(r["delta"], r.get(key), r.get(f"{key}_ci_high")) for r in miq if r.get(key) is not None]
        if not vals:
            continue
        over = [(d, v) for d, v, _ in vals if v > d]
        strict = all(h is not None and h <= d for d, _, h in vals)
        if not over:
            parts.append(f"Under the {name} replay, violation ≤ Δ holds at every Δ"
                         + (" (even the upper 95 % bound)." if strict else " (point estimates; some upper bounds exceed Δ)."))
        else:
            parts.append(f"Under the {name} replay, violation ≤ Δ does **not** hold at "
                         + ", ".join(f"Δ = {d:g} (rate {v:.3f})" for d, v in over) + ".")
    if base and miq:
        worst_miq = max(r["exact"] for r in miq if r.get("exact") is not None)
        lower = [r for r in base if r["exact"] <= worst_miq]
        if not lower:
            parts.append(f"The baselines violate more than every MIQPCC plan (their exact rates "
                         f"{min(r['exact'] for r in base):.3f}–{max(r['exact'] for r in base):.3f} against at most "
                         f"{worst_miq:.3f}): the claim holds.")
        else:
            parts.append("The claim that the baselines violate far more does **not** hold for "
                         + ", ".join(f"{r['method']} {r['parameter']} ({r['exact']:.3f})" for r in lower)
                         + f", against the MIQPCC's worst {worst_miq:.3f}.")
    elif not base:
        parts.append("No baseline produced a plan, so their comparison is not available.")
    if len(plans) >= 2:
        ps = sorted(plans, key=lambda p: -p.task.delta)
        objs = [p.objective for p in ps]
        mono = all(b >= a - 1e-7 * abs(a) for a, b in zip(objs, objs[1:]))
        parts.append(("Cost rises as Δ falls" if mono else "Cost does **not** rise monotonically as Δ falls")
                     + " (" + ", ".join(f"{p.task.delta:g}: {p.objective:.5g}" for p in ps) + ").")
        sl = [_min_slack(p, state) for p in ps]
        if all(np.isfinite(sl)):
            mono = all(b >= a - 1e-9 for a, b in zip(sl, sl[1:]))
            parts.append(("Trajectories move away from the bounds as Δ falls" if mono else
                          "Trajectories do **not** move monotonically away from the bounds as Δ falls")
                         + f": the closest approach of x{state + 1} to its running bound is "
                         + ", ".join(f"{s:.4g}" for s in sl) + ".")
    return " ".join(parts)


def plot_pareto(rows: Sequence[dict[str, Any]], title: str = "", ax: Any = None) -> Any:
    """Cost against measured violation, one series per method, with the Δ of each point.

    The paper's method ("miqpcc") is drawn as the reference; the line y = x marks where the
    measured violation equals Δ on the second panel.

    Parameters
    ----------
    rows : sequence of dict
        Sweep rows (:func:`sdlcs.control.sweep.sweep`) with method, delta, violation, objective.
    title : str
    ax : pair of matplotlib Axes, optional
        Default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes2 = _axes(ax, (1, 2), (7.0, 3.0))
    axes = axes2[0]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for m in methods:
        pts = sorted(((float(r["violation"]), float(r["objective"]), float(r["delta"])) for r in rows
                      if r["method"] == m and r.get("violation") not in (None, "") and r.get("objective") not in (None, "")),
                     key=lambda t: t[2])
        if not pts:
            continue
        v, c, d = zip(*pts)
        style = dict(marker="o", lw=1.5 if m == "miqpcc" else 1.0, color="k" if m == "miqpcc" else None)
        axes[0].plot(v, c, label=m, **style)
        axes[1].plot(d, v, label=m, **style)
        for vi, ci, di in pts:
            axes[0].annotate(f"{di:g}", (vi, ci), fontsize=5, xytext=(2, 2), textcoords="offset points")
    lim = max([float(r["delta"]) for r in rows] + [0.0])
    axes[1].plot([0, lim], [0, lim], color="gray", ls=":", lw=1, label="violation = Δ")
    axes[0].set_xlabel("measured violation rate")
    axes[0].set_ylabel("plan cost (objective)")
    axes[1].set_xlabel("Δ asked for")
    axes[1].set_ylabel("measured violation rate")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return fig


def plot_spread(report: Any, title: str = "", ax: Any = None, dt: float | None = None) -> Any:
    """Planned against measured std per step, one panel per constrained state.

    ``report`` is a :class:`sdlcs.evaluation.spread.SpreadReport`: the std the plan's margins
    used (solid), the mode-aware prediction for its modes (dashed), with each replay's
    one-sided closure (dotted, the replay's colour) and the Monte Carlo std of each replay
    (markers).
    Returns the figure.
    """
    idx = list(report.constrained)
    fig, axes = _axes(ax, (1, len(idx)), (4.2 * len(idx), 3.2))
    k = np.arange(report.N + 1)
    t = k * dt if dt else k
    marks = {"exact": ("o", "tab:red"), "eps-consistent": ("s", "tab:green")}
    for a, i in zip(axes.ravel(), idx):
        a.plot(t, report.planned[:, i], color="black", lw=1.6, label=f"planned ({report.planned_propagation})")
        a.plot(t, report.mode_aware[:, i], color="tab:blue", lw=1.4, ls="--", label="mode-aware (plan's modes)")
        for rep, pr in (getattr(report, "predicted", None) or {}).items():
            col = marks.get(rep, ("^", "tab:gray"))[1]
            a.plot(t, pr[:, i], color=col, lw=1.2, ls=":", label=f"mode-aware, {rep} closure")
        for rep, m in report.measured.items():
            mk, col = marks.get(rep, ("^", "tab:gray"))
            a.plot(t, m[:, i], ls="none", marker=mk, ms=3.5, color=col,
                   label=f"Monte Carlo, {rep} ({report.samples.get(rep, 0):,})")
        a.set_title(report.states[i])
        a.set_xlabel("time (s)" if dt else "step k")
        a.set_ylabel("std")
        a.grid(alpha=0.3)
    axes.ravel()[0].legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
