"""Violation rates of the MIQPCC plans at every tabulated Δ, both replays, 1000 and 100,000 samples.

Usage::

    python benchmarks/violation_rates.py [--samples 1000,100000] [--seed 0] [--out docs/montecarlo_rates.md]

Writes a Markdown table (the one in docs/montecarlo.md) and
benchmarks/results/violation_rates.json with the machine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import sdlcs
from sdlcs.io.machine import write_json
from sdlcs.evaluation.montecarlo import evaluate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", default="1000,100000")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--systems", default="cartpole,sliding_box,dual_manipulators")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "montecarlo_rates.md"))
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.samples.split(",")]
    rows = []
    for name in args.systems.split(","):
        p = sdlcs.get_preset(name)
        for d in p.table_deltas:
            plan = sdlcs.solve(p.system, p.task, delta=d)
            for replay in ("exact", "eps-consistent"):
                for n in sizes:
                    ev = evaluate(plan, n, seed=args.seed, replay=replay)
                    rows.append({"system": name, "delta": d, "replay": replay, "samples": n, "rate": ev.rate,
                                 "ci_low": ev.ci_low, "ci_high": ev.ci_high, "violations": ev.violations,
                                 "lcp_unsolved": ev.lcp_unsolved, "lcp_choices": ev.lcp_choices,
                                 "lcp_ambiguous": ev.lcp_ambiguous, "samples_per_second": ev.samples_per_second,
                                 "paper": p.paper_rates["miqpcc"][p.table_deltas.index(d)]})
                    print(f"{name:<18} Δ={d:<6g} {replay:<15} n={n:<7} rate={ev.rate:.4f} "
                          f"[{ev.ci_low:.4f}, {ev.ci_high:.4f}]", file=sys.stderr)
    lines = ["| system | Δ | paper (1000) | replay | rate, 1000 samples [95% CI] | rate, 100,000 samples [95% CI] | ≤ Δ at 100,000? | LCP unsolved / choices / differ in Cλ (100,000) |",
             "|---|---|---|---|---|---|---|---|"]
    for name in args.systems.split(","):
        for r in [r for r in rows if r["system"] == name and r["samples"] == sizes[0]]:
            big = next(b for b in rows if b["system"] == name and b["delta"] == r["delta"] and b["replay"] == r["replay"]
                       and b["samples"] == sizes[-1])
            ok = "yes (upper bound too)" if big["ci_high"] <= r["delta"] else ("yes (point)" if big["rate"] <= r["delta"] else "**no**")
            lines.append(f"| {name} | {r['delta']:g} | {r['paper']:.3f} | {r['replay']} | {r['rate']:.3f} "
                         f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] | {big['rate']:.4f} [{big['ci_low']:.4f}, "
                         f"{big['ci_high']:.4f}] | {ok} | {big['lcp_unsolved']} / {big['lcp_choices']} / "
                         f"{big['lcp_ambiguous']} |")
    md = "\n".join(lines) + "\n"
    Path(args.out).write_text(md, encoding="utf-8")
    write_json(Path(__file__).parent / "results" / "violation_rates.json",
               {"benchmark": "violation_rates", "seed": args.seed, "samples": sizes, "rows": rows})
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
