"""Sweeps: many (system, method, Δ, options) points, each one solve plus its Monte Carlo evaluation.

Points run through :func:`sdlcs.evaluation.parallel.run_units` (local processes or a Dask cluster).
Each point's seed is spawned from the sweep's seed and a stable hash of the point, so a
point computes the same numbers wherever and whenever it runs, and adding points to a
sweep does not change the others.  Results go into one table with the full provenance of
each row: Parquet (pyarrow) when the ``dask`` extra is installed, else CSV.  The table is
rewritten (atomically) after every point, so an interrupted sweep resumes from it.

An existing table is continued only if it is a sweep table (every row has the ``key``
column that names its point): :func:`check_table` refuses any other file, so a sweep never
writes over a file it did not write unless asked (``force=True``, the command's
``--force``).  A sweep table itself is always continued, never thrown away: to start
afresh, remove it or name another.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from sdlcs._version import __version__
from sdlcs.io.machine import machine_info
from sdlcs.io.npz import jsonable
from sdlcs.io.outputs import atomic_open, check_outputs
from sdlcs.errors import OutputError, SdlcsError, TaskError

__all__ = ["SweepPoint", "run_point", "sweep", "read_table", "table_path", "check_table", "is_sweep_table",
           "VARIANTS"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep.

    Attributes
    ----------
    system : str
        A preset name or a system file.
    method : str
        A compiler ("miqpcc", "deterministic", "erm", "ccc-nlp", ...) or a variant of
        :data:`VARIANTS` ("certified", "riskalloc", "closed-loop", "mode-aware").
    delta : float
    options : tuple of (str, value)
        Method options.
    samples : int
    seed : int
        The sweep's base seed.
    replay : str
    """

    system: str
    method: str
    delta: float
    options: tuple[tuple[str, Any], ...] = ()
    samples: int = 1000
    seed: int = 0
    replay: str = "exact"

    def key(self) -> str:
        """Stable identity of the point (used for resuming and for its seed)."""
        text = json.dumps(jsonable([self.system, self.method, self.delta, list(self.options), self.samples,
                                    self.seed, self.replay]), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def seed_sequence(self) -> np.random.SeedSequence:
        """The point's own seed, spawned from the base seed by the point's key."""
        return np.random.SeedSequence(self.seed, spawn_key=(int(self.key()[:8], 16),))


def _plan_fields(plan: Any) -> dict[str, Any]:
    """The row fields of a solved plan."""
    return {"status": plan.status, "objective": plan.objective, "gap": plan.gap, "solve_time": plan.solve_time,
            "solver": plan.solver, "solver_version": plan.solver_version}


def _eval_fields(ev: Any) -> dict[str, Any]:
    """The row fields of a Monte Carlo evaluation."""
    return {"violation": ev.rate, "ci_low": ev.ci_low, "ci_high": ev.ci_high, "violations": ev.violations,
            "lcp_unsolved": ev.lcp_unsolved}


def _plain(system: Any, task: Any, point: SweepPoint, ss: np.random.SeedSequence) -> dict[str, Any]:
    """A compiler of :data:`sdlcs.formulations.base.METHODS`: one solve and its evaluation."""
    from sdlcs.api import solve
    from sdlcs.evaluation.montecarlo import evaluate

    plan = solve(system, task, method=point.method, **dict(point.options))
    ev = evaluate(plan, point.samples, seed=ss, replay=point.replay)
    return {**_plan_fields(plan), **_eval_fields(ev)}


def _certified(system: Any, task: Any, point: SweepPoint, ss: np.random.SeedSequence) -> dict[str, Any]:
    """:func:`sdlcs.control.certify.certify`; the row's rate and bound are the certificate's (fresh samples)."""
    from sdlcs.control.certify import certify

    opts = dict(point.options)
    tune = int(opts.pop("tune_samples", min(int(point.samples), 10_000)))
    res = certify(system, task, samples=int(point.samples), tune_samples=tune, seed=ss, replay=point.replay, **opts)
    c = res.certificate
    return {**_plan_fields(res.plan), "violation": c.rate, "ci_low": 0.0, "ci_high": c.bound,
            "violations": c.violations, "lcp_unsolved": 0, "certified": c.certified, "bound": c.bound,
            "iterations": c.iterations, "margin_scale": c.tightening["margin_scale"], "cert_method": c.method,
            "uncertified_objective": c.uncertified_objective, "cost_premium": c.cost_premium}


def _riskalloc(system: Any, task: Any, point: SweepPoint, ss: np.random.SeedSequence) -> dict[str, Any]:
    """:func:`sdlcs.control.riskalloc.iterative_risk_allocation` and the evaluation of its plan."""
    from sdlcs.control.riskalloc import iterative_risk_allocation
    from sdlcs.evaluation.montecarlo import evaluate

    res = iterative_risk_allocation(system, task, **dict(point.options))
    ev = evaluate(res.plan, point.samples, seed=ss, replay=point.replay)
    return {**_plan_fields(res.plan), **_eval_fields(ev), "iterations": res.iterations,
            "uniform_objective": res.uniform_objective, "cost_reduction": res.cost_reduction}


def _mode_aware(system: Any, task: Any, point: SweepPoint, ss: np.random.SeedSequence) -> dict[str, Any]:
    """:func:`sdlcs.control.modeaware.solve_mode_aware` (option ``method``, default the consistent variant)
    and the evaluation of its plan."""
    from sdlcs.control.modeaware import solve_mode_aware
    from sdlcs.evaluation.montecarlo import evaluate

    opts = dict(point.options)
    opts.setdefault("method", "miqpcc-consistent")
    res = solve_mode_aware(system, task, **opts)
    ev = evaluate(res.plan, point.samples, seed=ss, replay=point.replay)
    return {**_plan_fields(res.plan), **_eval_fields(ev), "iterations": len(res.iterations) - 1,
            "converged": res.converged, "ma_method": opts["method"], "ma_time": res.elapsed}


def _closed_loop(system: Any, task: Any, point: SweepPoint, ss: np.random.SeedSequence) -> dict[str, Any]:
    """:func:`sdlcs.control.closedloop.closed_loop`; the row's cost is the mean realized cost."""
    from sdlcs.control.closedloop import closed_loop

    opts = dict(point.options)
    n = int(opts.pop("closed_loop_samples", min(int(point.samples), 200)))
    res = closed_loop(system, task, samples=n, seed=ss, **opts)
    tm = res.timing()
    sm = res.summary()
    return {"status": "closed-loop", "objective": res.cost_mean, "gap": float("nan"),
            "solve_time": tm.get("p50", float("nan")), "solver": "condensed-qp+scip",
            "solver_version": str(res.info.get("qp_solver", "")), "violation": res.rate, "ci_low": res.ci_low,
            "ci_high": res.ci_high, "violations": res.violations, "lcp_unsolved": res.lcp_unsolved,
            "closed_loop_samples": n, **{f"time_{k}": v for k, v in tm.items()}, "cost_std": res.cost_std,
            "open_loop_objective": res.open_loop_objective, "slack_steps": sm["slack_steps"],
            "unverified_steps": sm["unverified_steps"], "deadline_misses": sm["deadline_misses"],
            "budget": res.budget, "controller": res.controller, "contact": res.info.get("contact")}


#: Sweep methods that are more than one compile + solve: name -> function(system, task, point,
#: seed) -> row fields.  Any other method name is a compiler of
#: :data:`sdlcs.formulations.base.METHODS`, solved once and evaluated.
VARIANTS: dict[str, Callable[[Any, Any, SweepPoint, np.random.SeedSequence], dict[str, Any]]] = {
    "certified": _certified,
    "riskalloc": _riskalloc,
    "closed-loop": _closed_loop,
    "mode-aware": _mode_aware,
}


def run_point(point: SweepPoint) -> dict[str, Any]:
    """Solve and evaluate one point; failures become rows with an error, never exceptions."""
    from sdlcs.presets import get_preset

    t0 = time.perf_counter()
    row: dict[str, Any] = {"key": point.key(), "system": point.system, "method": point.method, "delta": point.delta,
                           "options": json.dumps(jsonable(dict(point.options))), "samples": point.samples,
                           "seed": point.seed, "replay": point.replay, "sdlcs": __version__}
    try:
        preset = get_preset(point.system)
        task = preset.task.with_delta(point.delta)
        fields = VARIANTS.get(point.method, _plain)(preset.system, task, point, point.seed_sequence())
        row.update({k: (json.dumps(jsonable(v)) if isinstance(v, (dict, list, tuple)) else v)
                    for k, v in fields.items()})
        row.update(system_hash=_system_hash(preset.system), task=json.dumps(jsonable(task.to_dict())), error="")
    except SdlcsError as exc:
        row.update(status="no plan", error=f"{type(exc).__name__}: {exc}")
    row["elapsed"] = time.perf_counter() - t0
    return row


def _system_hash(system: Any) -> str:
    h = hashlib.sha256()
    for k, v in sorted(system.arrays().items()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()[:16]


def _has_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def table_path(out: str | Path) -> Path:
    """The file a sweep writes for ``out``: ``out`` itself, or a ``.csv`` beside a ``.parquet``
    when pyarrow is not installed."""
    out = Path(out)
    if str(out).strip() in ("", "."):
        raise OutputError("--out: give a file name for the sweep table, e.g. --out sweep.parquet")
    if out.suffix == ".parquet" and not _has_pyarrow():
        return out.with_suffix(".csv")
    return out


def is_sweep_table(path: str | Path) -> bool:
    """Whether ``path`` is a readable sweep table: every row names its point in ``key``."""
    try:
        rows = read_table(path)
    except TaskError:
        return False
    return all(isinstance(r.get("key"), str) and r.get("key") for r in rows)


def check_table(path: str | Path, *, force: bool = False, inputs: Sequence[str | Path] = ()) -> bool:
    """Check, before any work, that the sweep table ``path`` may be continued or written.

    An existing sweep table is continued; an existing file that is not a sweep table is
    refused unless ``force`` (then it is replaced); an input is never written over; the
    folder must accept files.  Returns whether an existing table is continued.

    Raises
    ------
    OutputError
    """
    path = Path(path)
    if path.suffix not in (".parquet", ".csv"):
        raise OutputError(f"--out {str(path)!r}: the sweep table is a .parquet or a .csv file")
    resume = path.is_file() and is_sweep_table(path)
    if path.is_file() and not resume and not force:
        raise OutputError(f"--out {str(path)!r} exists and is not a sweep table (it has no 'key' column); "
                          "pass --force to replace it, or choose another name")
    check_outputs([path], force=resume or force, inputs=inputs)
    return resume


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a sweep table (Parquet or CSV by suffix); [] if it does not exist."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            return pq.read_table(path).to_pylist()
        with path.open(newline="", encoding="utf-8") as f:
            return [dict(r) for r in csv.DictReader(f)]
    except Exception as exc:  # corrupt file
        raise TaskError(f"cannot read the sweep table {str(path)!r} ({exc}); move it away or pass another --out") from None


def _write_table(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    norm = [{k: r.get(k) for k in keys} for r in rows]
    if path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = {k: [None if v is None else (v if isinstance(v, (int, float, bool)) else str(v)) for v in
                    (r[k] for r in norm)] for k in keys}
        for k, vals in cols.items():  # mixed types -> strings
            kinds = {type(v) for v in vals if v is not None}
            if len(kinds) > 1 and not kinds <= {int, float}:
                cols[k] = [None if v is None else str(v) for v in vals]
        with atomic_open(path, "wb") as f:
            pq.write_table(pa.table(cols), f)
    else:
        with atomic_open(path, "w", encoding="utf-8", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(norm)


def sweep(points: Sequence[SweepPoint], out: str | Path, *, jobs: int = 1, scheduler: Any = None,
          progress: Callable[[str], None] | None = None, force: bool = False) -> list[dict[str, Any]]:
    """Run the points not yet in the table ``out`` and return all rows.

    ``out`` ending in ``.parquet`` needs pyarrow; without it a ``.csv`` beside it is used
    (:func:`table_path`).  An existing sweep table is continued; any other existing file is
    refused unless ``force=True``, which replaces it (:func:`check_table`, run before any
    point).
    """
    given = Path(out)
    out = table_path(given)
    if out != given:
        log.warning("pyarrow is not installed; writing %s instead (pip install 'sdlcs[dask]' for Parquet)", out)
    rows = read_table(out) if check_table(out, force=force) else []
    have = {r["key"] for r in rows}
    todo = [p for p in points if p.key() not in have]
    if progress:
        progress(f"sweep: {len(points)} points, {len(points) - len(todo)} already in {out}, {len(todo)} to run")
    machine = json.dumps(jsonable({k: machine_info()[k] for k in ("cpu", "cores", "platform", "python")}))

    def arrived(i: int, row: dict[str, Any]) -> None:
        row["machine"] = machine
        rows.append(row)
        _write_table(out, rows)
        if progress:
            progress(f"  {row['system']} {row['method']} Δ={row['delta']:g}: {row.get('status')} "
                     f"objective={row.get('objective')} violation={row.get('violation')} ({row['elapsed']:.1f} s)")

    from sdlcs.evaluation.parallel import run_units

    run_units(run_point, todo, jobs=jobs, scheduler=scheduler, on_result=arrived)
    order = {p.key(): i for i, p in enumerate(points)}
    return sorted(rows, key=lambda r: order.get(r["key"], len(order)))
