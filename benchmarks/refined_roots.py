"""The restart's refined model of the dual at N = 40, solved with and without its negligible terms.

Usage::

    python benchmarks/refined_roots.py [--seed 1] [--solve-seeds 0-7] [--time-limit 30]
                                       [--out benchmarks/results/refined_roots.json]

The default solve of ``dual_manipulators`` (N = 40, Δ = 0.3) under SCIP seed ``--seed`` is
stopped where the restart rule would solve the refined model (the model compiled again with
the polished root incumbent as start and its cost as the cutoff of the bound LPs).  That
model is then solved under each of ``--solve-seeds``, twice: as SCIP reads it by default
(``clean``: the negligible terms dropped, ``sdlcs.solvers.miqp.drop_negligible_terms``) and
with every term kept (``raw``).  Each run records the bound after the root, the nodes, the
status and the seconds.  docs/solve_speed.md ("Round 3") quotes the JSON.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import sdlcs
from sdlcs.io.machine import machine_info, write_json
from sdlcs.solvers import scip as scip_backend


def refined_model(seed: int) -> Any:
    """The refined MIQP of the restart under ``seed`` (the solve is stopped before it)."""
    p = sdlcs.get_preset("dual_manipulators", N=40)
    seen: dict[str, Any] = {}
    real = scip_backend.ScipBackend._restarted

    def capture(self: Any, refined: Any, *args: Any) -> None:
        seen["problem"] = refined[0]
        return None                       # the caller then continues the original search

    scip_backend.ScipBackend._restarted = capture
    try:
        sdlcs.solve(p.system, p.task.with_delta(0.3), settings=sdlcs.SolverSettings(seed=seed, time_limit=5))
    except sdlcs.SdlcsError:
        pass                              # a stopped original search need not end in a plan
    finally:
        scip_backend.ScipBackend._restarted = real
    if "problem" not in seen:
        raise SystemExit(f"seed {seed}: the solve did not restart, so there is no refined model")
    return seen["problem"]


def solve(prob: Any, seed: int, time_limit: float, clean: bool) -> dict[str, Any]:
    real = scip_backend.drop_negligible_terms
    if not clean:
        scip_backend.drop_negligible_terms = lambda A, b, lb, ub: (A, b, {"dropped": 0, "max_relaxation": 0.0})
    try:
        settings = sdlcs.SolverSettings(seed=seed, time_limit=time_limit)
        model, _ = scip_backend.ScipBackend().build(prob, settings)
    finally:
        scip_backend.drop_negligible_terms = real
    model.setParam("limits/nodes", 1)
    scip_backend._optimize(model, settings)
    root_bound = float(model.getDualbound())
    model.setParam("limits/nodes", -1)
    scip_backend._optimize(model, settings)
    out = {"seed": seed, "variant": "clean" if clean else "raw", "root_bound": root_bound,
           "nodes": int(model.getNNodes()), "status": model.getStatus(), "seconds": float(model.getSolvingTime()),
           "primal": float(model.getPrimalbound()), "bound": float(model.getDualbound()),
           "dropped": model.data.get("negligible_terms", {}).get("dropped", 0)}
    model.freeProb()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--solve-seeds", default="0-7")
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--out", default="benchmarks/results/refined_roots.json")
    a = ap.parse_args(argv)
    lo, _, hi = a.solve_seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    prob = refined_model(a.seed)
    data: dict[str, Any] = {"machine": machine_info(), "load_start": os.getloadavg()[0], "seed": a.seed,
                            "time_limit": a.time_limit, "runs": []}
    for s in seeds:
        for clean in (False, True):
            r = solve(prob, s, a.time_limit, clean)
            data["runs"].append(r)
            print(f"  seed {s} {r['variant']}: root bound {r['root_bound']:.1f}, {r['nodes']} nodes, {r['status']}, "
                  f"{r['seconds']:.2f} s", file=sys.stderr, flush=True)
    data["load_end"] = os.getloadavg()[0]
    write_json(Path(a.out), data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
