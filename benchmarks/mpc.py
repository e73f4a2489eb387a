"""The deadline MPC against its goals (issue 16): latency, misses, closed-loop violation, cost.

Usage::

    python benchmarks/mpc.py [--parts closedloop,nominal,background] [--systems cartpole,sliding_box,...]
                             [--episodes cartpole=1000,sliding_box=1000,dual_manipulators=200,soft_landing=1000]
                             [--controllers mpc,shrinking,deterministic,open-loop,certified] [--jobs 2]
                             [--out benchmarks/results/mpc.json] [--docs docs/mpc.md] [--force]
    python benchmarks/mpc.py --docs-only       # rewrite docs/mpc.md and its figures from the JSON

Every (system, Δ, controller) point runs the closed-loop harness (``sdlcs.control.closedloop``)
with the exact LCP, the Monte Carlo seed layout, one thread per controller, the background
MIQP between steps (``background="idle"``: deterministic) and the system's control period as
the deadline.  Points are stored in the JSON as soon as they are done, with the machine and
the load average; a rerun skips the points already there (``--force`` recomputes).

Part ``nominal`` runs the shrinking and receding MPC against the noise-free nominal plant (the exact
LCP, no draws), beside the deterministic twin with the task's ε and with ε = 1e-6 (exact contact
at the mean): what the closed loop costs without any noise.

Part ``background`` measures whether SCIP holds the GIL: while a full MIQP runs in a thread
(or in a worker process), the main thread runs fixed-mode QPs and records their latencies.

The docs page's tables and figures are regenerated from the JSON (``--docs-only``), also by
``--docs-qp`` from ``benchmarks/results/qp_solvers.json`` (``benchmarks/qp_solvers.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

import sdlcs
from sdlcs.control.closedloop import LCSPlant, closed_loop
from sdlcs.control.mpc import EXACT_EPS     # the twin's ε for exact contact: the exact windows' own
from sdlcs.io.machine import machine_info, write_json

SYSTEMS = ("cartpole", "sliding_box", "dual_manipulators", "examples/soft_landing.toml")
#: The goals' Δ per system (the soft-landing file's own Δ).
DELTAS = {"cartpole": (0.1, 0.02), "sliding_box": (0.1, 0.01), "dual_manipulators": (0.3, 0.2),
          "soft_landing": (0.1,)}
#: The control period (the deadline): the presets' dt, the file's dt.
DT = {"cartpole": 0.033, "sliding_box": 0.033, "dual_manipulators": 0.033, "soft_landing": 0.05}
#: The goals of the issue: p50, p99 (seconds).
GOALS = {"cartpole": (0.5e-3, 2e-3), "sliding_box": (1e-3, 5e-3), "dual_manipulators": (10e-3, 33e-3),
         "soft_landing": None}
EPISODES = {"cartpole": 1000, "sliding_box": 1000, "dual_manipulators": 200, "soft_landing": 1000}
CONTROLLERS = ("mpc", "mpc-exact", "mpc-full", "shrinking", "shrinking-relaxed", "deterministic", "open-loop",
               "certified")
#: Benchmark names that are a harness controller with another budget rule or contact model:
#: name -> (controller, budget, contact).  The plain names use the controller's default
#: contact model (exact for shrinking, relaxed for receding: ``sdlcs.control.mpc.default_contact``).
VARIANTS = {"mpc-full": ("mpc", "full", None), "mpc-exact": ("mpc", "allocated", "exact"),
            "shrinking-relaxed": ("shrinking", "allocated", "relaxed")}
#: The MPC controllers of the harness (the ones with latency goals).
MPC_FAMILY = ("mpc", "shrinking", "deterministic")


def variant(ctrl: str) -> tuple[str, str, str | None]:
    """(harness controller, budget rule, contact model or None for the default) of a benchmark controller name."""
    return VARIANTS.get(ctrl, (ctrl, "allocated", None))
BINS = np.geomspace(1e-5, 10.0, 61)


def key_of(path: str) -> str:
    return Path(path).stem if path.endswith(".toml") else path


def load(name: str) -> tuple[Any, Any]:
    if name.endswith(".toml"):
        return sdlcs.load_system(name), sdlcs.load_task(name)
    p = sdlcs.get_preset(name)
    return p.system, p.task


def _kv(text: str) -> dict[str, int]:
    out = {}
    for item in (text or "").split(","):
        if "=" in item:
            k, v = item.split("=", 1)
            out[k.strip()] = int(v)
    return out


def seed_of(root: int, name: str, di: int) -> np.random.SeedSequence:
    # every controller of one (system, Δ) sees the same episodes (common random numbers)
    return np.random.SeedSequence(root, spawn_key=(list(map(key_of, SYSTEMS)).index(key_of(name)), di))


def part_closedloop(name: str, di: int, delta: float, ctrl: str, a: argparse.Namespace,
                    cache: dict[str, Any]) -> dict[str, Any]:
    system, task = load(name)
    task = task.with_delta(delta)
    k = key_of(name)
    n = _kv(a.episodes).get(k, EPISODES[k])
    if a.quick:
        n = min(n, 20)
    ck = f"{k}/{delta}"
    if ck not in cache:
        cache[ck] = {"open": sdlcs.solve(system, task)}
    t0 = time.perf_counter()
    kw: dict[str, Any] = {}
    if ctrl == "certified":
        if "certified" not in cache[ck]:
            from sdlcs.control.certify import certify

            cache[ck]["certified"] = certify(system, task, samples=a.cert_samples, tune_samples=a.tune_samples,
                                             seed=seed_of(a.seed, name, di).spawn(1)[0],
                                             initial=cache[ck]["open"], jobs=a.jobs).plan
        kw["certified"] = cache[ck]["certified"]
    load0 = os.getloadavg()[0]
    controller, budget, contact = variant(ctrl)
    r = closed_loop(system, task, controller=controller, budget=budget, samples=n, seed=seed_of(a.seed, name, di),
                    deadline=DT[k], open_loop=cache[ck]["open"], jobs=a.jobs, contact=contact, **kw)
    sm = r.summary()
    lat = r.latency.ravel()
    hist, _ = np.histogram(np.clip(lat, BINS[0], BINS[-1]), bins=BINS)
    row = {kk: v for kk, v in sm.items() if not isinstance(v, dict)}
    row.update(paths=sm["paths"], latency_hist=hist.tolist(), wall=time.perf_counter() - t0,
               load_before=load0, load_after=os.getloadavg()[0],
               plan_objective=float(kw["certified"].objective) if ctrl == "certified" else
               float(cache[ck]["open"].objective),
               traj_sample=np.round(r.trajectories[:30], 6).tolist(),
               violating_sample=[bool(b) for b in _bad(r, task)[:30]])
    return row


class NominalPlant(LCSPlant):
    """The exact LCP with the nominal parameters and no noise: every episode's draws are ignored.

    With this plant the closed loop's extra cost over its first plan is model error alone
    (the plans' ε-relaxed contact against the exact LCP), not the noise.
    """

    def reset(self, x0: np.ndarray, sample: Any) -> np.ndarray:
        quiet = dataclasses.replace(sample, C=None, F=None, h=np.asarray(self.system.h, float).copy(),
                                    w=np.zeros_like(sample.w), v=None if sample.v is None else np.zeros_like(sample.v))
        return super().reset(x0, quiet)


#: Episodes per controller in part ``nominal`` (all alike: the plant is deterministic, only the
#: first plan's solve and the background MIQPs could differ).
NOMINAL_EPISODES = 5


def part_nominal(name: str, a: argparse.Namespace) -> dict[str, Any]:
    """The closed loop against the noise-free nominal plant (:class:`NominalPlant`), at the first goal Δ.

    Rows: the paper's plan and the shrinking and receding MPC on it; and the deterministic
    twin (margins 0) with the task's ε and with ε = :data:`EXACT_EPS` (exact contact at the
    mean), each its open-loop plan against its shrinking closed loop.
    """
    system, task = load(name)
    k = key_of(name)
    d = DELTAS[k][0]
    task = task.with_delta(d)
    seed = seed_of(a.seed, name, 0)
    out: dict[str, Any] = {"delta": d, "episodes": NOMINAL_EPISODES}
    plan = sdlcs.solve(system, task)
    out["plan"] = float(plan.objective)
    for ctrl in ("shrinking", "mpc", "shrinking-relaxed", "mpc-exact"):
        controller, _, contact = variant(ctrl)
        r = closed_loop(system, task, controller=controller, samples=NOMINAL_EPISODES, seed=seed, deadline=DT[k],
                        open_loop=plan, plant=NominalPlant, jobs=1, keep=False, contact=contact)
        sm = r.summary()
        out[ctrl] = {"cost": sm["cost_mean"], "cost_std": sm["cost_std"], "violation_rate": sm["violation_rate"],
                     "slack_steps": sm["slack_steps"]}
    for label, eps in (("deterministic", float(task.eps)), ("deterministic-exact", EXACT_EPS)):
        tk = task.replace(eps=eps)
        try:
            det = sdlcs.solve(system, tk, method="deterministic")
            # the twin's own ε in its re-plans too: its plan against its own closed loop
            r = closed_loop(system, tk, controller="shrinking", method="deterministic", samples=NOMINAL_EPISODES,
                            seed=seed, deadline=DT[k], open_loop=det, plant=NominalPlant, jobs=1, keep=False,
                            contact="relaxed")
            sm = r.summary()
            out[label] = {"eps": eps, "plan": float(det.objective), "shrinking": sm["cost_mean"],
                          "violation_rate": sm["violation_rate"], "slack_steps": sm["slack_steps"]}
        except sdlcs.SdlcsError as exc:
            out[label] = {"eps": eps, "error": f"{type(exc).__name__}: {exc}"}
    return out


def nominal_table(res: dict[str, Any]) -> list[str]:
    keys = [k for k in res if k.startswith("nominal/")]
    if not keys:
        return ["(not measured: `python benchmarks/mpc.py --parts nominal`)"]
    rows = ["| system | Δ | paper's plan | shrinking (exact contact) | receding (relaxed contact) "
            "| shrinking, relaxed contact | receding, exact contact | certified plan "
            "| deterministic twin (task's ε): plan / shrinking | deterministic twin, ε = 1e-6: plan / shrinking |",
            "|---|---|---|---|---|---|---|---|---|---|"]

    def cl(x: dict[str, Any], c: str) -> str:
        return f"{x[c]['cost']:.5g}" if c in x else "—"


    def det(x: dict[str, Any]) -> str:
        if "error" in x:
            return "no plan"
        return f"{x['plan']:.5g} / {x['shrinking']:.5g}"

    for k in keys:
        x = res[k]
        name = k.split("/", 1)[1]
        cert = res.get(f"closedloop/{name}/{x['delta']}/certified", {}).get("plan_objective")
        cert_s = "—" if cert is None else f"{cert:.5g}"
        rows.append(f"| {name} | {x['delta']:g} | {x['plan']:.5g} | {cl(x, 'shrinking')} | {cl(x, 'mpc')} "
                    f"| {cl(x, 'shrinking-relaxed')} | {cl(x, 'mpc-exact')} | {cert_s} "
                    f"| {det(x['deterministic'])} (ε = {x['deterministic']['eps']:g}) | {det(x['deterministic-exact'])} |")
    return rows


def _bad(r: Any, task: Any) -> np.ndarray:
    ineq = task.inequalities()
    with np.errstate(invalid="ignore"):
        vals = np.einsum("slj,lj->sl", np.nan_to_num(r.trajectories[:, ineq.k]), ineq.a)
    return (vals > ineq.b + 1e-9 * np.maximum(1, np.abs(ineq.b))).any(axis=1)


def part_background(a: argparse.Namespace) -> dict[str, Any]:
    """Latency of fixed-mode QPs in the main thread while SCIP runs in a thread or a process."""
    from sdlcs.control.mpc import MPC, background_solve

    p = sdlcs.get_preset("dual_manipulators")
    system, task = p.system, p.task.with_delta(0.3)
    ctrl = MPC(system, task, background=None)
    ctrl.reset()
    st = ctrl._stage(0)
    z = ctrl._cur.z
    spec = {**ctrl._spec, "settings": sdlcs.SolverSettings(time_limit=4.0)}

    def ticks(seconds: float) -> list[float]:
        out, t_end = [], time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            t0 = time.perf_counter()
            st.qp.solve(task.x0, z)
            out.append(time.perf_counter() - t0)
        return out

    res: dict[str, Any] = {"alone": ticks(3.0)}
    th = threading.Thread(target=background_solve, args=(spec, 0, task.x0))
    th.start()
    res["thread"] = ticks(3.0)
    th.join()
    import multiprocessing as mp

    pr = mp.get_context("fork").Process(target=background_solve, args=(spec, 0, task.x0))
    pr.start()
    res["process"] = ticks(3.0)
    pr.join()
    return {k: {"n": len(v), "p50": float(np.median(v)), "p99": float(np.quantile(v, 0.99)), "max": float(max(v))}
            for k, v in res.items()}


# ------------------------------------------------------------------------------------
# docs
# ------------------------------------------------------------------------------------
def _ms(v: float | None) -> str:
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{1e3 * v:.3g} ms"


def goals_table(res: dict[str, Any]) -> list[str]:
    rows = ["| system | Δ | controller | episodes | latency p50 | p99 | max | CPU p50 / p99 | deadline misses | "
            "exact violation [95 % CI] | CI upper ≤ Δ | mean cost (plan cost) | slack steps | "
            "decided rows past their bound | unverified | paths | run time |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key in sorted((k_ for k_ in res if k_.startswith("closedloop/")), key=_order):
        r = res[key]
        k = key.split("/")[1]
        g50, g99 = GOALS[k] or (np.inf, np.inf)
        lat_note = ""
        label = key.split("/")[3]
        if r["controller"] in MPC_FAMILY:
            miss50 = "" if r["latency_p50"] <= g50 else " (goal ≤ " + _ms(g50) + ": not met)"
            miss99 = "" if r["latency_p99"] <= g99 else " (goal ≤ " + _ms(g99) + ": not met)"
        else:
            miss50 = miss99 = ""
        paths = ", ".join(f"{p} {c}" for p, c in r["paths"].items() if c)
        rows.append(f"| {k} | {r['delta']:g} | {label} | {r['episodes']} | {_ms(r['latency_p50'])}{miss50} "
                    f"| {_ms(r['latency_p99'])}{miss99} | {_ms(r['latency_max'])}{lat_note} | "
                    f"{_ms(r.get('cpu_p50'))} / {_ms(r.get('cpu_p99'))} | {r['deadline_misses']} | "
                    f"{r['violation_rate']:.4g} [{r['ci_low']:.3g}, {r['ci_high']:.3g}] | "
                    f"{'yes' if r['ci_high'] <= r['delta'] else 'not met'} | {r['cost_mean']:.5g} "
                    f"({r['plan_objective']:.5g}) | {r['slack_steps']} | {_decided(r)} | {r['unverified_steps']} | {paths} | "
                    f"{r['wall']:.0f} s (load {r['load_before']:.1f}) |")
    return rows


def _decided(r: dict[str, Any]) -> str:
    """Steps with a decided row past its bound (rows measured before decided rows were left out: "-")."""
    return str(r["decided_steps"]) if "decided_steps" in r else "-"


def _order(key: str) -> tuple:
    _, k, d, c = key.split("/")
    return ([key_of(s) for s in SYSTEMS].index(k), -float(d), CONTROLLERS.index(c) if c in CONTROLLERS else 9)


def verdicts(res: dict[str, Any]) -> list[str]:
    out = []
    for k in [key_of(s) for s in SYSTEMS]:
        for d in DELTAS[k]:
            c = res.get(f"closedloop/{k}/{d}/certified")
            for ctrl in ("mpc", "shrinking", "mpc-exact", "shrinking-relaxed"):
                m = res.get(f"closedloop/{k}/{d}/{ctrl}")
                if m is None and ctrl not in ("mpc", "shrinking"):
                    continue
                if m is None:
                    out.append(f"- {k}, Δ = {d:g}, {ctrl}: not measured.")
                    continue
                g50, g99 = GOALS[k] or (None, None)
                ok = lambda b: "met" if b else "not met"  # noqa: E731
                goal = lambda v, g: "no goal" if g is None else f"{ok(v <= g)}, goal ≤ {_ms(g)}"  # noqa: E731
                parts = [f"p50 {_ms(m['latency_p50'])} ({goal(m['latency_p50'], g50)})",
                         f"p99 {_ms(m['latency_p99'])} ({goal(m['latency_p99'], g99)})",
                         f"max {_ms(m['latency_max'])} with {m['deadline_misses']} misses "
                         f"({ok(m['deadline_misses'] == 0 and m['latency_max'] < DT[k])})",
                         f"{m['episodes']} episodes ({ok(m['episodes'] >= EPISODES[k])}, goal ≥ {EPISODES[k]})",
                         f"violation CI upper {m['ci_high']:.3g} ({ok(m['ci_high'] <= d)}, goal ≤ Δ)"]
                if c is not None:
                    parts.append(f"mean cost {m['cost_mean']:.5g} vs certified plan {c['plan_objective']:.5g} "
                                 f"({ok(m['cost_mean'] <= c['plan_objective'])})")
                if k == "soft_landing":
                    parts.append(f"{m['slack_steps']} slack steps ({ok(m['slack_steps'] == 0)}; "
                                 f"{_decided(m)} steps with a decided row past its bound)")
                if k == "dual_manipulators":
                    per200 = m["wall"] * EPISODES[k] / max(m["episodes"], 1)
                    parts.append(f"run time {m['wall']:.0f} s for {m['episodes']} episodes, about {per200:.0f} s for "
                                 f"{EPISODES[k]} ({ok(per200 <= 600 and m['episodes'] >= EPISODES[k])}, goal "
                                 f"{EPISODES[k]} in ≤ 600 s)")
                out.append(f"- **{k}, Δ = {d:g}, {ctrl}**: " + "; ".join(parts) + ".")
            fu = res.get(f"closedloop/{k}/{d}/mpc-full")
            if fu is not None:
                out.append(f"- {k}, Δ = {d:g}, mpc with budget \"full\": violation {fu['violation_rate']:.3g} "
                           f"[{fu['ci_low']:.3g}, {fu['ci_high']:.3g}], cost {fu['cost_mean']:.5g} (no guarantee).")
    return out


def qp_table(path: Path) -> list[str]:
    if not path.exists():
        return ["(not measured: run `python benchmarks/qp_solvers.py`)"]
    data = json.loads(path.read_text())
    m = data.get("machine", {})
    rows = [f"Measured by `python benchmarks/qp_solvers.py` on {m.get('cpu', '?')}, {m.get('cores', '?')} cores, "
            f"load average {data.get('load_average', ['?'])[0]:.2f} during the run (the times are not final; the "
            "iterations are machine-independent).", "",
            "| system | backend | QPs | variables | median | p99 | max | iterations (median) | verdict agrees | "
            "max rel. objective diff |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        rows.append(f"| {r['system']} | {r['backend']} | {r['qps']} | {r['n_variables']} | {_ms(r['median'])} | "
                    f"{_ms(r['p99'])} | {_ms(r['max'])} | {r['iterations_median']:.0f} | "
                    f"{100 * r['verdict_agreement']:.1f} % | {r['max_rel_objective_diff']:.1e} |")
    return rows


def figures(res: dict[str, Any], docs: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    for k in [key_of(s) for s in SYSTEMS]:
        d = DELTAS[k][0]
        pts = [(c, res.get(f"closedloop/{k}/{d}/{c}")) for c in ("mpc", "shrinking", "deterministic")]
        pts = [(c, r) for c, r in pts if r is not None]
        if not pts:
            continue
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.6))
        centers = np.sqrt(BINS[:-1] * BINS[1:]) * 1e3
        for c, r in pts:
            ax1.step(centers, r["latency_hist"], where="mid", label=f"{c} ({r['steps']} steps)")
        ax1.axvline(1e3 * DT[k], color="k", ls="--", label=f"deadline {1e3 * DT[k]:g} ms")
        ax1.set_xscale("log")
        ax1.set_xlabel("step latency (ms)")
        ax1.set_ylabel("steps")
        ax1.legend(fontsize=8)
        ax1.set_title(f"{k}, Δ = {d:g}: latency")
        r = dict(pts)["mpc"] if "mpc" in dict(pts) else pts[0][1]
        X = np.array(r["traj_sample"], float)
        system, task = load(next(s for s in SYSTEMS if key_of(s) == k))
        ineq = task.inequalities()
        j = int(np.flatnonzero(ineq.a[0])[0])
        for e in range(X.shape[0]):
            ax2.plot(X[e, :, j], color="tab:red" if r["violating_sample"][e] else "tab:blue", lw=0.7, alpha=0.6)
        for a_, b_, kk in zip(ineq.a, ineq.b, ineq.k):
            nz = np.flatnonzero(a_)
            if nz.size == 1 and nz[0] == j:
                ax2.plot([kk], [b_ / a_[j]], marker="_", color="k", ms=9, mew=1.6)
        ax2.set_xlabel("step k")
        ax2.set_ylabel(system.state_names[j] if system.state_names else f"x{j + 1}")
        ax2.set_title(f"{len(X)} MPC episodes (red: violating), bounds in black", fontsize=9)
        fig.tight_layout()
        name = f"mpc-{k}.png"
        fig.savefig(docs.parent / name, dpi=110)
        plt.close(fig)
        out.append(f"![{k}]({name})")
    return out


def write_docs(res: dict[str, Any], machine: dict[str, Any], docs: Path, qp_json: Path) -> None:
    tmpl = (Path(__file__).with_name("mpc_page.md")).read_text(encoding="utf-8")
    bg = res.get("background/dual_manipulators")
    bg_rows = ["(not measured: `python benchmarks/mpc.py --parts background`)"] if bg is None else [
        "| where SCIP runs | QPs in the main thread | p50 | p99 | max |", "|---|---|---|---|---|",
        *[f"| {k} | {v['n']} | {_ms(v['p50'])} | {_ms(v['p99'])} | {_ms(v['max'])} |" for k, v in bg.items()]]
    page = (tmpl.replace("{{GOALS}}", "\n".join(goals_table(res)))
            .replace("{{VERDICTS}}", "\n".join(verdicts(res)))
            .replace("{{QP}}", "\n".join(qp_table(qp_json)))
            .replace("{{BACKGROUND}}", "\n".join(bg_rows))
            .replace("{{NOMINAL}}", "\n".join(nominal_table(res)))
            .replace("{{FIGURES}}", "\n".join(figures(res, docs)))
            .replace("{{MACHINE}}", f"{machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, Python "
                                    f"{machine.get('python', '?')}, sdlcs {machine.get('sdlcs', '?')}, "
                                    f"{machine.get('date', '')}"))
    docs.write_text(page, encoding="utf-8")
    print(f"wrote {docs}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="closedloop,nominal,background")
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--deltas", help="comma-separated Δ for every system (default: the goals' Δ per system)")
    ap.add_argument("--episodes", default="", help="per system, e.g. cartpole=1000,dual_manipulators=200")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--cert-samples", dest="cert_samples", type=int, default=100_000)
    ap.add_argument("--tune-samples", dest="tune_samples", type=int, default=10_000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--quick", action="store_true", help="20 episodes per point")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--out", default="benchmarks/results/mpc.json")
    ap.add_argument("--docs", default="docs/mpc.md")
    ap.add_argument("--qp-json", dest="qp_json", default="benchmarks/results/qp_solvers.json")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    stored = json.loads(out.read_text()) if out.exists() else {}
    res: dict[str, Any] = stored.get("results", {})
    machine = stored.get("machine", machine_info())
    if not a.docs_only:
        cache: dict[str, Any] = {}
        parts = [p.strip() for p in a.parts.split(",") if p.strip()]
        for name in [s.strip() for s in a.systems.split(",") if s.strip()]:
            k = key_of(name)
            deltas = [float(v) for v in a.deltas.split(",")] if a.deltas else DELTAS[k]
            for di, d in enumerate(deltas):
                for c in [c.strip() for c in a.controllers.split(",") if c.strip()]:
                    key = f"closedloop/{k}/{d}/{c}"
                    if "closedloop" not in parts or (key in res and not a.force):
                        continue
                    print(f"{key} ...", file=sys.stderr, flush=True)
                    res[key] = part_closedloop(name, di, d, c, a, cache)
                    r = res[key]
                    print(f"  viol {r['violation_rate']:.4g} [{r['ci_low']:.3g}, {r['ci_high']:.3g}], cost "
                          f"{r['cost_mean']:.5g}, p50 {_ms(r['latency_p50'])}, p99 {_ms(r['latency_p99'])}, max "
                          f"{_ms(r['latency_max'])}, misses {r['deadline_misses']}, slack {r['slack_steps']}, "
                          f"{r['wall']:.0f} s, load {r['load_before']:.1f}", file=sys.stderr, flush=True)
                    write_json(out, {"config": {k_: v for k_, v in vars(a).items()}, "results": res})
        if "nominal" in parts:
            for name in [s_.strip() for s_ in a.systems.split(",") if s_.strip()]:
                key = f"nominal/{key_of(name)}"
                if key in res and not a.force:
                    continue
                print(f"{key} ...", file=sys.stderr, flush=True)
                res[key] = part_nominal(name, a)
                write_json(out, {"config": vars(a), "results": res})
        if "background" in parts and ("background/dual_manipulators" not in res or a.force):
            res["background/dual_manipulators"] = part_background(a)
            write_json(out, {"config": vars(a), "results": res})
        machine = machine_info()
    write_docs(res, machine, Path(a.docs), Path(a.qp_json))
    return 0


if __name__ == "__main__":
    sys.exit(main())
