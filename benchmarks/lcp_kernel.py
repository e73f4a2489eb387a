"""Throughput of :mod:`sdlcs.evaluation.lcp` (LCP solves per second, one core) for the evaluator's shapes.

Run ``python benchmarks/lcp_kernel.py [--samples S] [--repeat R]``; it prints one JSON
document with the machine (platform, CPU count, numba/numpy versions) and, per case, the
best-of-R solves/s of :func:`sdlcs.evaluation.lcp.solve_lcp_batch` end to end (validation, kernel,
result arrays).  numba kernels are single-threaded, so this is single-core throughput.

Cases
-----
``n2_cartpole``      F = [[0.1, 0.02], [0.02, 0.1]] (P-matrix), q = wall gaps, ~30 % contact
``n3_sliding_box``   F = [[0,-1,-1],[1,1,-1],[1,-1,1]] (not P), q = [0.981, v, -v] with
                     D/E terms v = vel + dt*u, C = net friction row; full enumeration
``n5_p``             5 coupled soft contacts, symmetric positive definite F
``n5_nonp``          sliding box + 2 soft contacts, coupled (not P): full enumeration
Variants: ``_warm`` (warm basis from the previous time step), ``_perF`` (per-sample F with
sampled entries), ``_lemke`` (method="lemke") and ``_numpy`` (a vectorised NumPy
enumeration with the same precomputed inverses -- the baseline the numba kernels replace).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any, Callable

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # single core, also for the NumPy baseline

import numba  # noqa: E402
import numpy as np  # noqa: E402

from sdlcs.evaluation.lcp import solve_lcp_batch  # noqa: E402

BOX = np.array([[0.0, -1.0, -1.0], [1.0, 1.0, -1.0], [1.0, -1.0, 1.0]])


def _cases(S: int, rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]]:
    out: dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]] = {}
    # n = 2: cartpole between two soft walls; q_i = gap to wall i (+ D x + E u + h)
    F2 = np.array([[0.1, 0.02], [0.02, 0.1]])
    x = rng.normal(0.0, 0.12, S)
    q2 = np.stack([0.1 - x, 0.1 + x], axis=1) + rng.normal(0.0, 0.01, (S, 2))
    out["n2_cartpole"] = (F2, q2, {})
    # n = 3: sliding box (gamma, lambda_t+, lambda_t-); q = h + D x + E u
    vel = rng.normal(0.0, 1.0, S)
    u = rng.normal(0.0, 1.0, S)
    D = np.array([[0.0], [1.0], [-1.0]])
    E = np.array([[0.0], [0.1], [-0.1]])
    h = np.array([0.981, 0.0, 0.0])
    q3 = h + vel[:, None] * D[:, 0] + u[:, None] * E[:, 0]
    out["n3_sliding_box"] = (BOX, q3, {"C": np.array([[0.0, 1.0, -1.0]])})
    # n = 5, P-matrix: 5 soft contacts with coupling
    L = np.eye(5) + 0.3 * np.tril(rng.normal(size=(5, 5)), -1)
    F5 = 0.05 * (L @ L.T) + 0.05 * np.eye(5)
    q5 = 0.05 + rng.normal(0.0, 0.08, (S, 5))
    out["n5_p"] = (F5, q5, {})
    # n = 5, not P: sliding box + two soft contacts, coupled
    F5n = np.zeros((5, 5))
    F5n[:3, :3] = BOX
    F5n[3:, 3:] = [[0.1, 0.02], [0.02, 0.1]]
    F5n[1, 3] = F5n[2, 4] = 0.05
    F5n[3, 1] = F5n[4, 2] = 0.05
    v5 = rng.normal(0.0, 1.0, S)
    q5n = np.column_stack([np.full(S, 0.981), v5, -v5, 0.05 + rng.normal(0, 0.08, S), 0.05 + rng.normal(0, 0.08, S)])
    out["n5_nonp"] = (F5n, q5n, {"C": np.array([[0.0, 1, -1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]])})
    return out


def _numpy_enum(F: np.ndarray, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Vectorised NumPy enumeration (first certified basis per sample), for comparison."""
    S, n = q.shape
    lam_out = np.full((S, n), np.nan)
    todo = np.ones(S, bool)
    for b in range(1 << n):
        B = [i for i in range(n) if (b >> i) & 1]
        lam = np.zeros((S, n))
        if B:
            FBB = F[np.ix_(B, B)]
            if abs(np.linalg.det(FBB)) < 1e-12:
                continue
            lam[:, B] = -q[:, B] @ np.linalg.inv(FBB).T
        w = q + lam @ F.T
        ok = todo & (lam.min(axis=1) >= -tol) & (w.min(axis=1) >= -tol)
        lam_out[ok] = np.maximum(lam[ok], 0.0)
        todo &= ~ok
    return lam_out


def _rate(fn: Callable[[], Any], S: int, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return S / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    S, R = args.samples, args.repeat
    rng = np.random.default_rng(0)
    cases = _cases(S, rng)
    for F, q, kw in cases.values():  # compile / load the cached kernels outside the timing
        solve_lcp_batch(F, q[:10], **kw)
        solve_lcp_batch(F, q[:10], method="lemke")
    results: dict[str, Any] = {}
    for name, (F, q, kw) in cases.items():
        res = solve_lcp_batch(F, q, **kw)
        entry: dict[str, Any] = {
            "n": int(q.shape[1]),
            "solves_per_s": _rate(lambda: solve_lcp_batch(F, q, **kw), S, R),
            "counts": res.counts(),
        }
        # warm start from the "previous time step": the basis of a slightly different q
        prev = solve_lcp_batch(F, q + rng.normal(0.0, 0.005, q.shape), **kw).basis
        entry["warm_solves_per_s"] = _rate(lambda: solve_lcp_batch(F, q, warm=prev, **kw), S, R)
        # per-sample F: 2 % relative noise on the nonzero entries
        Fs = F[None] * (1.0 + 0.02 * rng.normal(size=(S,) + F.shape))
        entry["perF_solves_per_s"] = _rate(lambda: solve_lcp_batch(Fs, q, **kw), S, R)
        entry["lemke_solves_per_s"] = _rate(lambda: solve_lcp_batch(F, q, method="lemke"), S, max(1, R // 2))
        Sn = min(S, 50_000)
        entry["numpy_enum_solves_per_s"] = _rate(lambda: _numpy_enum(F, q[:Sn]), Sn, max(1, R // 2))
        results[name] = entry
    report = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "numba": numba.__version__,
            "threads_used": 1,
        },
        "samples_per_call": S,
        "repeat": R,
        "targets_solves_per_s": {"n2": 1e6, "n3": 3e5, "n5": 1e5},
        "results": results,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
