"""Beyond the paper (issue 8): certified plans, the consistent formulation, risk allocation, closed loop.

Usage::

    python benchmarks/beyond.py [--parts certify,riskalloc,closedloop] [--systems cartpole,...]
                                [--cert-samples 100000] [--tune-samples 10000] [--eval-samples 100000]
                                [--cl-samples cartpole=200,sliding_box=200,dual_manipulators=24]
                                [--jobs 2] [--seed 2023] [--quick] [--force]
                                [--out benchmarks/results/beyond.json] [--docs docs/beyond.md]

Every point is stored in the JSON as soon as it is done (with the machine), and a rerun
skips the points already there (``--force`` recomputes).  ``docs/beyond.md`` is rewritten
from the JSON at the end (``--docs-only`` rewrites it without computing anything).

Seeds: one root ``SeedSequence(seed)``; every (system, Δ, part) gets the child with spawn
key (system index, Δ index, part index), and :func:`sdlcs.control.certify.certify` spawns its own
tuning and certificate children from it, so no two measurements share samples.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import sdlcs
from sdlcs.io.machine import machine_info, write_json
from sdlcs.control.certify import certify
from sdlcs.control.closedloop import closed_loop
from sdlcs.errors import SdlcsError
from sdlcs.evaluation.montecarlo import evaluate
from sdlcs.control.riskalloc import iterative_risk_allocation

SYSTEMS = ("cartpole", "sliding_box", "dual_manipulators")
#: The one-contact compliant-ground file of issue 17 (part "modeaware" only).
SOFT = "examples/soft_landing.toml"
MA_SYSTEMS = SYSTEMS + (SOFT,)
PART_SEED = {"open": 0, "consistent": 1, "certified": 2, "certified-noswitch": 3, "riskalloc": 4,
             "riskalloc-consistent": 5, "closedloop-miqpcc": 6, "closedloop-consistent": 7, "certified-switch": 8,
             "ma-open": 9, "ma-miqpcc": 10, "ma-consistent": 11, "certified-rows": 12, "certified-margin": 13,
             "ma-joint": 14,
             # 9 again: the closed-loop MPC's episodes were drawn from it before the mode-aware parts took it (the
             # stored results stay reproducible; the two parts are separate experiments)
             "closedloop-mpc": 9}

#: The closed-loop controllers of item 4 (through the harness of sdlcs.control.closedloop): the
#: shrinking-horizon re-planner of the earlier study and the receding MPC, both on eq. (14).
CL_CONTROLLERS = (("closedloop-miqpcc", "shrinking"), ("closedloop-mpc", "mpc"))


def seed_of(root: int, system: str, di: int, part: str) -> np.random.SeedSequence:
    return np.random.SeedSequence(root, spawn_key=(MA_SYSTEMS.index(system), di, PART_SEED[part]))


def short(name: str) -> str:
    """The name in result keys: a preset's name, or a file's stem."""
    return Path(name).stem if name.endswith(".toml") else name


def load_problem(name: str, delta: float | None = None) -> tuple[Any, Any, tuple[float, ...]]:
    """(system, task at Δ, table Δ) of a preset or of a system file (its own Δ is its table)."""
    if name.endswith(".toml"):
        from sdlcs.io.files import load_preset

        p = load_preset(Path(__file__).resolve().parents[1] / name)
    else:
        p = sdlcs.get_preset(name)
    deltas = tuple(p.table_deltas) if p.table_deltas else (p.task.delta,)
    return p.system, p.task if delta is None else p.task.with_delta(delta), deltas


def _ev(plan: Any, n: int, ss: np.random.SeedSequence, jobs: int) -> dict[str, Any]:
    out = {}
    for replay in ("exact", "eps-consistent"):
        e = evaluate(plan, n, seed=ss, replay=replay, jobs=jobs)
        out[replay] = {"rate": e.rate, "violations": e.violations, "ci_low": e.ci_low, "ci_high": e.ci_high,
                       "samples": e.samples}
    out["seed"] = {"entropy": int(ss.entropy), "spawn_key": list(ss.spawn_key)}
    return out


def _plan_row(plan: Any) -> dict[str, Any]:
    return {"method": plan.method, "objective": float(plan.objective), "status": plan.status,
            "solve_time": float(plan.solve_time), "gap": float(plan.gap)}


# ---------------------------------------------------------------------------- parts
def part_certify(name: str, di: int, delta: float, a: argparse.Namespace) -> dict[str, Any]:
    p = sdlcs.get_preset(name)
    task = p.task.with_delta(delta)
    res: dict[str, Any] = {}
    t0 = time.perf_counter()
    paper = sdlcs.solve(p.system, task)
    res["open"] = {**_plan_row(paper), **_ev(paper, a.eval_samples, seed_of(a.seed, name, di, "open"), a.jobs)}
    try:
        cons = sdlcs.solve(p.system, task, method="miqpcc-consistent")
        res["consistent"] = {**_plan_row(cons), **_ev(cons, a.eval_samples, seed_of(a.seed, name, di, "consistent"),
                                                      a.jobs)}
    except SdlcsError as exc:
        res["consistent"] = {"error": f"{type(exc).__name__}: {exc}"}
    for key, kw in (("certified", {}), ("certified-noswitch", {"switch": False}),
                    ("certified-switch", {"switch": True})):
        try:
            cp = certify(p.system, task, samples=a.cert_samples, tune_samples=a.tune_samples,
                         seed=seed_of(a.seed, name, di, key), max_iter=a.max_iter, jobs=a.jobs,
                         initial=paper, progress=lambda line: print(line, file=sys.stderr, flush=True), **kw)
            res[key] = {**_plan_row(cp.plan), "certificate": cp.certificate.to_dict()}
        except SdlcsError as exc:
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
    res["elapsed"] = time.perf_counter() - t0
    return res


def part_riskalloc(name: str, di: int, delta: float, a: argparse.Namespace) -> dict[str, Any]:
    p = sdlcs.get_preset(name)
    task = p.task.with_delta(delta)
    res: dict[str, Any] = {}
    t0 = time.perf_counter()
    paper = sdlcs.solve(p.system, task)
    res["uniform"] = _plan_row(paper)
    bases = [("riskalloc", "miqpcc")]
    if "consistent" in a.ra_bases:
        bases.append(("riskalloc-consistent", "miqpcc-consistent"))
    for key, method in bases:
        try:
            ra_res = iterative_risk_allocation(p.system, task, method=method, max_iter=a.ra_iter)
            plan, ra = ra_res.plan, ra_res.to_dict()
            uni = paper.objective if method == "miqpcc" else None
            if uni is None:
                uni = sdlcs.solve(p.system, task, method=method).objective
            res[key] = {**_plan_row(plan), "paper_uniform_objective": float(uni),
                        "normalized_uniform_objective": float(ra["uniform_objective"]),
                        "reduction": 1.0 - plan.objective / uni, "iterations": ra["iterations"],
                        "allocation": {k: v for k, v in ra["allocation"].items() if k != "state"},
                        "history": ra["history"],
                        **_ev(plan, a.eval_samples, seed_of(a.seed, name, di, key), a.jobs)}
        except Exception as exc:  # noqa: BLE001 - a failed point is recorded, the benchmark goes on
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
    res["elapsed"] = time.perf_counter() - t0
    return res


def part_closedloop(name: str, di: int, delta: float, a: argparse.Namespace) -> dict[str, Any]:
    p = sdlcs.get_preset(name)
    task = p.task.with_delta(delta)
    res: dict[str, Any] = {}
    n = a.cl_samples.get(name, 100)
    for key, ctrl in CL_CONTROLLERS:
        t0 = time.perf_counter()
        try:
            # eq. (14) as it is in every window: the relaxed contact (the shrinking controller's default
            # plans exact contact at the mean instead; docs/mpc.md compares the two), every row kept
            # (the controller's default leaves out the rows its inputs cannot move)
            r = closed_loop(p.system, task, controller=ctrl, samples=n, seed=seed_of(a.seed, name, di, key),
                            jobs=a.jobs, deadline=a.deadline, keep=False, contact="relaxed", keep_decided=True)
        except SdlcsError as exc:
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        res[key] = {**r.summary(), "timing": r.timing(),
                    "per_inequality_top": sorted(((float(v), nm) for v, nm in zip(r.per_inequality, r.inequality_names)
                                                  if v > 0), reverse=True)[:4],
                    "elapsed": time.perf_counter() - t0}
    return res


#: The Δ of the issue's spread table, per system.
SPREAD_DELTA = {"cartpole": 0.1, "sliding_box": 0.1, "dual_manipulators": 0.3, SOFT: 0.1}


def _terminal_spread(plan: Any, evs: list[Any]) -> list[dict[str, Any]]:
    from sdlcs.evaluation.spread import spread_report

    return spread_report(plan, evs).terminal_rows()


def _ev_full(plan: Any, n: int, ss: np.random.SeedSequence, jobs: int) -> tuple[dict[str, Any], list[Any]]:
    out, evs = {}, []
    for replay in ("exact", "eps-consistent"):
        e = evaluate(plan, n, seed=ss, replay=replay, jobs=jobs)
        evs.append(e)
        out[replay] = {"rate": e.rate, "violations": e.violations, "ci_low": e.ci_low, "ci_high": e.ci_high,
                       "samples": e.samples}
    out["seed"] = {"entropy": int(ss.entropy), "spawn_key": list(ss.spawn_key)}
    return out, evs


MA_SUBS = ("open", "ma-miqpcc", "ma-consistent", "ma-joint", "floor", "certified-rows", "certified-margin")

#: The mode-aware fixed points of part "modeaware": (sub-result, method, options of ``solve_mode_aware``).
#: "ma-joint" is round 2 of issue 17: the joint risk allocation with the exact replay's one-sided closure
#: (docs/modeaware.md, MA-7 to MA-9), the configuration that gives the dual manipulators mode-aware plans.
MA_FIXED_POINTS = (("ma-miqpcc", "miqpcc", {}), ("ma-consistent", "miqpcc-consistent", {}),
                   ("ma-joint", "miqpcc", {"allocation": "joint", "closure": "exact"}))


def part_modeaware(name: str, di: int, delta: float, a: argparse.Namespace,
                   prev: dict[str, Any] | None = None) -> dict[str, Any]:
    """Issue 17: the spread, mode-aware plans (miqpcc, consistent, and miqpcc with the joint allocation and the
    exact closure), their time, the exact-contact floor,
    and certification with rule "rows" beside rule "margin".  With ``prev`` only the sub-results named by
    ``--redo`` are recomputed (the paper's plan is solved again in any case: it is every timing's reference).

    Times are wall-clock seconds of the calls: the default solve (``sdlcs.solve``) and the fixed point
    started from that same plan (``solve_mode_aware(initial=paper)``), so a mode-aware time includes the
    default solve it starts from and every compile and own-mode check.
    """
    from sdlcs.control.modeaware import solve_mode_aware

    redo = set(MA_SUBS) if prev is None else set(a.redo.split(",")) | {"open"}
    res: dict[str, Any] = {} if prev is None else {k: v for k, v in prev.items() if k not in redo}
    system, task, _ = load_problem(name, delta)
    t0 = time.perf_counter()
    w = time.perf_counter()
    paper = sdlcs.solve(system, task)
    open_wall = time.perf_counter() - w
    res["open_wall"] = open_wall
    if "open" in redo:
        ev, evs = _ev_full(paper, a.eval_samples, seed_of(a.seed, name, di, "ma-open"), a.jobs)
        res["open"] = {**_plan_row(paper), "build_time": float(paper.build_time), "nodes": int(paper.nodes), **ev,
                       "spread": _terminal_spread(paper, evs)}
    res["open"]["wall"] = open_wall
    for key, method, opts in MA_FIXED_POINTS:
        if key not in redo:
            continue
        w = time.perf_counter()
        try:
            r = solve_mode_aware(system, task, method=method, initial=paper, **opts)
        except SdlcsError as exc:
            res[key] = {"error": f"{type(exc).__name__}: {exc}", "wall": open_wall + time.perf_counter() - w}
            continue
        wall = open_wall + time.perf_counter() - w
        ev, evs = _ev_full(r.plan, a.eval_samples, seed_of(a.seed, name, di, key), a.jobs)
        its = r.iterations
        res[key] = {**_plan_row(r.plan), "wall": wall, "time": wall, "open_wall": open_wall, "mode_aware": r.to_dict(),
                    "nodes": int(sum(it.nodes for it in its)), **ev, "spread": _terminal_spread(r.plan, evs)}
    # the exact-contact floor: the cheapest plan whose noise-free exact-contact trajectory meets the bounds
    try:
        if "floor" not in redo:
            raise KeyError("floor")
        from dataclasses import replace as _replace

        det = sdlcs.solve(system, _replace(task, eps=a.floor_eps), method="deterministic",
                          time_limit=a.floor_time)
        res["floor"] = {**_plan_row(det), "eps": a.floor_eps}
    except SdlcsError as exc:
        res["floor"] = {"error": f"{type(exc).__name__}: {exc}", "eps": a.floor_eps}
    except KeyError:
        pass
    rules = ("rows",) if name != SOFT else ("rows", "margin")
    for rule in rules:
        key = f"certified-{rule}"
        if key not in redo:
            continue
        try:
            cp = certify(system, task, samples=a.cert_samples, tune_samples=a.tune_samples,
                         seed=seed_of(a.seed, name, di, key), max_iter=a.max_iter, jobs=a.jobs, rule=rule,
                         initial=paper, progress=lambda line: print(line, file=sys.stderr, flush=True))
            res[key] = {**_plan_row(cp.plan), "certificate": cp.certificate.to_dict()}
        except SdlcsError as exc:
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
    res["elapsed"] = time.perf_counter() - t0
    return res


PARTS = {"certify": part_certify, "riskalloc": part_riskalloc, "closedloop": part_closedloop,
         "modeaware": part_modeaware}


# ---------------------------------------------------------------------------- docs
def _f(v: Any, fmt: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—"
    return format(v, fmt)


def _n(v: Any) -> str:
    """A sample count with thousands separators ("?" when unknown)."""
    return f"{v:,}" if isinstance(v, int) else "?"


def _pct(v: Any) -> str:
    return "—" if v is None else f"{100 * v:+.1f} %"


def tables(data: dict[str, Any]) -> str:
    res = data.get("results", {})
    cfg = data.get("config", {})
    out: list[str] = []
    # ---- certification
    out += ["### Certified plans (items 1 and 2)", "",
            f"Exact-LCP replay. Open-loop rates on {_n(cfg.get('eval_samples'))} samples; certificates on "
            f"{_n(cfg.get('cert_samples'))} fresh samples (one-sided 95 % Clopper-Pearson bound), tuned on "
            f"{_n(cfg.get('tune_samples'))}. *s* is the margin scale (1 = the paper's margins, < 1 looser, "
            "> 1 tighter); \"→ cons.\" = switched to `miqpcc-consistent`. Premium = certified cost / paper cost − 1.",
            "",
            "| system | Δ | paper cost | paper exact viol. | consistent cost | consistent exact viol. | certified cost "
            "| premium | family, s | solves | certified exact viol. [bound] | ≤ Δ | paper family only: cost, s, bound "
            "| consistent family only: cost, s, bound |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def fam(x: dict[str, Any]) -> str:
        c = x.get("certificate")
        if not c:
            return x.get("error", "—")[:40]
        return (f"{_f(x.get('objective'), '.6g')}, s = {_f(c['tightening'].get('margin_scale'), '.3g')}, "
                f"{_f(c.get('bound'))}{'' if c.get('certified') else ' (not certified)'}")

    for name in SYSTEMS:
        for key in sorted((k for k in res if k.startswith(f"certify/{name}/")), key=lambda k: -float(k.split("/")[2])):
            r = res[key]
            d = float(key.split("/")[2])
            op, co, ce = r.get("open", {}), r.get("consistent", {}), r.get("certified", {})
            c = ce.get("certificate", {})
            meth = (("consistent" if c["method"] == "miqpcc-consistent" else "paper")
                    + f", s = {_f(c['tightening'].get('margin_scale'), '.3g')}") if c else "—"
            sw = r.get("certified-switch", {})
            if "certificate" in sw and sw["certificate"]["method"] != "miqpcc-consistent":
                sw_txt = "(no switch needed: " + fam(sw) + ")"
            else:
                sw_txt = fam(sw) if sw else "—"
            out.append(f"| {name} | {d:g} | {_f(op.get('objective'), '.6g')} | {_f(op.get('exact', {}).get('rate'))} "
                       f"| {_f(co.get('objective'), '.6g')} | {_f(co.get('exact', {}).get('rate'))} "
                       f"| {_f(ce.get('objective'), '.6g')} | {_pct(c.get('cost_premium'))} | {meth} "
                       f"| {c.get('iterations', '—')} | {_f(c.get('rate'))} [{_f(c.get('bound'))}] "
                       f"| {'yes' if c.get('certified') else 'NO'} | {fam(r.get('certified-noswitch', {}))} "
                       f"| {sw_txt} |")
    # ---- risk allocation
    out += ["", "### Risk allocation against the uniform split (item 3)", "",
            "Cost at equal Δ. *Paper uniform* is the paper's Boole split (its shares add up to 1.025–1.05 Δ); "
            "IRA starts from the same split scaled to exactly Δ and keeps Σ risks = Δ. Violation: Monte Carlo on "
            f"{_n(cfg.get('eval_samples'))} samples, exact and ε-consistent replays.", "",
            "| system | Δ | base | uniform cost | IRA cost | reduction | IRA solves | comp. risk Σθ | "
            "exact viol. | ε-consistent viol. | uniform exact viol. |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in SYSTEMS:
        for key in sorted((k for k in res if k.startswith(f"riskalloc/{name}/")), key=lambda k: -float(k.split("/")[2])):
            r = res[key]
            d = float(key.split("/")[2])
            cert = res.get(f"certify/{name}/{d:g}", {})
            for sub, base in (("riskalloc", "paper"), ("riskalloc-consistent", "consistent")):
                if sub not in r:
                    continue
                x = r[sub]
                if "error" in x:
                    out.append(f"| {name} | {d:g} | {base} | — | — | — | — | — | {x['error'][:50]} | — | — |")
                    continue
                un = cert.get("open" if base == "paper" else "consistent", {}).get("exact", {}).get("rate")
                out.append(f"| {name} | {d:g} | {base} | {_f(x['paper_uniform_objective'], '.6g')} "
                           f"| {_f(x['objective'], '.6g')} | {100 * x['reduction']:.2f} % | {x['iterations']} "
                           f"| {_f(x['allocation'].get('comp_total'))} | {_f(x['exact']['rate'])} "
                           f"| {_f(x['eps-consistent']['rate'])} | {_f(un)} |")
    # ---- closed loop
    out += ["", "### Closed loop against open loop (item 4)", "",
            "Re-planning against the exact LCP with noise through the closed-loop harness "
            "(`sdlcs.control.closedloop`), budget rule \"allocated\", no certification tightening, eq. (14) "
            "re-planned: *shrinking* (the window t..N) and *mpc* (receding, H = N, the terminal set held past N; "
            "docs/mpc.md). Violation with its exact 95 % CI; cost = realized Σ u'Ru (mean ± std). Step latency "
            "(everything the controller does per step, t ≥ 0): median / p99 / max; slack = steps that needed the "
            "elastic problem; unverified = steps that returned the previous plan's input.", "",
            "| system | Δ | controller | samples | closed-loop viol. [95 % CI] | open-loop exact viol. | "
            "closed-loop cost | open-loop cost | latency median / p99 / max | slack steps | unverified | deadline misses |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in SYSTEMS:
        for key in sorted((k for k in res if k.startswith(f"closedloop/{name}/")), key=lambda k: -float(k.split("/")[2])):
            r = res[key]
            d = float(key.split("/")[2])
            cert = res.get(f"certify/{name}/{d:g}", {})
            for sub, base in CL_CONTROLLERS:
                x = r.get(sub)
                if x is None or ("controller" not in x and "error" not in x):
                    continue
                if "error" in x:
                    out.append(f"| {name} | {d:g} | {base} | — | {x['error'][:60]} |  |  |  |  |  |  |  |")
                    continue
                ol = cert.get("open", {}).get("exact", {}).get("rate")
                out.append(f"| {name} | {d:g} | {base} | {x['samples']} | {_f(x['rate'])} "
                           f"[{_f(x['ci_low'])}, {_f(x['ci_high'])}] | {_f(ol)} "
                           f"| {_f(x['cost_mean'], '.6g')} ± {_f(x['cost_std'], '.3g')} "
                           f"| {_f(x['open_loop_objective'], '.6g')} "
                           f"| {1e3 * x['latency_p50']:.2f} ms / {1e3 * x['latency_p99']:.1f} ms / "
                           f"{1e3 * x['latency_max']:.0f} ms | {x['slack_steps']} | {x['unverified_steps']} "
                           f"| {x['deadline_misses']} |")
    return "\n".join(out) + "\n"


def acceptance(data: dict[str, Any]) -> str:
    res = data.get("results", {})
    lines = ["### Acceptance, checked from the results", ""]
    # 1. certified ≤ Δ on all presets, all Δ
    bad, n = [], 0
    prem = []
    for k, r in res.items():
        if not k.startswith("certify/"):
            continue
        c = r.get("certified", {}).get("certificate")
        n += 1
        if not c or not c["certified"] or c["rate"] > c["delta"]:
            bad.append(k)
        else:
            prem.append((k.split("/")[1], c["delta"], c["cost_premium"]))
    lines.append(f"- Certified plan's exact-replay violation ≤ Δ on fresh samples: **{'holds' if not bad and n else 'FAILS'}** "
                 f"({n - len(bad)}/{n} points{'; failing: ' + ', '.join(bad) if bad else ''}).")
    if prem:
        lines.append("- Cost premium of certification over the paper's plan: " +
                     "; ".join(f"{s} Δ={d:g}: {100 * p:+.1f} %" for s, d, p in prem) + ".")
    # 3. risk allocation lowers cost on >= 2 presets
    lower = {}
    for k, r in res.items():
        if k.startswith("riskalloc/") and "riskalloc" in r and "reduction" in r["riskalloc"]:
            lower.setdefault(k.split("/")[1], []).append(r["riskalloc"]["reduction"])
    ok = [s for s, v in lower.items() if v and min(v) > 0]
    lines.append(f"- Risk allocation lowers the cost at equal Δ at every Δ on {len(ok)} preset(s) ({', '.join(ok)}): "
                 f"**{'holds' if len(ok) >= 2 else 'FAILS'}**; reductions " +
                 "; ".join(f"{s}: {100 * min(v):.2f}–{100 * max(v):.2f} %" for s, v in lower.items()) + ".")
    # 4. closed loop cartpole Δ = 0.1 without tightening
    cl = res.get("closedloop/cartpole/0.1", {}).get("closedloop-miqpcc")
    if cl and "controller" in cl:
        verdict = "holds" if cl["ci_high"] <= 0.1 else ("not shown (the exact bound exceeds Δ)" if cl["ci_low"] <= 0.1
                                                        else "FAILS")
        lines.append(f"- Closed loop keeps the cartpole's exact violation under Δ = 0.1 with the paper's formulation and "
                     f"no certification tightening (shrinking controller; the exact 95 % upper bound ≤ Δ): "
                     f"**{verdict}** ({cl['violations']}/{cl['samples']} = {cl['rate']:.3g}, "
                     f"95 % CI [{cl['ci_low']:.3g}, {cl['ci_high']:.3g}]).")
    return "\n".join(lines) + "\n"


def write_docs(data: dict[str, Any], path: Path, figures: list[str]) -> None:
    template = TEMPLATE
    # the machine of the issue 8 parts is the one their configuration records (older runs: the page's)
    m = data.get("config", {}).get("machine") or data.get("machine", {})
    machine = f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, Python {m.get('python', '?')}, sdlcs {m.get('sdlcs', '?')}"
    figs = "\n".join(f"![{Path(f).stem}]({Path(f).name})" for f in figures)
    text = (template.replace("{{TABLES}}", tables(data) + "\n" + ma_tables(data))
            .replace("{{ACCEPTANCE}}", acceptance(data) + "\n" + ma_acceptance(data))
            .replace("{{MACHINE}}", machine).replace("{{CONFIG}}", json.dumps({k: v for k, v in data.get("config", {}).items() if k != "machine"}))
            .replace("{{CONFIG_MA}}", _ma_config(data))
            .replace("{{FIGURES}}", figs).replace("{{FINDINGS}}", findings(data)))
    path.write_text(text, encoding="utf-8")


def _ma_config(data: dict[str, Any]) -> str:
    """The issue 17 run's configuration, with its machine and load."""
    cfg = dict(data.get("config_modeaware", {}))
    m = cfg.pop("machine", {}) or {}
    ls, le = cfg.pop("load_start", None), cfg.pop("load_end", None)
    load = f"load {_f(ls, '.1f')} at the start, {_f(le, '.1f')} at the end"
    where = f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores" if m else "machine not recorded"
    return f"`{json.dumps(cfg)}` on {where}, {load} (1-minute averages; timings are ratios within this run)"


def pareto(data: dict[str, Any], outdir: Path) -> list[str]:
    from sdlcs.report.figures import plot_pareto, save_figure

    res = data.get("results", {})
    files = []
    for name in SYSTEMS:
        rows = []
        for k, r in res.items():
            parts = k.split("/")
            if parts[1] != name:
                continue
            d = float(parts[2])
            if parts[0] == "certify":
                for sub, label in (("open", "miqpcc (paper)"), ("consistent", "consistent")):
                    x = r.get(sub, {})
                    if "exact" in x:
                        rows.append({"method": label, "delta": d, "violation": x["exact"]["rate"], "objective": x["objective"]})
                c = r.get("certified", {}).get("certificate")
                if c:
                    rows.append({"method": "certified", "delta": d, "violation": c["rate"], "objective": c["objective"]})
            elif parts[0] == "riskalloc":
                for sub, label in (("riskalloc", "re-allocated"), ("riskalloc-consistent", "re-allocated consistent")):
                    x = r.get(sub, {})
                    if "exact" in x:
                        rows.append({"method": label, "delta": d, "violation": x["exact"]["rate"], "objective": x["objective"]})
            elif parts[0] == "closedloop":
                for sub, label in (("closedloop-miqpcc", "closed loop"), ("closedloop-mpc", "closed loop MPC")):
                    x = r.get(sub, {})
                    if "controller" in x:
                        rows.append({"method": label, "delta": d, "violation": x["rate"], "objective": x["cost_mean"]})
        if rows:
            rows.sort(key=lambda r: 0 if r["method"].startswith("miqpcc") else 1)
            for r in rows:
                if r["method"] == "miqpcc (paper)":
                    r["method"] = "miqpcc"
            out = save_figure(plot_pareto(rows, title=f"{name}: cost against exact-replay violation"),
                              outdir / f"beyond-pareto-{name}.png")
            files.append(str(out[0]))
    return files


TEMPLATE = """# Beyond the paper: plans that keep their promise under exact contact

This page is generated by `python benchmarks/beyond.py` from `benchmarks/results/beyond.json`
(the numbers; `--docs-only` rewrites the page without computing). It covers issue 8: certified
plans, a formulation without phantom forces, risk allocation and closed-loop re-planning; and
issue 17: mode-aware covariance propagation ([modeaware.md](modeaware.md)), its fixed point
with the binaries, and per-row tightening in certification.
Everything is measured under the **exact** LCP replay (ε = 0, `sdlcs.evaluation.montecarlo`, replay
`"exact"`), the one a physical simulator with exact contact gives, unless a column says
ε-consistent.

## The rules

### 1. Certification (`sdlcs.control.certify.certify`, `sdlcs solve ... --certify`)

1. Candidate 0 is the plan of the requested method at Δ. Every candidate is evaluated by the
   exact replay on `tune_samples` (10,000) rollouts drawn from one *tuning* seed (the same for
   every candidate: common random numbers). It **passes** when the one-sided exact
   (Clopper-Pearson) upper bound of its violation rate at 95 % is at most Δ.
2. **Two families.** The paper's `miqpcc` and `miqpcc-consistent` (below). The default
   (`switch="portfolio"`) searches the paper's family first with at most half of the
   `--max-iter` = 12 solves, then the consistent family, then the paper's again with what is
   left, and keeps the cheapest candidate that passed tuning. (`switch=True` moves to the
   consistent family after a failed candidate 0 and stays there; `switch=False` never
   switches; the two "family only" columns below are these two searches.)
3. **Tighten / loosen within a family, bisected on the measured rate.** The knob is a scale
   *s* of every state margin of eq. (14e): `b_l − α_l κ_l` becomes `b_l − s α_l κ_l` (handed
   to the compiler as one chance constraint per (row, step) with bound
   `b_l − (s − 1) α_l κ_l`). *s* grows ×1.5 until a candidate passes (a candidate without a
   plan, the window closed, ends the growth); then the weakest setting *s* = 0 is tried and
   *s* is bisected between the nearest failing and passing values (stop at 5 %). So an
   over-conservative plan (the sliding box) is also made *cheaper*: *s* < 1 means looser
   margins than the paper's. (`rule="delta"` bisects the compiler's Δ instead; it cannot help
   the cartpole, whose exact violation is 1 at every Δ, see `tests/test_certify.py`.)
   **Per-row** (`rule="rows"`, the default since issue 17; the tables' "certified" columns of
   the first table are the earlier rule "margin"): the knob scales only the rows whose
   measured violation in the family's first candidate exceeds their own risk share
   (`per_inequality_l > Δ r_l`); when that candidate passes, every row (so an
   over-conservative plan is still loosened). The rows are fixed per family, so the knob
   stays monotone. `propagation="mode-aware"` (`--propagation mode-aware`) solves every
   candidate as the fixed point of mode-aware margins ([modeaware.md](modeaware.md)).
4. **Certificate on fresh samples.** `SeedSequence(seed).spawn(2)` gives the tuning seed and
   the certificate root; the certificate uses 100,000 rollouts of a child of the root that no
   tuning evaluation used. If it fails, the candidate counts as failing, the search resumes,
   and the next child is used (at most 3 attempts, all recorded).
5. The plan's `info["certificate"]` records samples, seed (entropy and spawn key), violations,
   rate, bound, confidence, the tightening (rule, *s*, Δ_c, whether the formulation was
   switched), iterations, attempts, the whole history, and the cost premium. The plan's task
   is the original one, so `sdlcs evaluate` checks the untightened bounds.

### 2. A formulation without phantom forces (`method="miqpcc-consistent"`)

For a contact whose row of F is isolated (F_ij = 0 for j ≠ i, F_ii > 0: both cartpole walls,
both arm contacts of the dual manipulators) the exact force at the plan's state is
`max(0, λ̄ − ȳ/F_ii)`, so `−ȳ/F_ii ≤ λ_exact − λ̄ ≤ 0`. The compiler wraps `compile_miqpcc` and
adds rows to its MIQP:

- **consistency**: in contact, `ȳ ≤ ζψ + s_{k,i}` (big-M, inactive without contact), with a
  slack variable `0 ≤ s_{k,i} ≤ (ε − 2ζψ) z_{k,i}` for isolated contacts and 0 for the others
  (the friction rows, whose ψ = 0 here: exact complementarity at the mean);
- **propagated tightening**: every state row gets
  `Σ_{j<k} Σ_i max(0, −a'A^{k−1−j}C_{:,i}) (ζψ_{j,i} z_{j,i} + s_{j,i}) / F_ii`, the signed
  worst case of the force deficit pushed through the dynamics. It is linear in (z, s), so
  the solver trades phantom force against the margin it costs.

Validity: the one-step bound is exact (tested step by step); the propagation treats later
forces as planned (as the paper's eq. 13 does), i.e. it ignores the contact's stiffness
feedback on state errors, which is what the certificate measures. For the dual, the arm
forces also enter the friction rows; the friction LCP turns the applied force f into a net
force deadzone(f), which is 1-Lipschitz and monotone, so the bound through C_{:,i} stays
valid. Contacts with coupled F rows (the box) get the consistency rows only. The verification
of eq. (14) (`sdlcs.verify`) still holds for these plans. With `propagation="mode-aware"` the
deficit is pushed through the modes' own transitions and effective columns instead of
A^{k−1−j}C (eq. MA-6 of [modeaware.md](modeaware.md)), so the contact's stiffness feedback on
later steps is no longer ignored.

### 3. Risk allocation (`sdlcs.control.riskalloc.iterative_risk_allocation`)

Iterative risk allocation (Ono & Williams 2008) over every (inequality, step) and the
complementarity budget, carried by a Task with one chance constraint per (row, step) and its
own share, and `comp_share`. Start: the paper's split scaled so that the individual risks add
up to **exactly Δ** (the paper's own add up to 1.025–1.05 Δ, so IRA starts slightly *more*
conservative than the paper's uniform plan it is compared with). Each iteration: a state
row is active if its tightened row is tight; inactive rows keep `mix = 0.5` of their risk and
move the rest of what they do not use (`r̂ = Φ(−slack/κ)`) to the active rows, equally. The
complementarity group gives up what the plan's gaps do not need; when it is binding (the
cartpole rides its gaps at ε − ζψ) θ is shrunk ×0.7, 0.5, 0.3, 0.1, 0.01, the freed risk goes
to the active state rows, and each trial is judged by the QP with the plan's modes fixed
(HiGHS); the cheapest improvement is taken. Every re-solve is warm started from the previous
point, which stays feasible, so the cost never rises. Σ risks = Δ throughout (Boole).

### 4. Closed loop (`sdlcs.control.closedloop.closed_loop`, `sdlcs closed-loop`)

Every episode runs the deadline controller `sdlcs.MPC` (docs/mpc.md) against the exact LCP
through the closed-loop harness: at every step t the MIQPCC of the window is re-planned from
the measured state with Σ_0 = 0 — *shrinking*: the remaining N − t steps; *mpc*: a receding
window of N steps whose part past the task's horizon holds the terminal set. Both re-plan
eq. (14) as it is, with the task's ε-relaxed chance complementarity (`contact="relaxed"`)
and every row of the window (`keep_decided=True`); the controller's defaults plan exact
contact at the mean instead (shrinking) and leave out the rows its inputs cannot move (both
modes), which docs/mpc.md measures against this. **Remaining budget** (rule "allocated", the default): every remaining inequality and complementarity
pair keeps the risk the open-loop split gave it (rule "full" re-spends Δ). **Re-plan**:
condensed fixed-mode QPs on DAQP with the shifted modes, their neighbours, the modes of a
background MIQP (SCIP, between steps) adopted a step later, and the elastic problem when the
tightened window is infeasible (L1 slacks on the state rows); every re-plan is re-verified,
and a step that finds nothing in time returns the previous plan's next input (counted as
unverified). The deadline is 33 ms (the presets' dt). Parameters are drawn once per
trajectory and the noise follows `RolloutModel.draw` (same blocks and seed layout as
`sdlcs.evaluation.montecarlo`). Violation has an exact binomial CI.

{{ACCEPTANCE}}

## Results

{{TABLES}}

### Pareto view

Cost against exact-replay violation (left) and violation against Δ (right), per preset, for
the paper's open-loop plan (black, the reference), the consistent plan, the certified plan, the
re-allocated plans and the closed loop (cost = mean realized cost). `sdlcs sweep SYSTEM
--methods miqpcc,certified,riskalloc,closed-loop --plot pareto.png` draws the same view for any
Δ grid (the sweep variants are the table `sdlcs.control.sweep.VARIANTS`).

{{FIGURES}}

{{FINDINGS}}

## Reproduce

```
python benchmarks/beyond.py --parts certify                 # items 1, 2 (all presets, all Δ)
python benchmarks/beyond.py --parts riskalloc               # item 3
python benchmarks/beyond.py --parts closedloop              # item 4
python benchmarks/beyond.py --parts modeaware               # issue 17 (presets and examples/soft_landing.toml)
python benchmarks/beyond.py --docs-only                     # rewrite this page from the JSON
sdlcs solve cartpole --delta 0.1 --certify --samples 100000 --confidence 0.95 --max-iter 12
sdlcs closed-loop cartpole --delta 0.1 --controller shrinking,mpc --contact relaxed --episodes 200 --deadline 0.033 --jobs 2
sdlcs solve cartpole --delta 0.1 --method miqpcc-consistent --propagation mode-aware --out ma.npz
sdlcs evaluate ma.npz --samples 100000 --spread --spread-plot spread.png
```

Machine: {{MACHINE}}. Configuration: `{{CONFIG}}`. Issue 17 (part modeaware): {{CONFIG_MA}}.
"""


def _rng(vals: list[float], fmt: str = ".3g", pct: bool = False) -> str:
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    if not vals:
        return "—"
    f = (lambda v: f"{100 * v:+.1f} %") if pct else (lambda v: format(v, fmt))
    lo, hi = min(vals), max(vals)
    return f(lo) if lo == hi else f"{f(lo)} to {f(hi)}"


def findings(data: dict[str, Any]) -> str:
    """The findings, with every number taken from the results."""
    res = data.get("results", {})
    out = ["## Findings", ""]
    for name in SYSTEMS:
        ck = sorted((k for k in res if k.startswith(f"certify/{name}/")), key=lambda k: -float(k.split("/")[2]))
        if not ck:
            continue
        ds = [float(k.split("/")[2]) for k in ck]
        paper = [res[k].get("open", {}).get("exact", {}).get("rate") for k in ck]
        cons = [res[k].get("consistent", {}).get("exact", {}).get("rate") for k in ck]
        cons_prem = [res[k]["consistent"]["objective"] / res[k]["open"]["objective"] - 1
                     for k in ck if "objective" in res[k].get("consistent", {}) and "objective" in res[k].get("open", {})]
        certs = [res[k].get("certified", {}).get("certificate") for k in ck]
        fams = sorted({("consistent" if c["method"] == "miqpcc-consistent" else "paper") for c in certs if c})
        prem = [c["cost_premium"] for c in certs if c]
        scales = [c["tightening"].get("margin_scale") for c in certs if c]
        out.append(f"**{name}** (Δ = {', '.join(f'{d:g}' for d in ds)}).")
        out.append(f"- The paper's plan, replayed with exact contact, violates at rate {_rng(paper)} "
                   f"(rate/Δ {_rng([r / d for r, d in zip(paper, ds) if r is not None])}).")
        out.append(f"- The consistent formulation alone: rate {_rng(cons)}, at {_rng(cons_prem, pct=True)} cost.")
        out.append(f"- Certification (≤ Δ on fresh samples at every Δ where it succeeded) chose the "
                   f"{' and '.join(fams)} famil{'ies' if len(fams) > 1 else 'y'} with margin scale "
                   f"s = {_rng(scales)}; premium over the paper's plan {_rng(prem, pct=True)}.")
        rk = [k for k in res if k.startswith(f"riskalloc/{name}/")]
        for sub, label in (("riskalloc", "paper"), ("riskalloc-consistent", "consistent")):
            red = [res[k][sub]["reduction"] for k in rk if "reduction" in res[k].get(sub, {})]
            if not red:
                continue
            over = [res[k][sub]["exact"]["rate"] / float(k.split("/")[2]) for k in rk
                    if "exact" in res[k].get(sub, {})]
            unif = [res[f"certify/{name}/{k.split('/')[2]}"].get("open" if label == "paper" else "consistent", {})
                    .get("exact", {}).get("rate", np.nan) / float(k.split("/")[2]) for k in rk
                    if f"certify/{name}/{k.split('/')[2]}" in res]
            out.append(f"- Risk allocation on the {label} formulation: cost {_rng([-r for r in red], pct=True)} "
                       f"against the paper's uniform split; exact rate/Δ {_rng(over)} (uniform split: {_rng(unif)}).")
        cl = [(float(k.split("/")[2]), res[k]) for k in res if k.startswith(f"closedloop/{name}/")]
        for sub, label in (("closedloop-miqpcc", "shrinking"), ("closedloop-mpc", "mpc (receding)")):
            xs = [(d, r[sub]) for d, r in cl if "controller" in r.get(sub, {})]
            if not xs:
                continue
            above = [f"Δ = {d:g} ({x['violations']}/{x['samples']})" for d, x in sorted(xs, reverse=True)
                     if x["ci_low"] > d]
            over = [f"Δ = {d:g} ({x['violations']}/{x['samples']}, CI [{x['ci_low']:.3g}, {x['ci_high']:.3g}])"
                    for d, x in sorted(xs, reverse=True) if x["rate"] > d and x["ci_low"] <= d]
            med = [x["latency_p50"] for _, x in xs]
            mx = [x["latency_max"] for _, x in xs]
            out.append(f"- Closed loop, {label} controller: rate {_rng([x['rate'] for _, x in xs])} on "
                       f"{_rng([x['samples'] for _, x in xs], 'd')} samples"
                       f"{'; its CI lies above Δ at ' + ', '.join(above) if above else ', never significantly above Δ'}"
                       f"{' (the rate itself exceeds Δ at ' + ', '.join(over) + ')' if over else ''}; "
                       f"step latency median {_rng([1e3 * m for m in med], '.2g')} ms, worst "
                       f"{_rng([1e3 * m for m in mx], '.2g')} ms; "
                       f"{sum(x['slack_steps'] for _, x in xs)} slack steps, "
                       f"{sum(x['unverified_steps'] for _, x in xs)} unverified.")
        out.append("")
    out += ["What this means:", "",
            "- **Phantom forces decide the cartpole.** Its plans rest on the pole against a wall with a gap up to "
            "ε, where the ε-relaxation allows a force that exact contact does not produce; the pole is unstable, "
            "so every exact rollout leaves the state box. No margin on the state rows repairs that (rule "
            "\"margin\" and rule \"delta\" both fail); only a formulation that bounds the force deficit "
            "(`miqpcc-consistent`) or feedback (closed loop) does.",
            "- **The box is over-conservative.** Boole's inequality and the per-row margins leave the exact rate "
            "far below Δ, so certification *loosens* the margins (s < 1) and pays a negative premium, and "
            "risk allocation moves the rate towards Δ while lowering the cost.",
            "- **The dual manipulators' excess is mostly phantom force as well**: the consistent formulation "
            "alone brings the exact rate below Δ at every Δ (bullets above). Its ψ = \"state\" model also ignores "
            "the 1/k and μ factors of the arm contacts. Widening the paper's margins is the cheaper repair there, "
            "and the portfolio search of the certification finds it; on the cartpole only the consistent family "
            "can pass.",
            "- **Closed loop repairs the cartpole's phantom forces without any tightening** (rows above). "
            "Through the deadline controller every step answers in milliseconds and the dual manipulators "
            "have a closed-loop row now; the earlier study's chain (a full MIQP with a 10 s limit inside the "
            "step) could not finish 4 of their episodes in 21 minutes. Certification is the "
            "offline guarantee, the closed loop the online one.",
            ""]
    out += ma_findings(data)
    return "\n".join(out)


# ---------------------------------------------------------------------------- docs: issue 17
MA_NAMES = tuple(short(n) for n in MA_SYSTEMS)


def _ma_keys(res: dict[str, Any], name: str) -> list[str]:
    return sorted((k for k in res if k.startswith(f"modeaware/{name}/")), key=lambda k: -float(k.split("/")[2]))


def _table_points(res: dict[str, Any]) -> list[str]:
    """The 12 table points of the presets (the file's point is reported beside them)."""
    return [k for n in SYSTEMS for k in _ma_keys(res, n)]


def _spread_ok(x: dict[str, Any], tol: float = 0.2) -> list[tuple[str, float]]:
    """(state, planned / measured ε-consistent − 1) of a plan's constrained states at k = N."""
    out = []
    for row in x.get("spread", []):
        m = row.get("measured_eps-consistent")
        if m:
            out.append((row["state"], row["planned"] / m - 1.0))
    return out


def ma_tables(data: dict[str, Any]) -> str:
    res = data.get("results", {})
    cfg = data.get("config_modeaware", {})
    n_ev = _n(cfg.get("eval_samples"))
    out = ["### Mode-aware propagation (issue 17)", "",
           "#### Planned against measured spread", "",
           f"Terminal std (k = N) of every constrained state; Monte Carlo on {n_ev} samples per replay. "
           "*planned* is what the plan's margins were sized with: eq. (13) for the paper's plan, the mode-aware "
           "propagation of its own modes for the mode-aware plans. *mode-aware* is the mode-aware prediction for the "
           "paper plan's own modes (no re-solve). Ratio = measured ε-consistent / planned. The issue's first table "
           "(20,000 samples) is the *paper plan* rows.", "",
           "| system | Δ | plan | state | planned std | mode-aware prediction | Monte Carlo std, ε-consistent "
           "| ratio | Monte Carlo std, exact |", "|---|---|---|---|---|---|---|---|---|"]
    for name in MA_NAMES:
        for key in _ma_keys(res, name):
            d = float(key.split("/")[2])
            if abs(d - SPREAD_DELTA.get(name if name in SYSTEMS else SOFT, -1)) > 1e-12:
                continue
            r = res[key]
            for sub, label in (("open", "paper (eq. 13)"), ("ma-miqpcc", "mode-aware miqpcc"),
                               ("ma-consistent", "mode-aware consistent"),
                               ("ma-joint", "mode-aware joint, exact closure")):
                x = r.get(sub, {})
                if "error" in x:
                    out.append(f"| {name} | {d:g} | {label} | — | no plan: {x['error'][:70]} |  |  |  |  |")
                    continue
                if not x:
                    continue
                for row in x.get("spread", []):
                    me, mx = row.get("measured_eps-consistent"), row.get("measured_exact")
                    ratio = me / row["planned"] if row["planned"] else float("inf")
                    out.append(f"| {name} | {d:g} | {label} | {row['state']} | {_f(row['planned'])} "
                               f"| {_f(row['mode_aware']) if sub == 'open' else '='} | {_f(me)} "
                               f"| {_f(ratio, '.3g')} | {_f(mx)} |")
    out += ["", "#### Mode-aware plans against the paper's plan", "",
            f"Exact-LCP replay on {n_ev} samples (ε-consistent beside it). Premium = cost / paper cost − 1. "
            "*consistent (eq. 13)* is the consistent formulation with the paper's propagation (from the certify "
            "part above). *floor*: the cheapest plan whose noise-free exact-contact trajectory meets the untightened "
            f"bounds (the deterministic MIQP at ε = {cfg.get('floor_eps', 1e-6):g}); a plan that meets Δ < 0.5 "
            "under the exact replay keeps its median trajectory inside the bounds, so its premium cannot be much "
            "below the floor's. Time = wall-clock seconds of the default solve and of the fixed point started "
            "from that plan (the default solve included, every compile and own-mode check too), nodes beside "
            "(summed over the iterations); ratio = mode-aware consistent / default (same run). *joint, exact closure*: "
            "the `miqpcc` fixed point with the joint risk allocation and the exact replay's one-sided closure "
            "(docs/modeaware.md, round 2), its premium, exact / ε-consistent rate and time ratio to the default "
            "solve of the same run.", "",
            "| system | Δ | paper cost | paper exact viol. | consistent (eq. 13): premium, exact viol. "
            "| mode-aware miqpcc: premium, exact / ε-cons. viol. | mode-aware consistent: premium | exact viol. "
            "| ≤ Δ | iterations (fixed point?) | time paper / mode-aware cons. (ratio), nodes | floor premium "
            "| joint, exact closure: premium, exact / ε-cons. viol., time ratio |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in MA_NAMES:
        for key in _ma_keys(res, name):
            d = float(key.split("/")[2])
            r = res[key]
            op, mm, mc, fl = r.get("open", {}), r.get("ma-miqpcc", {}), r.get("ma-consistent", {}), r.get("floor", {})
            base = op.get("objective")
            co = res.get(f"certify/{name}/{d:g}", {}).get("consistent", {})
            cons_txt = (f"{_pct(co['objective'] / base - 1)}, {_f(co['exact']['rate'])}" if "objective" in co and base
                        else "—")
            mm_txt = (f"{_pct(mm['objective'] / base - 1)}, {_f(mm['exact']['rate'])} / "
                      f"{_f(mm['eps-consistent']['rate'])}" if "objective" in mm else
                      "no plan" + (" (own modes' margins infeasible)" if "infeasible" in mm.get("error", "") else ""))
            if "objective" in mc:
                it = mc["mode_aware"]
                t_open = mc.get("open_wall", op.get("wall", op.get("build_time", 0.0) + op.get("solve_time", 0.0)))
                ok = mc["exact"]["rate"] <= d
                out.append(f"| {name} | {d:g} | {_f(base, '.6g')} | {_f(op.get('exact', {}).get('rate'))} "
                           f"| {cons_txt} | {mm_txt} | {_pct(mc['objective'] / base - 1)} "
                           f"| {_f(mc['exact']['rate'])} (ε-cons. {_f(mc['eps-consistent']['rate'])}) "
                           f"| {'yes' if ok else 'NO'} | {len(it['iterations']) - 1} "
                           f"({'yes' if it['converged'] else 'no'}, iterate {it['chosen']}) "
                           f"| {t_open:.2f} / {mc['time']:.2f} s ({mc['time'] / max(t_open, 1e-9):.1f}x), "
                           f"{op.get('nodes', '—')} / {mc.get('nodes', '—')} "
                           f"| {_pct(fl['objective'] / base - 1) if 'objective' in fl else '—'} | {_joint_cell(r)} |")
            else:
                err = mc.get("error", "—")
                why = "no plan: the margins of the reference modes close a window" if "infeasible" in err else err[:60]
                out.append(f"| {name} | {d:g} | {_f(base, '.6g')} | {_f(op.get('exact', {}).get('rate'))} "
                           f"| {cons_txt} | {mm_txt} | {why} | — | NO | — | — "
                           f"| {_pct(fl['objective'] / base - 1) if 'objective' in fl else '—'} | {_joint_cell(r)} |")
    out += ["", "#### Certification: per-row tightening (rule \"rows\") beside every margin (rule \"margin\")", "",
            "Rule \"margin\" is the certified column of the first table (the earlier run); rule \"rows\" is the "
            "new default, same search otherwise (portfolio of both families, 12 solves, tuned on "
            f"{_n(cfg.get('tune_samples', 10000))}, certificate on {_n(cfg.get('cert_samples', 100000))} fresh samples). "
            "≥ Δ/3: the certified rate is at least a third of the budget (no excess safety).", "",
            "| system | Δ | rule margin: premium, family, rate | rule rows: premium | family, s, rows scaled "
            "| certified rate [bound] | ≤ Δ | ≥ Δ/3 |", "|---|---|---|---|---|---|---|---|"]
    for name in MA_NAMES:
        for key in _ma_keys(res, name):
            d = float(key.split("/")[2])
            r = res[key]
            old = res.get(f"certify/{name}/{d:g}", {}).get("certified", {}).get("certificate") \
                or r.get("certified-margin", {}).get("certificate")
            new = r.get("certified-rows", {}).get("certificate")
            old_txt = (f"{_pct(old['cost_premium'])}, {'consistent' if old['method'] != 'miqpcc' else 'paper'}, "
                       f"{_f(old['rate'])}" if old else "—")
            if not new:
                out.append(f"| {name} | {d:g} | {old_txt} | {r.get('certified-rows', {}).get('error', '—')[:60]} "
                           "|  |  |  |  |")
                continue
            tt = new["tightening"]
            rows = tt.get("rows_scaled", "all")
            out.append(f"| {name} | {d:g} | {old_txt} | {_pct(new['cost_premium'])} "
                       f"| {'consistent' if new['method'] != 'miqpcc' else 'paper'}, s = {_f(tt['margin_scale'], '.3g')}, "
                       f"{'all' if rows == 'all' else ', '.join(rows)} | {_f(new['rate'])} [{_f(new['bound'])}] "
                       f"| {'yes' if new['certified'] else 'NO'} | {'yes' if new['rate'] >= d / 3 else 'NO'} |")
    return "\n".join(out) + "\n"


def _joint_cell(r: dict[str, Any]) -> str:
    """The table cell of the joint-allocation fixed point (sub-result "ma-joint") of one point."""
    j, base = r.get("ma-joint"), r.get("open", {}).get("objective")
    if not j:
        return "not run"
    if "objective" not in j:
        return "no plan" + (" (no iterate meets its own modes' margins)" if "own modes" in j.get("error", "") else "")
    t0 = j.get("open_wall") or 0.0
    return (f"{_pct(j['objective'] / base - 1)}, {_f(j['exact']['rate'])} / {_f(j['eps-consistent']['rate'])}, "
            f"{j['time'] / max(t0, 1e-9):.1f}x ({j.get('nodes', '—')} nodes)")


def _joint_summary(res: dict[str, Any], pts: list[str]) -> dict[str, Any]:
    """The joint-allocation fixed point over the points ``pts``: points run, those with a plan and without,
    those that meet Δ (exact; both replays) and those of them within +15 %, the planned / measured − 1 of every
    constrained state per replay, and the time ratios."""
    out: dict[str, Any] = {"points": 0, "plans": [], "no_plan": [], "meet": [], "meet_both": [], "cheap": [],
                           "err_eps": [], "err_exact": [], "ratios": [], "outside": []}
    for k in pts:
        j = res[k].get("ma-joint")
        if j is None:
            continue
        out["points"] += 1
        if "objective" not in j:
            out["no_plan"].append(k.split("/", 1)[1])
            continue
        d = float(k.split("/")[2])
        out["plans"].append(k)
        if j["exact"]["rate"] <= d:
            out["meet"].append(k)
            if j["objective"] / res[k]["open"]["objective"] - 1 <= 0.15:
                out["cheap"].append(k)
            if j["eps-consistent"]["rate"] <= d:
                out["meet_both"].append(k)
        if j.get("open_wall"):
            out["ratios"].append(j["time"] / j["open_wall"])
        for row in j.get("spread", []):
            me, mx = row.get("measured_eps-consistent"), row.get("measured_exact")
            if not (me and mx):
                continue
            e = row["planned"] / me - 1
            out["err_eps"].append(e)
            out["err_exact"].append(row["planned"] / mx - 1)
            if abs(e) > 0.2:
                out["outside"].append(f"{k.split('/', 1)[1]} {row['state']} ({100 * e:+.0f} %)")
    return out


def ma_acceptance(data: dict[str, Any]) -> str:
    """The goals of issue 17, each checked from the numbers (met / NOT met, with why)."""
    res = data.get("results", {})
    if not any(k.startswith("modeaware/") for k in res):
        return ""
    lines = ["### Issue 17 goals, checked from the results", ""]
    # G1 spread within 20 %
    bad, n = [], 0
    for name in MA_NAMES:
        for key in _ma_keys(res, name):
            for sub in ("ma-miqpcc", "ma-consistent"):
                for st, err in _spread_ok(res[key].get(sub, {})):
                    n += 1
                    if abs(err) > 0.2:
                        bad.append(f"{name} Δ={key.split('/')[2]} {sub[3:]} {st} ({100 * err:+.0f} %)")
    no_plan = [f"{name} Δ={k.split('/')[2]}" for name in MA_NAMES for k in _ma_keys(res, name)
               if "error" in res[k].get("ma-consistent", {})]
    lines.append(f"- Planned terminal std of every constrained state within 20 % of the ε-consistent Monte Carlo std, "
                 f"for the mode-aware plans: **{'met' if not bad and not no_plan else 'NOT met'}** "
                 f"({n - len(bad)}/{n} state-plan pairs within 20 %"
                 + (f"; outside: {', '.join(bad)}" if bad else "")
                 + (f"; no mode-aware plan at {', '.join(no_plan)}" if no_plan else "") + ")."
                 + (" The pairs outside are plans that touch a contact without force (contact mode, λ̄ = 0): the "
                    "linear propagation leaves such a contact open, while the samples whose error pushes into it "
                    "engage it (about half of them under the ε-consistent replay, which shifts the gap to 0). The "
                    "one-sided closure (`closure=`, docs/modeaware.md) predicts such a pair's std within 20 % "
                    "(`tests/test_closure.py`), but no consistent cartpole plan sized with it exists at Δ = 0.1, "
                    "and the joint allocation with it has no plan at Δ = 0.02." if bad else "")
                 + " For the paper's plans, "
                 "the mode-aware *prediction* of their own modes against the same measurement: "
                 + _pred_summary(res) + "." + _joint_g1(res))
    # G2 consistent + mode-aware meets Δ at >= 10 of 12, premium <= 15 % at each
    pts = _table_points(res)
    meet, cheap = [], []
    for k in pts:
        mc = res[k].get("ma-consistent", {})
        d = float(k.split("/")[2])
        if "objective" in mc and mc["exact"]["rate"] <= d:
            meet.append(k)
            prem = mc["objective"] / res[k]["open"]["objective"] - 1
            if prem <= 0.15:
                cheap.append(k)
    ok2 = len(meet) >= 10 and len(cheap) == len(meet)
    lines.append(f"- Consistent + mode-aware meets Δ under the exact replay, with no certification, at ≥ 10 of 12 "
                 f"points at a premium ≤ +15 % at each: **{'met' if ok2 else 'NOT met'}** (meets Δ at {len(meet)}/"
                 f"{len(pts)}; of those, premium ≤ +15 % at {len(cheap)}: "
                 f"{', '.join(k.split('/', 1)[1] for k in cheap) or 'none'}). " + _why_g2(res) + _joint_g2(res, pts))
    # G3 certified premium on the cartpole
    cp = [(k, res[k].get("certified-rows", {}).get("certificate")) for k in _ma_keys(res, "cartpole")]
    prem = [c["cost_premium"] for _, c in cp if c]
    floor = [res[k]["floor"]["objective"] / res[k]["open"]["objective"] - 1 for k, _ in cp
             if "objective" in res[k].get("floor", {})]
    ok3 = bool(prem) and max(prem) <= 0.15
    lines.append(f"- Certified premium ≤ +15 % on the cartpole: **{'met' if ok3 else 'NOT met'}** (rule rows: "
                 f"{_rng(prem, pct=True)}; the exact-contact floor alone is {_rng(floor, pct=True)}: every plan that "
                 "meets Δ under exact contact pays at least about that).")
    # G4 rate >= Δ/3
    low = []
    for name in MA_NAMES:
        for k in _ma_keys(res, name):
            c = res[k].get("certified-rows", {}).get("certificate")
            d = float(k.split("/")[2])
            if c and c["rate"] < d / 3:
                low.append(f"{name} Δ={d:g} (rate {c['rate']:.3g}, s = {c['tightening']['margin_scale']:.3g})")
    lines.append(f"- Every certified plan's measured rate ≥ Δ/3: **{'met' if not low else 'NOT met'}**"
                 + (f" at {', '.join(low)}" if low else " at every point") + ".")
    # G5 time
    ratios, ratios_m = [], []
    for k in pts:
        op, mc, mm = res[k].get("open", {}), res[k].get("ma-consistent", {}), res[k].get("ma-miqpcc", {})
        t = op.get("wall", op.get("build_time", 0.0) + op.get("solve_time", 0.0))
        if "time" in mc and t > 0:
            ratios.append(mc["time"] / mc.get("open_wall", t))
        if "time" in mm and t > 0:
            ratios_m.append(mm["time"] / mm.get("open_wall", t))
    med = float(np.median(ratios)) if ratios else float("nan")
    medm = float(np.median(ratios_m)) if ratios_m else float("nan")
    lines.append(f"- Mode-aware solve ≤ 3x the default solve's time, median over the table points: "
                 f"**{'met' if ratios and med <= 3 else 'NOT met'}** (consistent + mode-aware: median {med:.2f}x, "
                 f"worst {max(ratios, default=float('nan')):.2f}x over {len(ratios)} points with a plan; miqpcc + "
                 f"mode-aware: median {medm:.2f}x; one run, so the ratios share the load)." + _joint_g5(res, pts))
    return "\n".join(lines) + "\n"


def _joint_dual(res: dict[str, Any]) -> str:
    ks = _ma_keys(res, "dual_manipulators")
    ok = [(k, res[k]["ma-joint"]) for k in ks if "objective" in res[k].get("ma-joint", {})]
    if not ok:
        return " Mode-aware margins with risk allocation are the follow-up (docs/modeaware.md)."
    prem = [x["objective"] / res[k]["open"]["objective"] - 1 for k, x in ok]
    rx = [x["exact"]["rate"] / float(k.split("/")[2]) for k, x in ok]
    re_ = [x["eps-consistent"]["rate"] / float(k.split("/")[2]) for k, x in ok]
    return (f" The joint allocation with the exact closure (round 2, docs/modeaware.md) gives plans at Δ = "
            f"{', '.join(k.split('/')[2] for k, _ in ok)}: premium {_rng(prem, pct=True)}, exact rate/Δ {_rng(rx)}, "
            f"ε-consistent rate/Δ {_rng(re_)}. They are cheaper than the paper's plan because the closure lets the "
            "isolated contacts' complementarity rows hold for the mean (MA-9), a change of what the plan promises.")


def _joint_g1(res: dict[str, Any]) -> str:
    js = _joint_summary(res, [k for n in MA_NAMES for k in _ma_keys(res, n)])
    if not js["points"]:
        return ""
    n = len(js["err_eps"])
    within = lambda errs: sum(abs(e) <= 0.2 for e in errs)  # noqa: E731
    return (f" With the joint allocation and the exact closure (round 2, column *joint* of the plans table): plans at "
            f"{len(js['plans'])} of {js['points']} points"
            + (f" (none at {', '.join(js['no_plan'])})" if js["no_plan"] else "")
            + f"; {within(js['err_eps'])}/{n} state-plan pairs within 20 % of the ε-consistent measurement"
            + (f" (outside: {', '.join(js['outside'])})" if js["outside"] else "")
            + f", {within(js['err_exact'])}/{n} within 20 % of the exact replay's, the replay its closure models"
            + ("; so the goal is NOT met with it either" if js["outside"] or js["no_plan"] else "") + ".")


def _joint_g2(res: dict[str, Any], pts: list[str]) -> str:
    js = _joint_summary(res, pts)
    if not js["points"]:
        return ""
    return (f" The joint allocation with the exact closure (on `miqpcc`, not the consistent formulation) meets Δ "
            f"under the exact replay at {len(js['meet'])}/{len(pts)} points ({len(js['meet_both'])} under both "
            f"replays), premium ≤ +15 % at {len(js['cheap'])} of them: NOT met with it either"
            if len(js["meet"]) < 10 or len(js["cheap"]) < len(js["meet"]) else
            f" The joint allocation with the exact closure meets Δ at {len(js['meet'])}/{len(pts)} points at a "
            "premium ≤ +15 % at each") + "."


def _joint_g5(res: dict[str, Any], pts: list[str]) -> str:
    js = _joint_summary(res, pts)
    if not js["ratios"]:
        return ""
    med = float(np.median(js["ratios"]))
    return (f" The opt-in joint allocation with the exact closure: median {med:.2f}x, worst "
            f"{max(js['ratios']):.1f}x over {len(js['ratios'])} points with a plan"
            + (" (NOT within 3x)" if med > 3 else "") + ".")


def _pred_summary(res: dict[str, Any]) -> str:
    errs = []
    for name in MA_NAMES:
        for k in _ma_keys(res, name):
            for row in res[k].get("open", {}).get("spread", []):
                m = row.get("measured_eps-consistent")
                if m:
                    errs.append(row["mode_aware"] / m - 1)
    if not errs:
        return "—"
    within = sum(abs(e) <= 0.2 for e in errs)
    return f"{within}/{len(errs)} within 20 %, errors {_rng(errs, pct=True)}"


def _why_g2(res: dict[str, Any]) -> str:
    why = []
    cp = [k for k in _ma_keys(res, "cartpole") if "objective" in res[k].get("floor", {})]
    if cp:
        fl = [res[k]["floor"]["objective"] / res[k]["open"]["objective"] - 1 for k in cp]
        why.append(f"On the cartpole the floor is {_rng(fl, pct=True)}: the paper's plan is cheap only through "
                   "phantom forces, so no plan that keeps Δ under exact contact can be within +15 %.")
    du = [k for k in _ma_keys(res, "dual_manipulators") if "error" in res[k].get("ma-consistent", {})]
    if du:
        why.append(f"On the dual manipulators there is no mode-aware plan at Δ = "
                   f"{', '.join(k.split('/')[2] for k in du)}: the correctly sized spread of the box (the 1 % "
                   "uncertainty of 1/k times forces of up to λ_u, through the arms) does not fit the terminal "
                   "window ±0.01 at the reference modes' forces.")
    return " ".join(why)


def ma_findings(data: dict[str, Any]) -> list[str]:
    """Issue 17's findings, every number from the results."""
    res = data.get("results", {})
    if not any(k.startswith("modeaware/") for k in res):
        return []
    out = ["**Mode-aware propagation (issue 17).**"]
    for name in MA_NAMES:
        ks = _ma_keys(res, name)
        if not ks:
            continue
        sp = res[ks[0]].get("open", {}).get("spread", [])
        for k in ks:
            if abs(float(k.split("/")[2]) - SPREAD_DELTA.get(name if name in SYSTEMS else SOFT, -1)) < 1e-12:
                sp = res[k].get("open", {}).get("spread", [])
        eq13 = [r["measured_eps-consistent"] / r["planned"] for r in sp if r.get("planned")]
        ma = [r["mode_aware"] / r["measured_eps-consistent"] - 1 for r in sp if r.get("measured_eps-consistent")]
        mc = [res[k]["ma-consistent"] for k in ks if "objective" in res[k].get("ma-consistent", {})]
        base = {k: res[k]["open"]["objective"] for k in ks}
        prem = [res[k]["ma-consistent"]["objective"] / base[k] - 1 for k in ks
                if "objective" in res[k].get("ma-consistent", {})]
        rates = [(float(k.split("/")[2]), res[k]["ma-consistent"]["exact"]["rate"]) for k in ks
                 if "objective" in res[k].get("ma-consistent", {})]
        none = [k.split("/")[2] for k in ks if "error" in res[k].get("ma-consistent", {})]
        fl = [res[k]["floor"]["objective"] / base[k] - 1 for k in ks if "objective" in res[k].get("floor", {})]
        its = [len(x["mode_aware"]["iterations"]) - 1 for x in mc]
        line = (f"- {name}: measured / eq. (13) std of the constrained states {_rng(eq13)}; the mode-aware "
                f"prediction for the same plan's modes is off by {_rng(ma, pct=True)}.")
        if mc:
            line += (f" Consistent + mode-aware: premium {_rng(prem, pct=True)}, exact rate/Δ "
                     f"{_rng([r / d for d, r in rates])}, {_rng(its, 'd')} mode-aware solve(s).")
        if none:
            line += f" No mode-aware plan at Δ = {', '.join(none)}."
        if fl:
            line += f" Exact-contact floor {_rng(fl, pct=True)}."
        jt = [(k, float(k.split("/")[2]), res[k]["ma-joint"]) for k in ks
              if "objective" in res[k].get("ma-joint", {})]
        jnone = [k.split("/")[2] for k in ks if "error" in res[k].get("ma-joint", {})]
        if jt:
            line += (f" Joint allocation + exact closure: premium "
                     f"{_rng([x['objective'] / base[k] - 1 for k, _, x in jt], pct=True)}, "
                     f"exact rate/Δ {_rng([x['exact']['rate'] / d for _, d, x in jt])}, ε-consistent rate/Δ "
                     f"{_rng([x['eps-consistent']['rate'] / d for _, d, x in jt])}.")
        if jnone:
            line += f" No joint plan at Δ = {', '.join(jnone)}."
        out.append(line)
    out.append("")
    out += ma_meaning(res)
    return out


def ma_meaning(res: dict[str, Any]) -> list[str]:
    """What the issue 17 numbers mean (every number from the results)."""
    def vals(name: str, sub: str, f: Any) -> list[float]:
        out = []
        for k in _ma_keys(res, name):
            x = res[k].get(sub, {})
            if "objective" in x:
                try:
                    out.append(f(k, x))
                except (KeyError, ZeroDivisionError, TypeError):
                    pass
        return out

    eq13 = [r["measured_eps-consistent"] / r["planned"] for n in MA_NAMES for k in _ma_keys(res, n)
            for r in res[k].get("open", {}).get("spread", []) if r.get("planned") and r.get("measured_eps-consistent")]
    lines = ["What the mode-aware numbers mean:", "",
             f"- **The spread is a property of the modes, and eq. (13) misses it by far.** Measured / planned std "
             f"of the constrained states at k = N is {_rng(eq13)} for the paper's plans; the mode-aware propagation "
             f"of the same plans' own modes is {_pred_summary(res)} of the ε-consistent measurement. Where it is "
             "off, samples leave the planned modes (a contact-mode pair without force, which the ε-consistent "
             "replay engages in about half of the samples)."]
    ph = vals("cartpole", "ma-miqpcc", lambda k, x: x["exact"]["rate"]) + \
        vals("soft_landing", "ma-miqpcc", lambda k, x: x["exact"]["rate"])
    phe = vals("cartpole", "ma-miqpcc", lambda k, x: x["eps-consistent"]["rate"] / float(k.split("/")[2]))
    if ph:
        lines.append(f"- **Right-sized margins do not repair phantom forces.** Mode-aware `miqpcc` plans of the "
                     f"cartpole and the landing file still violate at {_rng(ph)} under the exact replay, while "
                     f"their ε-consistent rate/Δ on the cartpole is {_rng(phe)}: the spread is covered, the "
                     "missing force is not. The consistent formulation is what the exact replay needs.")
    fl = vals("cartpole", "floor", lambda k, x: x["objective"] / res[k]["open"]["objective"] - 1)
    pr = vals("cartpole", "ma-consistent", lambda k, x: x["objective"] / res[k]["open"]["objective"] - 1)
    rt = vals("cartpole", "ma-consistent", lambda k, x: x["exact"]["rate"] / float(k.split("/")[2]))
    if fl and pr:
        lines.append(f"- **The cartpole's +15 % goal is below the physics.** The cheapest plan whose noise-free "
                     f"exact-contact trajectory stays inside the bounds already costs {_rng(fl, pct=True)} over the "
                     "paper's plan, whose cost rests on forces exact contact does not give. Consistent + mode-aware "
                     f"costs {_rng(pr, pct=True)} and is very safe (exact rate/Δ {_rng(rt)}): it rests the pole on "
                     "a wall without force, which the linear propagation treats as open while the wall catches the "
                     "samples that push into it, and Boole's split adds its own margin; certification loosens it "
                     "back to the budget.")
    bx = vals("sliding_box", "ma-consistent", lambda k, x: x["objective"] / res[k]["open"]["objective"] - 1)
    if bx:
        lines.append(f"- **Where the contact does not hold the state, nothing changes.** The sliding box's D = 0: "
                     f"its modes do not feed state errors back, the mode-aware plans cost {_rng(bx, pct=True)} over "
                     "the paper's, and their spread is the paper's.")
    du = [k for k in _ma_keys(res, "dual_manipulators") if "error" in res[k].get("ma-consistent", {})]
    if du:
        lines.append("- **The dual manipulators' window is closed by the split, not by the spread.** With the spread "
                     "sized right (about six times eq. (13)'s) the terminal row's Boole share Δ/(2N) cannot be met "
                     f"at Δ = {', '.join(k.split('/')[2] for k in du)}, so there is no mode-aware plan; the "
                     "paper's plan meets Δ under the ε-consistent replay only because its other rows are slack."
                     + _joint_dual(res))
    js = _joint_summary(res, [k for n in MA_NAMES for k in _ma_keys(res, n)])
    if js["err_eps"]:
        lines.append(f"- **The exact closure sizes the spread of the exact replay.** The joint plans' planned terminal "
                     f"std is {_rng(js['err_exact'], pct=True)} off the exact replay's measurement, the replay the "
                     f"closure models, and {_rng(js['err_eps'], pct=True)} off the ε-consistent replay's: where a plan "
                     "touches a contact without "
                     "force, the two replays engage it differently, and no single spread fits both.")
    old = [(k, res.get(f"certify/{n}/{k.split('/')[2]}", {}).get("certified", {}).get("certificate"),
            res[k].get("certified-rows", {}).get("certificate")) for n in SYSTEMS for k in _ma_keys(res, n)]
    dp = [b["cost_premium"] - a["cost_premium"] for _, a, b in old if a and b]
    if dp:
        lines.append(f"- **Per-row tightening** changes the certified premium by {_rng([100 * v for v in dp], '+.1f')} "
                     "points against rule \"margin\": on these presets the rows that fail are the terminal ones, "
                     "which also decide the cost, so scaling only them buys little; the certified rates stay near "
                     "Δ (none below Δ/3).")
    lines.append("")
    return lines


# ---------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="certify,closedloop,riskalloc")
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--deltas", help="override the table Δ (comma-separated, applied to every system)")
    ap.add_argument("--cert-samples", type=int, default=100_000)
    ap.add_argument("--tune-samples", type=int, default=10_000)
    ap.add_argument("--eval-samples", type=int, default=100_000)
    ap.add_argument("--max-iter", type=int, default=12)
    ap.add_argument("--ra-iter", type=int, default=12)
    ap.add_argument("--ra-bases", default="paper,consistent")
    ap.add_argument("--cl-samples", default="cartpole=200,sliding_box=200,dual_manipulators=100")
    ap.add_argument("--cl-deltas", help="Δ for the closed loop (default: the table Δ)")
    ap.add_argument("--floor-eps", type=float, default=1e-6,
                    help="ε of the exact-contact floor (part modeaware): the deterministic MIQP at this ε")
    ap.add_argument("--floor-time", type=float, default=120.0, help="time limit of the floor's solve (s)")
    ap.add_argument("--redo", default="", help=f"part modeaware: recompute only these sub-results of the points "
                                              f"already stored (comma-separated from {', '.join(MA_SUBS)})")
    ap.add_argument("--deadline", type=float, default=0.033, help="closed-loop deadline per step (s)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2023)
    ap.add_argument("--quick", action="store_true", help="tiny sample counts (a smoke test, not for the docs)")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--docs-only", action="store_true")
    ap.add_argument("--out", default="benchmarks/results/beyond.json")
    ap.add_argument("--docs", default="docs/beyond.md")
    a = ap.parse_args(argv)
    a.cl_samples = {k: int(v) for k, v in (kv.split("=") for kv in a.cl_samples.split(",") if kv)}
    if a.quick:
        a.cert_samples, a.tune_samples, a.eval_samples, a.max_iter, a.ra_iter = 2000, 1000, 2000, 4, 3
        a.cl_samples = {k: 4 for k in SYSTEMS}
    out = Path(a.out)
    data: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    data.setdefault("results", {})
    data.pop("machine", None)
    if not a.docs_only:
        cfg = {k: v for k, v in vars(a).items() if k not in ("force", "docs_only", "out", "docs")}
        parts = [p for p in a.parts.split(",") if p]
        if any(p != "modeaware" for p in parts):
            data["config"] = {**cfg, "machine": machine_info()}
        if "modeaware" in parts:
            # the machine and its load (1-minute average) when the issue 17 numbers were taken
            data["config_modeaware"] = {**cfg, "machine": machine_info(), "load_start": os.getloadavg()[0]}
        for part in parts:
            names = [s for s in a.systems.split(",") if s]
            if part == "modeaware" and a.systems == ",".join(SYSTEMS):
                names = list(MA_SYSTEMS)
            for name in names:
                table = load_problem(name)[2]
                deltas = [float(v) for v in a.deltas.split(",")] if a.deltas else list(table)
                if part == "closedloop" and a.cl_deltas:
                    deltas = [float(v) for v in a.cl_deltas.split(",")]
                for d in deltas:
                    di = list(table).index(d) if d in table else 100 + deltas.index(d)
                    key = f"{part}/{short(name)}/{d:g}"
                    redo = part == "modeaware" and a.redo and key in data["results"]
                    if key in data["results"] and not a.force and not redo:
                        continue
                    print(f"[{time.strftime('%H:%M:%S')}] {key}", file=sys.stderr, flush=True)
                    t0 = time.perf_counter()
                    if redo:
                        data["results"][key] = part_modeaware(name, di, d, a, prev=data["results"][key])
                    else:
                        data["results"][key] = PARTS[part](name, di, d, a)
                    data["results"][key]["wall"] = time.perf_counter() - t0
                    write_json(out, data)
                    data.pop("machine", None)
    if not a.docs_only and "config_modeaware" in data and "modeaware" in a.parts.split(","):
        data["config_modeaware"]["load_end"] = os.getloadavg()[0]
    Path(a.docs).parent.mkdir(parents=True, exist_ok=True)
    figs = pareto(data, Path(a.docs).parent)
    if not a.docs_only:            # --docs-only measures nothing: the JSON keeps its machine and date
        write_json(out, data)
    data["machine"] = machine_info()
    write_docs(data, Path(a.docs), figs)
    print(f"wrote {a.docs}" if a.docs_only else f"wrote {out} and {a.docs}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
