"""`sdlcs reproduce --quick`: the files appear, every cell is filled, reruns give identical tables."""

import csv
import json

import pytest

from sdlcs.cli import main

TIME_COLUMNS = {"solve_time", "build_time"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    assert main(["reproduce", "--quick", "--out", str(out), "--json"]) == 0
    return out


def rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_files_exist_and_are_not_trivial(quick_run):
    report = (quick_run / "report.md").read_text()
    assert "Table I" in report and "Fig. 3" in report and "Fig. 6" in report
    for stem in ("fig3_cartpole_plans", "fig6_cartpole_samples"):
        for ext in (".png", ".pdf"):
            f = quick_run / "figures" / f"{stem}{ext}"
            assert f.exists() and f.stat().st_size > 10_000, f
    man = json.loads((quick_run / "manifest.json").read_text())
    assert man["quick"] and man["samples"] == 200


def test_every_table_cell_is_filled(quick_run):
    table = rows(quick_run / "tables.csv")
    methods = [r["method"] for r in table]
    assert methods.count("miqpcc") == 4 and methods.count("erm") == 3 and methods.count("ccc-nlp") == 1
    for r in table:
        assert r["status"], r
        if r["status"] in ("optimal", "feasible", "not converged"):
            for col in ("objective", "solve_time", "solver", "exact", "exact_ci_low", "exact_ci_high", "eps",
                        "eps_ci_low", "eps_ci_high", "paper"):
                assert r[col] != "", (col, r)
        else:
            assert r["error"], r  # a failed baseline says why
    md = (quick_run / "report.md").read_text()
    table_lines = [ln for ln in md.splitlines() if ln.startswith("| miqpcc")]
    assert len(table_lines) == 4 and all("| |" not in ln for ln in table_lines)


def test_rerun_gives_identical_tables(quick_run):
    before = (quick_run / "tables.csv").read_text()
    assert main(["reproduce", "--quick", "--out", str(quick_run), "--json"]) == 0  # from the cache
    assert (quick_run / "tables.csv").read_text() == before
    a = rows(quick_run / "tables.csv")
    assert main(["reproduce", "--quick", "--out", str(quick_run), "--force", "--json"]) == 0  # recomputed
    b = rows(quick_run / "tables.csv")
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        for k in ra:
            if k not in TIME_COLUMNS:
                assert ra[k] == rb[k], (k, ra[k], rb[k])


def test_the_table_is_solved_as_a_warm_started_sweep(quick_run):
    """The MIQPCC plans of a table: the smallest Δ cold, every larger Δ from the previous plan."""
    from sdlcs.plan import Plan

    plans = [Plan.load(p) for p in sorted((quick_run / "cache").glob("plan-*.npz"))]
    miqp = sorted((p for p in plans if p.method == "miqpcc"), key=lambda p: p.task.delta)
    assert len(miqp) == 4
    assert miqp[0].options["start"] is None
    for p in miqp[1:]:
        assert p.options["start"].startswith("plan"), p.options["start"]


@pytest.mark.slow
@pytest.mark.parametrize("system, table", [("sliding_box", "Table II"), ("dual_manipulators", "Table III")])
def test_tables_ii_and_iii(tmp_path, system, table):
    """The other two tables end to end: every row, the MIQPCC optima against the stored references
    (tests/test_formulation_options.py, which the HiGHS cross-check in tests/test_miqpcc.py covers)."""
    from test_formulation_options import REFERENCE

    out = tmp_path / "out"
    assert main(["reproduce", "--systems", system, "--samples", "200", "--out", str(out), "--json"]) == 0
    table_rows = rows(out / "tables.csv")
    methods = [r["method"] for r in table_rows]
    assert methods.count("miqpcc") == 4 and methods.count("erm") == 3 and methods.count("ccc-nlp") == 1
    for r in table_rows:
        if r["method"] == "miqpcc":
            assert r["status"] == "optimal", r
            ref = REFERENCE[(system, float(r["delta"]))]
            assert abs(float(r["objective"]) - ref) <= 1e-6 * ref, (r["delta"], r["objective"], ref)
            for col in ("exact", "exact_ci_low", "exact_ci_high", "eps", "eps_ci_low", "eps_ci_high"):
                assert r[col] != "", (col, r)
        else:
            assert r["status"] and (r["objective"] != "" or r["error"]), r
    report = (out / "report.md").read_text()
    assert table in report and f"**{system}.**" in report
    man = json.loads((out / "manifest.json").read_text())
    assert man["kind"] == "sdlcs.reproduce" and man["complete"] and man["systems"] == [system]
