"""Violation rates in Drake's simulator beside those of the exact LCP, for the Drake-built examples.

Usage::

    python benchmarks/drake_rates.py [--lcp-samples 10000] [--drake-samples 1000] [--seed 0] [--jobs 1]
    python benchmarks/drake_rates.py --docs-only      # rewrite the table in docs/drake.md from the JSON

For each case (a system file of ``examples/drake/``, a scheme, a Δ and a method) the plan is
solved once (SCIP, the project's default), then evaluated by the LCP Monte Carlo (exact and
ε-consistent replays, :func:`sdlcs.evaluate`) and in Drake's simulator
(:func:`sdlcs.drake.evaluate_drake`, with each solver the case names).  Writes
``benchmarks/results/drake_rates.json`` (with the machine) and the table between the
``drake-rates`` markers of ``docs/drake.md``; a gap is marked where the two exact-contact
intervals (LCP exact, Drake) do not overlap.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
JSON = ROOT / "benchmarks" / "results" / "drake_rates.json"
DOC = ROOT / "docs" / "drake.md"
START, END = "<!-- drake-rates:start -->", "<!-- drake-rates:end -->"

#: (label, file, scheme or None for the file's, method, Δ, Drake contact solvers)
CASES = [
    ("cartpole, paper's Euler", "cartpole.toml", None, "miqpcc", 0.1, ("tamsi",)),
    ("cartpole, Stewart-Trinkle", "cartpole.toml", "stewart-trinkle", "miqpcc", 0.1, ("tamsi",)),
    ("sliding box", "sliding_box.toml", None, "miqpcc", 0.1, ("tamsi", "sap")),
    ("two-finger box", "two_finger_box.toml", None, "miqpcc", 0.3, ("tamsi",)),
]


def run(args: argparse.Namespace) -> dict:
    import sdlcs
    from sdlcs.drake import build_system, evaluate_drake
    from sdlcs.io.files import load

    rows = []
    for label, fname, scheme, method, delta, solvers in CASES:
        prob = load(ROOT / "examples" / "drake" / fname)
        model = prob.drake if scheme is None else prob.drake.replace(scheme=scheme)
        system = prob.system if scheme is None else build_system(model).system.replace(W=prob.system.W,
                                                                                        V=prob.system.V)
        t0 = time.perf_counter()
        plan = sdlcs.solve(system, prob.task, delta=delta, method=method, time_limit=args.time_limit)
        solve_s = time.perf_counter() - t0
        row = {"case": label, "file": f"examples/drake/{fname}", "scheme": model.scheme, "method": method,
               "delta": delta, "status": plan.status, "gap": plan.gap, "nodes": plan.nodes, "solve_time": solve_s,
               "objective": plan.objective, "rates": {}}
        evs = {}
        for replay in ("exact", "eps-consistent"):
            evs[f"lcp {replay}"] = sdlcs.evaluate(plan, args.lcp_samples, seed=args.seed, replay=replay, jobs=args.jobs)
        for solver in solvers:
            evs[f"drake {solver}"] = evaluate_drake(plan, model.replace(contact_solver=solver), args.drake_samples,
                                                    seed=args.seed, jobs=args.jobs)
        for key, ev in evs.items():
            row["rates"][key] = {"rate": ev.rate, "ci": [ev.ci_low, ev.ci_high], "samples": ev.samples,
                                 "violations": ev.violations, "elapsed": ev.elapsed, "failed": ev.lcp_unsolved,
                                 "first_failure": {n: float(f) for n, f in zip(ev.inequality_names, ev.first_failure)
                                                   if f > 0}}
        row["nominal"] = nominal_rollouts(plan, model, evs["drake tamsi"])
        rows.append(row)
        print(f"{label:<28} " + "  ".join(f"{k} {v['rate']:.3f}" for k, v in row["rates"].items()), file=sys.stderr)
    return {"command": " ".join(sys.argv), "seed": args.seed, "lcp_samples": args.lcp_samples,
            "drake_samples": args.drake_samples, "drake_version": version("drake"), "rows": rows}


def nominal_rollouts(plan, model, ev_drake) -> dict:
    """Without noise and at the nominal parameters: the inequality that fails first most often in
    Drake, a'x at its step for the plan, the exact-LCP rollout and Drake (1 and 10 steps per plan step)."""
    import numpy as np

    from sdlcs.drake import DrakeSimulator
    from sdlcs.evaluation.step import lcs_step

    ineq = plan.task.inequalities()
    ff = np.asarray(ev_drake.first_failure if ev_drake.violations else np.zeros(len(ineq)))
    l = int(np.argmax(ff))
    a, k, b = ineq.a[l], int(ineq.k[l]), float(ineq.b[l])
    x = plan.task.x0[None]
    lcs = [x[0]]
    for j in range(plan.N):
        x = lcs_step(plan.system, x, plan.u[j]).x
        lcs.append(x[0])
    out = {"inequality": ineq.names[l], "bound": b, "plan": float(a @ plan.x[k]), "lcp_exact": float(a @ lcs[k])}
    for sub in (1, 10):
        sim = DrakeSimulator(model, substeps=sub)
        xs = [sim.reset(plan.task.x0)] + [sim.step(u) for u in plan.u]
        out[f"drake_{sub}"] = float(a @ xs[k])
    return out


def _cell(r: dict) -> str:
    return f"{r['rate']:.3f} [{r['ci'][0]:.3f}, {r['ci'][1]:.3f}]"


def table(payload: dict) -> str:
    """The Markdown table of the docs page, from the JSON."""
    lines = [f"LCP Monte Carlo: {payload['lcp_samples']:,} samples; Drake {payload['drake_version']}: "
             f"{payload['drake_samples']:,} samples; seed {payload['seed']}; 95% Clopper-Pearson intervals.", "",
             "| case | Δ | plan (SCIP) | LCP exact | LCP ε-consistent | Drake TAMSI | Drake SAP | exact LCP vs Drake |",
             "|---|---|---|---|---|---|---|---|"]
    for row in payload["rows"]:
        rt = row["rates"]
        ex, dr = rt["lcp exact"], rt["drake tamsi"]
        overlap = ex["ci"][0] <= dr["ci"][1] and dr["ci"][0] <= ex["ci"][1]
        verdict = "intervals overlap" if overlap else f"**gap** {dr['rate'] - ex['rate']:+.3f}"
        plan = f"{row['status']}, {row['nodes']} nodes"
        lines.append(f"| {row['case']} | {row['delta']:g} | {plan} | {_cell(ex)} | {_cell(rt['lcp eps-consistent'])} | "
                     f"{_cell(dr)} | {_cell(rt['drake sap']) if 'drake sap' in rt else '—'} | {verdict} |")
    lines += ["", "Without noise, at the nominal parameters, the inequality that fails first most often in Drake, "
                  "a'x at its step (a'x <= bound is met):", "",
              "| case | inequality | bound | plan x̄ | exact LCP | Drake, 1 step per plan step | Drake, 10 steps |",
              "|---|---|---|---|---|---|---|"]
    for row in payload["rows"]:
        n = row["nominal"]
        lines.append(f"| {row['case']} | `{n['inequality']}` | {n['bound']:.4g} | {n['plan']:.4g} | {n['lcp_exact']:.4g} | "
                     f"{n['drake_1']:.4g} | {n['drake_10']:.4g} |")
    m = payload.get("machine", {})
    lines += ["", f"Measured on {m.get('cpu', '?')}, {m.get('cores', '?')} cores, {m.get('date', '?')} "
                  f"(`{payload['command']}`; the JSON is `benchmarks/results/drake_rates.json`)."]
    return "\n".join(lines)


def write_docs(payload: dict) -> None:
    text = DOC.read_text(encoding="utf-8")
    if START not in text or END not in text:
        raise SystemExit(f"{DOC} lacks the markers {START} ... {END}")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    DOC.write_text(f"{head}{START}\n{table(payload)}\n{END}{tail}", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lcp-samples", type=int, default=10_000)
    ap.add_argument("--drake-samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=600.0, help="per solve (s)")
    ap.add_argument("--docs-only", action="store_true", help="rewrite the docs table from the JSON, compute nothing")
    args = ap.parse_args(argv)
    if args.docs_only:
        payload = json.loads(JSON.read_text(encoding="utf-8"))
    else:
        from sdlcs.io.machine import write_json

        payload = run(args)
        write_json(JSON, payload)
        payload = json.loads(JSON.read_text(encoding="utf-8"))
    write_docs(payload)
    print(f"wrote {DOC}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
