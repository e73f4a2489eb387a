"""Sweeps (sdlcs.control.sweep): every variant of the explicit table gives a row, end to end."""

from __future__ import annotations

import json
import math

import pytest

from sdlcs.cli import main
from sdlcs.control.sweep import VARIANTS, SweepPoint, read_table, run_point

SMALL = {
    "miqpcc": (),
    "certified": (("tune_samples", 300), ("max_iter", 2), ("max_certificates", 1)),
    "riskalloc": (("max_iter", 2),),
    "closed-loop": (("closed_loop_samples", 3),),
    "mode-aware": (("max_iter", 2),),
}


def test_the_table_lists_the_variants_without_imports_having_run():
    # nothing registers itself: the table is complete as soon as the module is imported
    assert set(VARIANTS) == {"certified", "riskalloc", "closed-loop", "mode-aware"}


@pytest.mark.parametrize("method", list(SMALL))
def test_every_variant_gives_a_row(method):
    row = run_point(SweepPoint("cartpole", method, 0.1, SMALL[method], samples=300, seed=1))
    assert row["error"] == "", row["error"]
    for k in ("status", "objective", "violation", "ci_low", "ci_high", "violations", "lcp_unsolved", "solver_version",
              "system_hash", "task"):
        assert k in row, k
    assert math.isfinite(row["objective"])
    assert 0.0 <= row["ci_low"] <= row["violation"] <= row["ci_high"] <= 1.0
    if method == "certified":
        assert row["ci_high"] == row["bound"] and isinstance(row["certified"], bool)
        assert row["violations"] == round(row["violation"] * 300)
    if method == "riskalloc":
        assert 1 <= row["iterations"] <= 2 and row["objective"] <= row["uniform_objective"] * (1 + 1e-9)
    if method == "closed-loop":
        assert row["status"] == "closed-loop" and row["closed_loop_samples"] == 3


def test_an_unknown_method_is_a_row_with_an_error_not_an_exception():
    row = run_point(SweepPoint("cartpole", "no-such-method", 0.1, samples=100))
    assert row["status"] == "no plan" and "unknown method" in row["error"]


def test_cli_sweep_writes_the_table_and_the_figure(tmp_path, capsys):
    out, fig = tmp_path / "s.csv", tmp_path / "pareto.png"
    code = main(["sweep", "cartpole", "--deltas", "0.5,0.1", "--methods", "miqpcc,riskalloc", "--samples", "200",
                 "--out", str(out), "--plot", str(fig), "--json"])
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert res["rows"] == 4
    rows = read_table(out)
    assert {(r["method"], float(r["delta"])) for r in rows} == {(m, d) for m in ("miqpcc", "riskalloc")
                                                                for d in (0.5, 0.1)}
    assert all(r["error"] == "" for r in rows)
    assert fig.stat().st_size > 1000 and fig.with_suffix(".pdf").exists()
