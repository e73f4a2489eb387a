"""The restart rule's polish of mode switches: scanned in plain order, or near the last move first;
or (``--compare ends``) with the horizon's last step counted as a switch or not.

Usage::

    python benchmarks/polish.py [--cases dual_manipulators=0.2,0.3,0.4,0.5;dual_manipulators@N=30=0.3;dual_manipulators@N=40=0.3]
                                [--seeds 0-4] [--out benchmarks/results/polish.json]
                                [--docs docs/solve_speed.md] [--docs-only]
    python benchmarks/polish.py --compare ends --cases "dual_manipulators=0.2,0.3,0.4,0.5,det;..."
                                [--out benchmarks/results/polish_ends.json]      # round 6 of issue 18

When the root gap is large, the default SCIP path restarts from the root's incumbent: the
model is compiled again with that point polished (``sdlcs.solvers.modesearch.polish_modes``,
first-improvement moves of its mode switches, one fixed-mode QP on HiGHS per neighbour) and
its cost as the cutoff of the bound LPs (docs/solve_speed.md).  The polish scans each
neighbourhood either in the order of ``mode_neighbors`` (``plain``, before) or with the flip
that carries the last move on first and the undo left out (``near``, the default); both with
the neighbourhood of round 3 (``ends=False``), as that comparison was measured.  With
``--compare ends`` the variants are ``inner`` (``ends=False``: a switch may move only inside
the horizon, as before round 6) and ``ends`` (the default since round 6: a phase that lasts to
the end of the horizon may also end a step earlier), both scanned near first; a case ``det``
is the deterministic twin.

For every case and SCIP seed, both variants run the whole solve (``sdlcs.solve``), interleaved,
with the polish of the restart forced to one order; each run records the wait, the nodes, the
polish's QPs and seconds, the polished cost and the objective.  The two polishes start from the
same root incumbent (the root does not depend on the polish), so their QP counts and costs
compare one to one.  The JSON holds the machine and the load; the table between the ``polish``
markers of docs/solve_speed.md is rewritten from it (``--docs-only``: without computing).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import sdlcs
import sdlcs.formulations.miqpcc as miqpcc
from sdlcs.errors import SdlcsError
from sdlcs.io.machine import machine_info, write_generated_table, write_json
from sdlcs.solvers.modesearch import polish_modes

#: The compared polishes (``--compare``): name -> keyword arguments of ``polish_modes``.
COMPARISONS: dict[str, dict[str, dict[str, Any]]] = {
    "order": {"plain": {"near_first": False, "ends": False}, "near": {"near_first": True, "ends": False}},
    "ends": {"inner": {"near_first": True, "ends": False}, "ends": {"near_first": True, "ends": True}},
}
MARKERS = {"order": ("<!-- polish:begin -->", "<!-- polish:end -->"),
           "ends": ("<!-- polish-ends:begin -->", "<!-- polish-ends:end -->")}
OUTS = {"order": "benchmarks/results/polish.json", "ends": "benchmarks/results/polish_ends.json"}
DEFAULT_CASES = "dual_manipulators=0.2,0.3,0.4,0.5;dual_manipulators@N=30=0.3;dual_manipulators@N=40=0.3"


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def _cases(text: str) -> list[tuple[str, dict[str, Any], float]]:
    out = []
    for item in text.split(";"):
        head, ds = item.rsplit("=", 1)
        name, *over = head.split("@")
        kw = {k: int(v) for k, v in (o.split("=") for o in over)}
        out += [(name, kw, None if d == "det" else float(d)) for d in ds.split(",")]
    return out


def run(name: str, overrides: dict[str, Any], delta: float | None, seed: int, variant: str,
        polish: dict[str, Any]) -> dict[str, Any]:
    """One whole solve with the restart's polish forced to ``polish`` (the keywords of ``variant``);
    ``delta`` None: the deterministic twin."""
    p = sdlcs.get_preset(name, **overrides)
    seen: list[dict[str, Any]] = []

    def forced(ref: Any, z: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        out = polish_modes(ref, z, **{**kw, **polish})
        seen.append({"qps": out[2], "seconds": time.perf_counter() - t0, "cost": out[1]})
        return out

    miqpcc.polish_modes = forced
    t0 = time.perf_counter()
    try:
        settings = sdlcs.SolverSettings(seed=seed, time_limit=60)
        plan = (sdlcs.solve(p.system, p.task, method="deterministic", settings=settings) if delta is None
                else sdlcs.solve(p.system, p.task.with_delta(delta), settings=settings))
    except SdlcsError as exc:   # no point within the limit: recorded, not a plan
        return {"seed": seed, "variant": variant, "wait": time.perf_counter() - t0, "nodes": -1,
                "status": type(exc).__name__, "objective": float("nan"), "polish": seen, "error": str(exc)[:300]}
    finally:
        miqpcc.polish_modes = polish_modes
    return {"seed": seed, "variant": variant, "wait": time.perf_counter() - t0, "nodes": int(plan.nodes),
            "status": plan.status, "objective": float(plan.objective), "polish": seen}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=DEFAULT_CASES)
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--compare", choices=sorted(COMPARISONS), default="order")
    ap.add_argument("--out", default=None, help="default: benchmarks/results/polish.json (order), polish_ends.json (ends)")
    ap.add_argument("--docs", default="docs/solve_speed.md")
    ap.add_argument("--docs-only", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out or OUTS[a.compare])
    if a.docs_only:
        write_docs(json.loads(out.read_text()), Path(a.docs), out)
        return 0
    seeds = _seeds(a.seeds)
    variants = COMPARISONS[a.compare]
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seeds": seeds,
                            "compare": a.compare, "variants": variants, "results": {}}
    for name, over, d in _cases(a.cases):
        first = next(iter(variants))
        run(name, over, d, seeds[0], first, variants[first])  # untimed: the process's one-time imports
        key = f"{name} " + ("det" if d is None else f"Δ={d:g}") + "".join(f" {k}={v}" for k, v in over.items())
        rows = []
        for seed in seeds:
            for variant, polish in variants.items():
                r = run(name, over, d, seed, variant, polish)
                rows.append(r)
                pq = sum(x["qps"] for x in r["polish"])
                print(f"  {key} seed {seed} {variant}: wait {r['wait']:.2f} s, {r['nodes']} nodes, polish {pq} QPs",
                      file=sys.stderr, flush=True)
        data["results"][key] = rows
        data["load_end"] = os.getloadavg()[0]
        write_json(out, data)
    write_docs(data, Path(a.docs), out)
    return 0


def _med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def table(data: dict[str, Any]) -> str:
    a, b = list(data.get("variants") or COMPARISONS["order"])
    lines = [f"| case | restarts | polish QPs, {a} → {b} (median; range) | polish s, {a} → {b} (median) "
             f"| same polished cost | polished cost lower with {b} | wait s, {a} → {b} (median; worst) "
             f"| nodes, {a} → {b} (median) | runs not optimal, {a} → {b} |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, rows in data["results"].items():
        by = {v: [r for r in rows if r["variant"] == v] for v in (a, b)}
        pol = {v: [x for r in by[v] for x in r["polish"]] for v in (a, b)}
        n_restart = sum(1 for r in by[b] if r["polish"])
        same = sum(1 for x, y in zip(pol[a], pol[b]) if abs(x["cost"] - y["cost"]) <= 1e-9 * max(1.0, abs(x["cost"])))
        lower = sum(1 for x, y in zip(pol[a], pol[b]) if y["cost"] < x["cost"] - 1e-9 * max(1.0, abs(x["cost"])))
        q = {v: [x["qps"] for x in pol[v]] for v in (a, b)}
        s = {v: [x["seconds"] for x in pol[v]] for v in (a, b)}
        w = {v: [r["wait"] for r in by[v]] for v in (a, b)}
        n = {v: [r["nodes"] for r in by[v] if r["nodes"] >= 0] for v in (a, b)}
        bad = {v: sum(1 for r in by[v] if r["status"] != "optimal") for v in (a, b)}
        rng = lambda xs: f"{min(xs)}-{max(xs)}" if xs else "—"  # noqa: E731
        lines.append(
            f"| {key} | {n_restart}/{len(by[b])} | {_med(q[a]):.0f} ({rng(q[a])}) → "
            f"{_med(q[b]):.0f} ({rng(q[b])}) | {_med(s[a]):.2f} → {_med(s[b]):.2f} | "
            f"{same}/{min(len(pol[a]), len(pol[b]))} | {lower} | {_med(w[a]):.2f} ({max(w[a]):.2f}) → "
            f"{_med(w[b]):.2f} ({max(w[b]):.2f}) | {_med(n[a]):.0f} → {_med(n[b]):.0f} | "
            f"{bad[a]} → {bad[b]} |")
    return "\n".join(lines)


def write_docs(data: dict[str, Any], path: Path, source: Path | None = None) -> None:
    """Rewrite the table between the markers of ``path`` (those of the run's comparison)."""
    compare = data.get("compare", "order")
    begin, end = MARKERS[compare]
    src = source.as_posix() if source is not None else OUTS[compare]
    write_generated_table(path, begin, end, script="benchmarks/polish.py" + (f" --compare {compare}" if compare != "order" else ""),
                          source=src, data=data, table=table(data), detail="both variants interleaved in one run")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
