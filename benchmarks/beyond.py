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
PART_SEED = {"open": 0, "consistent": 1, "certified": 2, "certified-noswitch": 3, "riskalloc": 4,
             "riskalloc-consistent": 5, "closedloop-miqpcc": 6, "closedloop-consistent": 7, "certified-switch": 8,
             "closedloop-mpc": 9}

#: The closed-loop controllers of item 4 (through the harness of sdlcs.control.closedloop): the
#: shrinking-horizon re-planner of the earlier study and the receding MPC, both on eq. (14).
CL_CONTROLLERS = (("closedloop-miqpcc", "shrinking"), ("closedloop-mpc", "mpc"))


def seed_of(root: int, system: str, di: int, part: str) -> np.random.SeedSequence:
    return np.random.SeedSequence(root, spawn_key=(SYSTEMS.index(system), di, PART_SEED[part]))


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
            r = closed_loop(p.system, task, controller=ctrl, samples=n, seed=seed_of(a.seed, name, di, key),
                            jobs=a.jobs, deadline=a.deadline, keep=False)
        except SdlcsError as exc:
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        res[key] = {**r.summary(), "timing": r.timing(),
                    "per_inequality_top": sorted(((float(v), nm) for v, nm in zip(r.per_inequality, r.inequality_names)
                                                  if v > 0), reverse=True)[:4],
                    "elapsed": time.perf_counter() - t0}
    return res


PARTS = {"certify": part_certify, "riskalloc": part_riskalloc, "closedloop": part_closedloop}


# ---------------------------------------------------------------------------- docs
def _f(v: Any, fmt: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—"
    return format(v, fmt)


def _pct(v: Any) -> str:
    return "—" if v is None else f"{100 * v:+.1f} %"


def tables(data: dict[str, Any]) -> str:
    res = data.get("results", {})
    cfg = data.get("config", {})
    out: list[str] = []
    # ---- certification
    out += ["### Certified plans (items 1 and 2)", "",
            f"Exact-LCP replay. Open-loop rates on {cfg.get('eval_samples', '?'):,} samples; certificates on "
            f"{cfg.get('cert_samples', '?'):,} fresh samples (one-sided 95 % Clopper-Pearson bound), tuned on "
            f"{cfg.get('tune_samples', '?'):,}. *s* is the margin scale (1 = the paper's margins, < 1 looser, "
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
            f"{cfg.get('eval_samples', '?'):,} samples, exact and ε-consistent replays.", "",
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
    m = data.get("machine", {})
    machine = f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, Python {m.get('python', '?')}, sdlcs {m.get('sdlcs', '?')}"
    figs = "\n".join(f"![{Path(f).stem}]({Path(f).name})" for f in figures)
    text = (template.replace("{{TABLES}}", tables(data)).replace("{{ACCEPTANCE}}", acceptance(data))
            .replace("{{MACHINE}}", machine).replace("{{CONFIG}}", json.dumps(data.get("config", {})))
            .replace("{{FIGURES}}", figs).replace("{{FINDINGS}}", findings(data)))
    path.write_text(text, encoding="utf-8")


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
plans, a formulation without phantom forces, risk allocation and closed-loop re-planning.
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
of eq. (14) (`sdlcs.verify`) still holds for these plans.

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
window of N steps whose part past the task's horizon holds the terminal set. **Remaining
budget** (rule "allocated", the default): every remaining inequality and complementarity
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
python benchmarks/beyond.py --docs-only                     # rewrite this page from the JSON
sdlcs solve cartpole --delta 0.1 --certify --samples 100000 --confidence 0.95 --max-iter 12
sdlcs closed-loop cartpole --delta 0.1 --controller shrinking,mpc --episodes 200 --deadline 0.033 --jobs 2
```

Machine: {{MACHINE}}. Configuration: `{{CONFIG}}`.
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
    return "\n".join(out)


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
        data["config"] = {k: v for k, v in vars(a).items() if k not in ("force", "docs_only", "out", "docs")}
        for part in [p for p in a.parts.split(",") if p]:
            for name in [s for s in a.systems.split(",") if s]:
                p = sdlcs.get_preset(name)
                deltas = [float(v) for v in a.deltas.split(",")] if a.deltas else list(p.table_deltas)
                if part == "closedloop" and a.cl_deltas:
                    deltas = [float(v) for v in a.cl_deltas.split(",")]
                for d in deltas:
                    di = list(p.table_deltas).index(d) if d in p.table_deltas else 100 + deltas.index(d)
                    key = f"{part}/{name}/{d:g}"
                    if key in data["results"] and not a.force:
                        continue
                    print(f"[{time.strftime('%H:%M:%S')}] {key}", file=sys.stderr, flush=True)
                    t0 = time.perf_counter()
                    data["results"][key] = PARTS[part](name, di, d, a)
                    data["results"][key]["wall"] = time.perf_counter() - t0
                    write_json(out, data)
                    data.pop("machine", None)
    Path(a.docs).parent.mkdir(parents=True, exist_ok=True)
    figs = pareto(data, Path(a.docs).parent)
    write_json(out, data)
    data["machine"] = machine_info()
    write_docs(data, Path(a.docs), figs)
    print(f"wrote {out} and {a.docs}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
