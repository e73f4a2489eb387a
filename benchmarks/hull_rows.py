"""Round 12 of issue 18: the hull cuts with the canonical block factorisation against the SVD's.

Usage::

    python benchmarks/hull_rows.py [--out benchmarks/results/hull_rows.json]

Compiles every table, horizon and own case (default formulation) twice: with the current
``strengthen.block_input`` / ``ordered_product`` (round 12) and with round 11's lifting, an SVD
rank factorisation L_B = (U S) V' and the BLAS product ``a_s @ W``, swapped in for the run.
For each case it compares the inequality rows as sets (each row scaled by its largest
coefficient, rounded to 8 decimals) and checks on HiGHS that every row only one of the two
models has is implied by the other model's LP relaxation: the largest value of the row over
that relaxation, minus its right-hand side (at most 0 when implied).  The JSON and a Markdown
table next to it record the counts and the largest excess.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from scipy.optimize import linprog

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from sdlcs.api import compile as compile_  # noqa: E402
from sdlcs.formulations import strengthen  # noqa: E402
from sdlcs.io.machine import write_json  # noqa: E402

import solve_times  # noqa: E402


def svd_block_input(system: Any, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Round 11's factorisation: L_B = (U S) V' from an SVD, rank by singular values."""
    others = np.setdiff1d(np.arange(system.nc), B)
    L = np.hstack([system.D[B], system.E[B], system.F[np.ix_(B, others)]])
    U, S, Vt = np.linalg.svd(L, full_matrices=False)
    r = int((S > 1e-10 * max(S.max(initial=0.0), 1e-300)).sum())
    return U[:, :r] * S[:r], Vt[:r]


@contextmanager
def round11_lifting() -> Iterator[None]:
    """Swap round 11's factorisation and product into the compiler for the block."""
    saved = strengthen.block_input, strengthen.ordered_product
    strengthen.block_input = svd_block_input
    strengthen.ordered_product = lambda a, W: a @ W
    try:
        yield
    finally:
        strengthen.block_input, strengthen.ordered_product = saved


def _scaled_rows(A: Any, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[tuple[float, ...]]]:
    A = A.toarray()
    s = np.abs(A).max(axis=1)
    s[s == 0] = 1.0
    A, b = A / s[:, None], b / s
    return A, b, [tuple(np.round(np.r_[row, rhs], 8)) for row, rhs in zip(A, b)]


def _excess(rows: np.ndarray, rhs: np.ndarray, prob: Any) -> float:
    """The largest of max_{v in the LP relaxation of prob} row'v - rhs over the given rows."""
    worst = -np.inf
    bounds = list(zip(prob.lb, prob.ub))
    for a, c in zip(rows, rhs):
        res = linprog(-a, A_ub=prob.A_in, b_ub=prob.b_in, A_eq=prob.A_eq, b_eq=prob.b_eq, bounds=bounds,
                      method="highs")
        worst = max(worst, (-res.fun - c) if res.status == 0 else np.inf)
    return float(worst)


def compare(case: Any) -> dict[str, Any]:
    p, task, method = case.problem()
    new = compile_(p.system, task, method).problem
    with round11_lifting():
        old = compile_(p.system, task, method).problem
    An, bn, kn = _scaled_rows(new.A_in, new.b_in)
    Ao, bo, ko = _scaled_rows(old.A_in, old.b_in)
    set_n, set_o = set(kn), set(ko)
    only_old = [i for i, k in enumerate(ko) if k not in set_n]
    only_new = [i for i, k in enumerate(kn) if k not in set_o]
    return {"case": case.label, "rows_round11": int(old.A_in.shape[0]), "rows_round12": int(new.A_in.shape[0]),
            "only_round11": len(only_old), "only_round12": len(only_new),
            "excess_round11_rows_over_round12": _excess(Ao[only_old], bo[only_old], new) if only_old else None,
            "excess_round12_rows_over_round11": _excess(An[only_new], bn[only_new], old) if only_new else None,
            "bit_identical": bool(old.A_in.shape == new.A_in.shape and (old.A_in != new.A_in).nnz == 0
                                  and np.array_equal(old.b_in, new.b_in))}


def markdown(rows: list[dict[str, Any]]) -> str:
    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.1e}"

    out = ["# Hull rows: round 12's block factorisation against round 11's SVD", "",
           "Rows compared as sets (scaled by their largest coefficient, 8 decimals); *excess*: the largest "
           "value of a row that only one model has over the other model's LP relaxation, minus its "
           "right-hand side (<= 0: implied).", "",
           "| case | rows, round 11 | round 12 | only in round 11 | only in round 12 | excess of round 11's over "
           "round 12's relaxation | the reverse | bit-identical |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['case']} | {r['rows_round11']} | {r['rows_round12']} | {r['only_round11']} | "
                   f"{r['only_round12']} | {f(r['excess_round11_rows_over_round12'])} | "
                   f"{f(r['excess_round12_rows_over_round11'])} | {'yes' if r['bit_identical'] else 'no'} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "hull_rows.json"))
    args = ap.parse_args(argv)
    rows = []
    for case in solve_times.cases(["cartpole", "sliding_box", "dual_manipulators"], ["table", "horizon", "own"]):
        r = compare(case)
        print(f"{r['case']:34s} rows {r['rows_round11']} -> {r['rows_round12']}, only round 11 {r['only_round11']}, "
              f"only round 12 {r['only_round12']}, excess {r['excess_round11_rows_over_round12']}", file=sys.stderr)
        rows.append(r)
    out = write_json(args.out, {"benchmark": "hull_rows", "rows": rows})
    out.with_suffix(".md").write_text(markdown(rows), encoding="utf-8")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
