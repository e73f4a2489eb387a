"""``sdlcs reproduce``: rebuild the paper's Tables I-III and Figs. 3-8 from scratch.

Stages per system: plan (MIQPCC at the table's four Δ as a warm-started sweep, smallest Δ
first; ERM at three β; [14] at Δ_z = 0.5),
evaluate (both replays, ``samples`` rollouts, exact Clopper-Pearson intervals), then
tables, figures and ``report.md``.  Plans and evaluations are cached under ``DIR/cache``,
keyed by a hash of everything they depend on, so a rerun recomputes only what changed;
``force=True`` recomputes everything.

The output folder
-----------------
``DIR/manifest.json`` (``"kind": "sdlcs.reproduce"``) marks the folder as an sdlcs output
folder and lists, in ``files``, every file that sdlcs wrote or reused there (relative
paths).  It is written before any work and updated as files are written, so it is right
even after an interrupted run.  :func:`output_folder` checks the folder before any work:

- a new or empty folder, or an sdlcs output folder: used (a rerun continues it);
- a non-empty folder without that manifest (a user's folder): refused, unless
  ``force=True``; then sdlcs writes its files there and leaves every other file alone;
- a file, or a folder that does not accept files: refused.

``force=True`` recomputes everything: it deletes the files that the manifest lists (and
only those; never a folder, a file outside DIR, or a file sdlcs did not write) before it
starts.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from sdlcs._version import __version__
from sdlcs.io.machine import machine_info
from sdlcs.io.npz import jsonable, npz_paths
from sdlcs.io.outputs import atomic_write_text, check_writable
from sdlcs.errors import OutputError, SdlcsError, TaskError
from sdlcs.evaluation.montecarlo import Evaluation, evaluate
from sdlcs.evaluation.parallel import run_units
from sdlcs.plan import Plan
from sdlcs.model.preset import Preset
from sdlcs.presets import PRESETS, get_preset

__all__ = ["reproduce", "plan_specs", "PlanSpec", "OutputFolder", "output_folder", "MANIFEST_KIND"]

log = logging.getLogger(__name__)


#: The ``kind`` of ``DIR/manifest.json`` that marks an sdlcs reproduce folder.
MANIFEST_KIND = "sdlcs.reproduce"


@dataclass
class OutputFolder:
    """The output folder of :func:`reproduce` and the files sdlcs wrote there.

    Attributes
    ----------
    root : Path
    files : set of str
        Paths relative to ``root`` of the files sdlcs wrote (or reused) there, as recorded
        in ``manifest.json``.
    info : dict
        The rest of the manifest (the run's arguments, the machine), rewritten by
        :meth:`save`.
    """

    root: Path
    files: set[str] = field(default_factory=set)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    def record(self, *paths: str | Path) -> None:
        """Add files (inside :attr:`root`) to the record; others are ignored."""
        root = self.root.resolve()
        for p in paths:
            try:
                rel = Path(p).resolve().relative_to(root)
            except ValueError:
                continue
            self.files.add(rel.as_posix())

    def save(self, complete: bool) -> None:
        """Write ``manifest.json`` (atomically) with the record."""
        self.record(self.manifest)
        atomic_write_text(self.manifest, json.dumps(jsonable({"kind": MANIFEST_KIND, "sdlcs": __version__,
                                                              "complete": complete, **self.info,
                                                              "files": sorted(self.files)}), indent=1) + "\n")

    def remove_recorded(self) -> list[Path]:
        """Delete the recorded files (regular files inside :attr:`root` only); returns them."""
        root = self.root.resolve()
        removed = []
        for rel in sorted(self.files):
            p = self.root / rel
            try:
                if p.is_symlink() or not p.is_file() or rel == "manifest.json":
                    continue
                p.resolve().relative_to(root)
            except (OSError, ValueError):
                continue
            try:
                p.unlink()
                removed.append(p)
            except OSError as exc:
                raise OutputError(f"--force: cannot remove {str(p)!r}: {exc.strerror or exc}") from None
        self.files = {"manifest.json"} & self.files
        return removed


def _read_manifest(path: Path) -> dict[str, Any] | None:
    """The manifest of an sdlcs reproduce folder, or None if ``path`` is not one."""
    try:
        man = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(man, dict) or man.get("kind") != MANIFEST_KIND or not isinstance(man.get("files"), list):
        return None
    return man


def output_folder(out: str | Path, force: bool = False, what: str = "--out") -> OutputFolder:
    """Check the output folder of :func:`reproduce` before any work (see the module docstring).

    Creates the folder if needed and proves that files can be written in it and in its
    ``cache`` and ``figures`` subfolders.

    Raises
    ------
    OutputError
        ``out`` is a file; a non-empty folder that is not an sdlcs output folder (without
        ``force``); a folder that does not accept files.
    """
    root = Path(out)
    if str(out).strip() == "":
        raise OutputError(f"{what}: give a folder name")
    if (root.exists() or root.is_symlink()) and not root.is_dir():
        raise OutputError(f"{what} {str(root)!r} is a file, not a folder; give a folder (new, empty, or written "
                          "by 'sdlcs reproduce')")
    folder = OutputFolder(root)
    if root.is_dir():
        try:
            # empty folders (left by a check like this one) do not make the folder a user's
            entries = [e.name for e in root.iterdir() if not (e.is_dir() and not e.is_symlink() and
                                                              not any(e.iterdir()))]
        except OSError as exc:
            raise OutputError(f"{what} {str(root)!r}: cannot list the folder: {exc.strerror or exc}") from None
        man = _read_manifest(root / "manifest.json")
        if man is not None:
            folder.files = {str(f) for f in man["files"] if isinstance(f, str)}
        elif entries and not force:
            raise OutputError(f"{what} {str(root)!r} is not empty and is not an sdlcs output folder (it has no "
                              "manifest.json written by 'sdlcs reproduce'); choose a new or empty folder, or pass "
                              "--force to write into it (files that sdlcs did not write are kept)")
    for sub in (root, root / "cache", root / "figures"):
        check_writable(sub, f"{what} {str(root)!r}")
    return folder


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
        return {"path": str(path), "cached": True, "files": [str(p) for p in npz_paths(path)]}
    if fail.exists():
        try:
            return {**json.loads(fail.read_text(encoding="utf-8")), "cached": True, "files": [str(fail)]}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            fail.unlink()  # a damaged record of a failure: solve again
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
        atomic_write_text(fail, json.dumps(jsonable(info)))
        return {**info, "cached": False, "files": [str(fail)]}
    plan.save(path)
    return {"path": str(path), "cached": False, "files": [str(p) for p in npz_paths(path)]}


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


def _call(task: tuple[Callable[[Any], Any], Any]) -> Any:
    """``fn(arg)`` of a ``(fn, arg)`` unit (a module-level function, for worker processes)."""
    fn, arg = task
    return fn(arg)


def _solve_specs(specs: list[PlanSpec], cache: str, jobs: int) -> list[dict[str, Any]]:
    """All plans of one table: the MIQPCC sweep as one task, every baseline as its own."""
    table = [i for i, s in enumerate(specs) if s.method == "miqpcc"]
    # (which specs, the function, its argument); every function returns a list of outcomes
    tasks: list[tuple[list[int], Callable[..., Any], Any]] = [([i], _solve_spec_list, (specs[i], cache))
                                                              for i, s in enumerate(specs) if s.method != "miqpcc"]
    if table:
        tasks.insert(0, (table, _solve_table, ([specs[i] for i in table], cache)))
    results = run_units(_call, [(fn, a) for _, fn, a in tasks], jobs=jobs)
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
                 keep: bool, jobs: int, force: bool) -> tuple[Evaluation, bool, tuple[Path, Path]]:
    h = hashlib.sha256(json.dumps([plan_key, samples, seed, replay, terminal_only, keep, __version__]).encode())
    path = cache / f"eval-{h.hexdigest()[:20]}.npz"
    if path.exists() and not force:
        return Evaluation.load(path), True, npz_paths(path)
    ev = evaluate(plan, samples, seed=seed, replay=replay, terminal_only=terminal_only, keep_trajectories=keep,
                  jobs=jobs)
    ev.save(path)
    return ev, False, npz_paths(path)


def reproduce(systems: Sequence[str] = PRESETS, samples: int = 1000, seed: int = 0, out: str | Path = "reproduce-out",
              quick: bool = False, jobs: int = 1, force: bool = False, baselines: bool = True,
              progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Rebuild Tables I-III and Figs. 3-8 into ``out`` (see the module docstring).

    Raises
    ------
    TaskError
        ``samples`` or ``jobs`` below 1, a bad seed (before any work).
    OutputError
        ``out`` cannot or may not be written (:func:`output_folder`; before any work).

    Returns
    -------
    dict
        ``rows`` (every table row), ``report`` (path of report.md), ``elapsed`` (s).
    """
    from sdlcs.model.validate import check_seed
    from sdlcs.report.figures import (claims_paragraph, plot_plans, plot_samples, save_figure, table_markdown,
                                      write_tables)

    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise TaskError(f"samples must be a positive integer, got {samples!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise TaskError(f"jobs must be a positive integer, got {jobs!r}")
    check_seed(seed)
    if quick:
        systems, samples = ("cartpole",), min(samples, 200)
    systems = tuple(systems)
    for name in systems:
        get_preset(name)  # an unknown system fails here, before any work
    folder = output_folder(out, force)
    out = folder.root
    cache = out / "cache"
    if force:
        folder.remove_recorded()
    folder.info = {"systems": list(systems), "samples": samples, "seed": seed, "quick": quick}
    folder.save(complete=False)
    say = _Progress(progress)
    all_rows: list[dict[str, Any]] = []
    sections: list[str] = []
    figures: list[str] = []
    for name in systems:
        preset = get_preset(name)
        specs = plan_specs(preset, baselines)
        say(f"{name}: planning {len(specs)} plans")
        outcomes = _solve_specs(specs, str(cache), jobs)
        folder.record(*(f for oc in outcomes for f in oc.get("files", ())))
        folder.save(complete=False)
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
                ev, hit, written = _eval_cached(plan, key, cache, samples, seed, replay, term, keep, jobs, force)
                folder.record(*written)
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
            folder.record(*p1, *p2)
        sections.append(table_markdown(rows, f"{preset.table}: {name} ({samples} samples, seed {seed})"))
        if miq_plans:
            sections.append(f"![Fig. {fig_no[0]}](figures/{p1[0].name})\n\n![Fig. {fig_no[1]}](figures/{p2[0].name})\n")
            sections.append(claims_paragraph(name, rows, miq_plans, preset.constrained_state) + "\n")
        folder.save(complete=False)
    paths = write_tables(all_rows, out)
    folder.record(*paths.values())
    elapsed = time.perf_counter() - say.t0
    head = [f"# sdlcs reproduction of Shirai et al., ACC 2023", "",
            f"Generated by `sdlcs reproduce --systems {','.join(systems)} --samples {samples} --seed {seed}"
            f"{' --quick' if quick else ''}` with sdlcs {__version__} in {elapsed:.0f} s.", "",
            "Violation rates count a sample as violating when any untightened state constraint fails at any step "
            "(for the baselines: the terminal constraints, as in the paper). The exact replay solves the LCP with "
            "ε = 0; the ε-consistent replay shifts it by the plan's slack (BENCHMARKS.md). Intervals are exact "
            "Clopper-Pearson at 95 %. The 'paper' column is the paper's own number (1000 samples).", "",
            f"Machine: {machine_info()['cpu']}, {machine_info()['cores']} cores.", ""]
    report = atomic_write_text(out / "report.md", "\n".join(head + sections) + "\n")
    folder.record(report)
    folder.info.update(elapsed=elapsed, figures=figures, tables={k: str(v) for k, v in paths.items()},
                       machine=machine_info())
    folder.save(complete=True)
    say(f"done: {report}")
    return {"rows": all_rows, "report": report, "elapsed": elapsed, "figures": figures}
