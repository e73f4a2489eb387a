"""``sdlcs reproduce``: rebuild the paper's Tables I-III and Figs. 3-8 from scratch.

Stages per system: plan (MIQPCC at the table's four Δ as a warm-started sweep, smallest Δ
first; ERM at three β; [14] at Δ_z = 0.5),
evaluate (both replays, ``samples`` rollouts, exact Clopper-Pearson intervals), then
tables, figures and ``report.md``.  Plans and evaluations are cached under ``DIR/cache``,
keyed by a hash of everything they depend on, so a rerun recomputes only what changed;
``force=True`` recomputes everything.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from sdlcs._version import __version__
from sdlcs.io.machine import machine_info
from sdlcs.io.npz import jsonable
from sdlcs.errors import SdlcsError
from sdlcs.evaluation.montecarlo import Evaluation, evaluate
from sdlcs.plan import Plan
from sdlcs.model.preset import Preset
from sdlcs.presets import PRESETS, get_preset

__all__ = ["reproduce", "plan_specs", "PlanSpec"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanSpec:
    """One plan of a table: method, its options, and the Δ of the task."""

    system: str
    method: str
    options: tuple[tuple[str, Any], ...]
    delta: float
    parameter: str
    paper: float | None

    def key(self, preset: Preset) -> str:
        """Hash of everything the plan depends on."""
        h = hashlib.sha256()
        for k, v in sorted(preset.system.arrays().items()):
            h.update(k.encode())
            h.update(np.ascontiguousarray(v).tobytes())
        h.update(json.dumps(jsonable({"task": preset.task.with_delta(self.delta).to_dict(), "method": self.method,
                                      "options": dict(self.options), "sdlcs": __version__,
                                      "system": preset.system.to_dict()}), sort_keys=True).encode())
        return h.hexdigest()[:20]


def plan_specs(preset: Preset, baselines: bool = True) -> list[PlanSpec]:
    """The plans of one table: MIQPCC at each Δ, then ERM at each β and [14] at Δ_z."""
    specs = [PlanSpec(preset.name, "miqpcc", (), d, f"Δ = {d:g}", preset.paper_rates["miqpcc"][i])
             for i, d in enumerate(preset.table_deltas)]
    if baselines:
        d0 = preset.task.delta
        specs += [PlanSpec(preset.name, "erm", (("beta", b),), d0, f"β = {b:g}", preset.paper_rates["erm"][i])
                  for i, b in enumerate(preset.erm_betas)]
        specs.append(PlanSpec(preset.name, "ccc-nlp", (("delta_z", preset.ccc_delta_z),), d0,
                              f"Δ_z = {preset.ccc_delta_z:g}", preset.paper_rates["ccc"]))
    return specs


def _solve_spec(args: tuple[PlanSpec, str] | tuple[PlanSpec, str, str | None]) -> dict[str, Any]:
    """Solve one spec and cache it; returns the plan path or the failure.  A third element
    is the path of a plan to use as the MIP start (a warm start: the optimum is the same,
    though which plan within the 1e-6 gap is returned may differ; the key leaves it out,
    since a table's sweep always passes the plan of the next smaller Δ)."""
    spec, cache = args[0], args[1]
    start_path = args[2] if len(args) > 2 else None
    from sdlcs.api import solve

    preset = get_preset(spec.system)
    key = spec.key(preset)
    path = Path(cache) / f"plan-{key}.npz"
    fail = Path(cache) / f"plan-{key}.failed.json"
    if path.exists():
        return {"path": str(path), "cached": True}
    if fail.exists():
        return {**json.loads(fail.read_text()), "cached": True}
    options = dict(spec.options)
    if start_path is not None:
        options["start"] = Plan.load(start_path)
    try:
        plan = solve(preset.system, preset.task.with_delta(spec.delta), method=spec.method, **options)
    except SdlcsError as exc:
        result = getattr(exc, "result", None)
        info = {"error": f"{type(exc).__name__}: {exc}",
                "status": result.termination.value if result is not None else "error",
                "solve_time": getattr(result, "solve_time", None)}
        fail.write_text(json.dumps(jsonable(info)))
        return {**info, "cached": False}
    plan.save(path)
    return {"path": str(path), "cached": False}


def _solve_spec_list(args: tuple[PlanSpec, str]) -> list[dict[str, Any]]:
    """:func:`_solve_spec` as a one-element list (the shape of :func:`_solve_table`)."""
    return [_solve_spec(args)]


def _solve_table(args: tuple[list[PlanSpec], str]) -> list[dict[str, Any]]:
    """The MIQPCC plans of one table as a warm-started Δ sweep: smallest Δ first, each plan
    the MIP start of the next (feasible there, since the margins shrink as Δ grows; the
    compiler polishes it and uses its cost as a cutoff).  Returns outcomes in input order."""
    specs, cache = args
    order = sorted(range(len(specs)), key=lambda i: specs[i].delta)
    out: list[dict[str, Any]] = [{} for _ in specs]
    start: str | None = None
    for i in order:
        out[i] = _solve_spec((specs[i], cache, start))
        start = out[i].get("path", start)
    return out


def _solve_specs(specs: list[PlanSpec], cache: str, jobs: int) -> list[dict[str, Any]]:
    """All plans of one table: the MIQPCC sweep as one task, every baseline as its own."""
    table = [i for i, s in enumerate(specs) if s.method == "miqpcc"]
    # (which specs, the function, its argument); every function returns a list of outcomes
    tasks: list[tuple[list[int], Callable[..., Any], Any]] = [([i], _solve_spec_list, (specs[i], cache))
                                                              for i, s in enumerate(specs) if s.method != "miqpcc"]
    if table:
        tasks.insert(0, (table, _solve_table, ([specs[i] for i in table], cache)))
    if jobs > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            results = [f.result() for f in [ex.submit(fn, a) for _, fn, a in tasks]]
    else:
        results = [fn(a) for _, fn, a in tasks]
    outcomes: list[dict[str, Any]] = [{} for _ in specs]
    for (idx, _, _), res in zip(tasks, results):
        for i, oc in zip(idx, res):
            outcomes[i] = oc
    return outcomes


@dataclass
class _Progress:
    callback: Callable[[str], None] | None
    t0: float = field(default_factory=time.perf_counter)

    def __call__(self, msg: str) -> None:
        line = f"[{time.perf_counter() - self.t0:7.1f} s] {msg}"
        log.info(line)
        if self.callback:
            self.callback(line)


def _eval_cached(plan: Plan, plan_key: str, cache: Path, samples: int, seed: int, replay: str, terminal_only: bool,
                 keep: bool, jobs: int, force: bool) -> tuple[Evaluation, bool]:
    h = hashlib.sha256(json.dumps([plan_key, samples, seed, replay, terminal_only, keep, __version__]).encode())
    path = cache / f"eval-{h.hexdigest()[:20]}.npz"
    if path.exists() and not force:
        return Evaluation.load(path), True
    ev = evaluate(plan, samples, seed=seed, replay=replay, terminal_only=terminal_only, keep_trajectories=keep,
                  jobs=jobs)
    ev.save(path)
    return ev, False


def reproduce(systems: Sequence[str] = PRESETS, samples: int = 1000, seed: int = 0, out: str | Path = "reproduce-out",
              quick: bool = False, jobs: int = 1, force: bool = False, baselines: bool = True,
              progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Rebuild Tables I-III and Figs. 3-8 into ``out`` (see the module docstring).

    Returns
    -------
    dict
        ``rows`` (every table row), ``report`` (path of report.md), ``elapsed`` (s).
    """
    from sdlcs.report.figures import (claims_paragraph, plot_plans, plot_samples, save_figure, table_markdown,
                                      write_tables)

    if quick:
        systems, samples = ("cartpole",), min(samples, 200)
    out = Path(out)
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    if force:
        for f in cache.glob("*"):
            f.unlink()
    say = _Progress(progress)
    all_rows: list[dict[str, Any]] = []
    sections: list[str] = []
    figures: list[str] = []
    for name in systems:
        preset = get_preset(name)
        specs = plan_specs(preset, baselines)
        say(f"{name}: planning {len(specs)} plans")
        outcomes = _solve_specs(specs, str(cache), jobs)
        rows, miq_plans, miq_evals = [], [], []
        for spec, oc in zip(specs, outcomes):
            row: dict[str, Any] = {"system": name, "method": spec.method, "parameter": spec.parameter,
                                   "delta": spec.delta, "paper": spec.paper, **{k: v for k, v in spec.options}}
            if "path" not in oc:
                row.update(status=oc.get("status", "error"), error=oc.get("error"), objective=None,
                           solve_time=oc.get("solve_time"), solver=None)
                say(f"{name}: {spec.method} {spec.parameter}: no plan ({oc.get('error')})")
                rows.append(row)
                continue
            plan = Plan.load(oc["path"])
            row.update(status=plan.status, objective=plan.objective, gap=plan.gap, solve_time=plan.solve_time,
                       build_time=plan.build_time, solver=plan.solver, solver_version=plan.solver_version)
            if plan.info.get("converged") is False:
                row["status"] = "not converged"
            term = spec.method != "miqpcc"
            key = spec.key(preset)
            keep = spec.method == "miqpcc"
            for replay, tag in (("exact", "exact"), ("eps-consistent", "eps")):
                ev, hit = _eval_cached(plan, key, cache, samples, seed, replay, term, keep, jobs, force)
                row.update({tag: ev.rate, f"{tag}_ci_low": ev.ci_low, f"{tag}_ci_high": ev.ci_high,
                            f"{tag}_violations": ev.violations, f"{tag}_lcp_unsolved": ev.lcp_unsolved,
                            f"{tag}_lcp_choices": ev.lcp_choices, f"{tag}_lcp_ambiguous": ev.lcp_ambiguous})
                if spec.method == "miqpcc":
                    miq_evals.append((spec.delta, replay, plan, ev))
            row["samples"] = samples
            row["seed"] = seed
            row["violation_rule"] = "terminal constraints only (paper Sec. V-D)" if term else "all state constraints"
            if spec.method == "miqpcc":
                miq_plans.append(plan)
            rows.append(row)
            say(f"{name}: {spec.method} {spec.parameter}: {row['status']}, exact {row['exact']:.3f}, "
                f"ε-consistent {row['eps']:.3f}")
        all_rows.extend(rows)
        dt = float(preset.choices.get("dt", 0.033))
        fig_dir = out / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        fig_no = {"cartpole": (3, 6), "sliding_box": (4, 7), "dual_manipulators": (5, 8)}.get(name, (0, 0))
        tag = Path(name).stem if name.endswith(".toml") else name
        if miq_plans:
            say(f"{name}: figures")
            p1 = save_figure(plot_plans(miq_plans, dt, f"Fig. {fig_no[0]}: {name}, MIQPCC plans for each Δ"),
                             fig_dir / f"fig{fig_no[0]}_{tag}_plans")
            dmin, dmax = min(p.task.delta for p in miq_plans), max(p.task.delta for p in miq_plans)
            panels = [(f"{rp}, Δ = {d:g}", pl, ev) for d0 in (dmax, dmin) for (d, rp, pl, ev) in miq_evals if d == d0]
            panels = sorted(panels, key=lambda t: (0 if t[0].startswith("exact") else 1, -t[1].task.delta))
            p2 = save_figure(plot_samples(panels, preset.constrained_state, dt,
                                          f"Fig. {fig_no[1]}: {name}, {samples} sampled trajectories (rows: exact, "
                                          "ε-consistent replay)"), fig_dir / f"fig{fig_no[1]}_{tag}_samples")
            figures += [str(p) for p in p1 + p2]
        sections.append(table_markdown(rows, f"{preset.table}: {name} ({samples} samples, seed {seed})"))
        if miq_plans:
            sections.append(f"![Fig. {fig_no[0]}](figures/{p1[0].name})\n\n![Fig. {fig_no[1]}](figures/{p2[0].name})\n")
            sections.append(claims_paragraph(name, rows, miq_plans, preset.constrained_state) + "\n")
    paths = write_tables(all_rows, out)
    elapsed = time.perf_counter() - say.t0
    head = [f"# sdlcs reproduction of Shirai et al., ACC 2023", "",
            f"Generated by `sdlcs reproduce --systems {','.join(systems)} --samples {samples} --seed {seed}"
            f"{' --quick' if quick else ''}` with sdlcs {__version__} in {elapsed:.0f} s.", "",
            "Violation rates count a sample as violating when any untightened state constraint fails at any step "
            "(for the baselines: the terminal constraints, as in the paper). The exact replay solves the LCP with "
            "ε = 0; the ε-consistent replay shifts it by the plan's slack (BENCHMARKS.md). Intervals are exact "
            "Clopper-Pearson at 95 %. The 'paper' column is the paper's own number (1000 samples).", "",
            f"Machine: {machine_info()['cpu']}, {machine_info()['cores']} cores.", ""]
    report = out / "report.md"
    report.write_text("\n".join(head + sections) + "\n", encoding="utf-8")
    (out / "manifest.json").write_text(json.dumps(jsonable({"systems": list(systems), "samples": samples, "seed": seed,
                                                             "quick": quick, "elapsed": elapsed, "figures": figures,
                                                             "tables": {k: str(v) for k, v in paths.items()},
                                                             "machine": machine_info()}), indent=1))
    say(f"done: {report}")
    return {"rows": all_rows, "report": report, "elapsed": elapsed, "figures": figures}
