"""Which QP backend answers the MPC's fixed-mode QPs fastest (the choice of DEFAULT_QP_BACKEND).

Usage::

    python benchmarks/qp_solvers.py [--systems cartpole,sliding_box,dual_manipulators,examples/soft_landing.toml]
                                    [--episodes 3] [--repeat 3] [--out benchmarks/results/qp_solvers.json]

The QPs are the ones the controller solves: its default receding-horizon closed loop
(``sdlcs.MPC``, no deadline, the model's process noise) records every (window, measured state,
mode sequence) it tries; each backend then re-solves the same sequence in the same order,
one workspace per window, as the controller would (set up once, vectors updated).  The
reference is the old path: the whole sparse MIQP with its binaries fixed on HiGHS
(``FixedModeQP``).  Reported per system and backend: median, p99 and max seconds per solve
(right-hand sides, backend and reconstruction of the full point), median iterations,
the share of QPs on which its verdict (optimal / not) matches the majority of the
backends, and the largest relative objective difference to the majority's optimal ones.
One thread (BLAS held to one thread).  Write ``uptime``'s load next to any time you quote:
the JSON records it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import sdlcs
from sdlcs.control.mpc import MPC
from sdlcs.evaluation.step import lcs_step
from sdlcs.io.machine import write_json
from sdlcs.solvers.condensed import QP_BACKENDS, CondensedQP, qp_backend_available
from sdlcs.solvers.modesearch import FixedModeQP

DELTA = {"cartpole": 0.1, "sliding_box": 0.1, "dual_manipulators": 0.3}


def load(name: str) -> tuple[Any, Any]:
    if name.endswith(".toml"):
        return sdlcs.load_system(name), sdlcs.load_task(name)
    p = sdlcs.get_preset(name)
    return p.system, p.task.with_delta(DELTA.get(name, p.task.delta))


def record(system: Any, task: Any, episodes: int, seed: int) -> tuple[MPC, list[tuple[int, np.ndarray, np.ndarray]]]:
    """Run the controller and record every QP it solves (window key, state, modes)."""
    ctrl = MPC(system, task, background=None)
    seen: list[tuple[int, np.ndarray, np.ndarray]] = []
    rng = np.random.default_rng(seed)
    sd = np.sqrt(np.maximum(np.diag(system.W), 0.0))
    for _ in range(episodes):
        ctrl.reset()
        x = task.x0.copy()
        for t in range(task.N):
            st = ctrl._stage(t)
            orig = st.qp.solve

            def spy(x0, z, *, time_limit=None, _st=st, _orig=orig):
                seen.append((_st.key, np.array(x0, float), np.round(np.asarray(z, float)).reshape(_st.H, -1)))
                return _orig(x0, z, time_limit=time_limit)

            st.qp.solve = spy
            r = ctrl.step(x)
            st.qp.solve = orig
            x = lcs_step(system, x[None], r.u, w=(rng.standard_normal(system.nx) * sd)[None]).x[0]
    return ctrl, seen


def measure(ctrl: MPC, seen: list, backend: str, repeat: int) -> dict[str, Any]:
    times, iters, verdict, objs = [], [], [], []
    for _ in range(repeat):
        qps: dict[int, Any] = {}
        times_r, iters_r, verdict_r, objs_r = [], [], [], []
        for key, x0, z in seen:
            st = ctrl._stages[key]
            prob = st.compiled.problem
            if key not in qps:
                held = ~st.soft_columns           # as the controller: the terminal set's slacks free
                qps[key] = (FixedModeQP(_hard(prob, held)) if backend == "sparse-highs"
                            else CondensedQP(prob, backend, fixed={"slack": held},
                                             diag={"slack": ctrl._penalty()}))
            q = qps[key]
            t0 = time.perf_counter()
            if backend == "sparse-highs":
                v, _ = q.solve(x0, z)
                it = int(q.h.getInfo().qp_iteration_count)
            else:
                r = q.solve(x0, z)
                v, it = r.v, r.iterations
            times_r.append(time.perf_counter() - t0)
            iters_r.append(it)
            verdict_r.append(v is not None)
            objs_r.append(prob.objective(v) if v is not None else np.nan)
        times.append(times_r)
        iters, verdict, objs = iters_r, verdict_r, objs_r
    t = np.median(np.array(times), axis=0)          # per QP, the median over the repeats
    return {"times": t, "iterations": np.array(iters), "optimal": np.array(verdict), "objective": np.array(objs)}


def _hard(prob: Any, held: np.ndarray) -> Any:
    """The elastic model with the ``held`` slacks at 0 (the sparse reference solves the same QP)."""
    from dataclasses import replace

    lb, ub = prob.lb.copy(), prob.ub.copy()
    sl = np.arange(prob.n)[prob.layout["slack"].slice][held]
    lb[sl] = 0.0
    ub[sl] = 0.0
    return replace(prob, lb=lb, ub=ub)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--systems", default="cartpole,sliding_box,dual_manipulators,examples/soft_landing.toml")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/qp_solvers.json")
    a = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    backends = [b for b in QP_BACKENDS if qp_backend_available(b)] + ["sparse-highs"]
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):
        for name in [s.strip() for s in a.systems.split(",") if s.strip()]:
            system, task = load(name)
            ctrl, seen = record(system, task, a.episodes, a.seed)
            res = {b: measure(ctrl, seen, b, a.repeat) for b in backends}
            cond = [b for b in backends if b != "sparse-highs"]
            ok = np.array([res[b]["optimal"] for b in cond])
            majority = ok.sum(axis=0) * 2 > len(cond)
            ref = np.nanmedian(np.array([np.where(res[b]["optimal"], res[b]["objective"], np.nan) for b in cond]),
                               axis=0)
            for b in backends:
                r = res[b]
                agree = float(np.mean(r["optimal"] == majority))
                both = r["optimal"] & majority & np.isfinite(ref)
                err = float(np.max(np.abs(r["objective"][both] - ref[both]) / np.maximum(1.0, np.abs(ref[both])),
                                   initial=0.0))
                rows.append({"system": system.name, "backend": b, "qps": len(seen),
                             "n_variables": int(np.median([ctrl._stages[k].qp.nw for k, _, _ in seen])),
                             "median": float(np.median(r["times"])), "p99": float(np.quantile(r["times"], 0.99)),
                             "max": float(r["times"].max()), "iterations_median": float(np.median(r["iterations"])),
                             "verdict_agreement": agree, "max_rel_objective_diff": err,
                             "optimal_share": float(np.mean(r["optimal"]))})
                print(f"{system.name:<18} {b:<13} {len(seen):>5} QPs  median {1e3 * rows[-1]['median']:7.3f} ms  "
                      f"p99 {1e3 * rows[-1]['p99']:7.3f} ms  max {1e3 * rows[-1]['max']:7.3f} ms  "
                      f"iters {rows[-1]['iterations_median']:6.0f}  agree {agree:.3f}  obj diff {err:.1e}",
                      flush=True)
    load_avg = os.getloadavg()
    path = write_json(a.out, {"config": vars(a), "load_average": list(load_avg), "rows": rows})
    print(f"wrote {path} (load average {load_avg[0]:.2f})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
