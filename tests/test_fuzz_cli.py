"""Fuzzing the command line: random argument lists through the real entry point, in this process.

Every outcome is an exit code in {0, 1, 2} with, for 1 and 2, a one-line message; never a
traceback, never an internal error (exit 3), and no file written outside the example's
temporary folder.  The inputs (a plan, a system file, a user's file) are never changed.

The work itself is replaced by a stand-in that ends the example as "got past every
check": a solve runs for real up to the solver (the model is compiled, and SCIP's model is
built with the settings, so a setting SCIP refuses is still found), a Monte Carlo run, the
planning of ``reproduce`` and a plot are not started.  This test is about what the
commands do with their arguments before the work, which is where a bad argument must be
caught; the work is tested end to end elsewhere.  The examples are
derandomized (tests/conftest.py); the failures it found are kept as explicit cases in
``FOUND``.
"""

from __future__ import annotations

import io
import os
import shutil
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import sdlcs  # noqa: E402
from sdlcs.cli import main, make_parser  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _options() -> dict[str, list[str]]:
    """Every option of every command, read from the parser itself."""
    import argparse

    parser = make_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001
    return {name: [o for a in p._actions for o in a.option_strings] for name, p in sub.choices.items()}  # noqa: SLF001


OPTIONS = _options()
VALUES = ["-1", "0", "1", "2", "0.1", "2.5", "1e12", "inf", "nan", "-inf", "abc", "", "100000", "2147483648",
          "cartpole", "sliding_box", "dual_manipulators", "plan.npz", "plan.json", "missing.npz", "notes.txt",
          "folder", "folder/x.npz", "../outside.npz", "../outside", "/proc/x.npz", "/proc/sdlcs/x.npz",
          "x.png", "x.pdf", "out.csv", "out.parquet", "robot.toml", "plan.npz/x", "u_max=4", "eps=0.003",
          "x0=[1,2]", "delta=0.2", "miqpcc,erm", "0.5,0.1", "0,1", "exact", "eps-consistent", "x1", "--json",
          "--force", "-", "--"]


#: The edges of numbers and names, drawn as often as all the other values together.
EDGES = ["-1", "0", "inf", "nan", "1e12", "100000", "abc", "", "2147483648", "plan.npz", "notes.txt", "folder"]

#: Valid first arguments, so that half of the examples get past the positional and reach the options.
POSITIONAL = {"solve": ["sliding_box", "cartpole", "robot.toml"], "sweep": ["sliding_box", "robot.toml"],
              "closed-loop": ["sliding_box"], "check": ["robot.toml", "cartpole", "dual_manipulators"],
              "evaluate": ["plan.npz"], "plot": ["plan.npz"]}


def _example_args() -> st.SearchStrategy[list[str]]:
    def for_command(cmd: str) -> st.SearchStrategy[list[str]]:
        opts = OPTIONS.get(cmd, [])
        value = st.one_of(st.sampled_from(EDGES), st.sampled_from(VALUES))
        pair = st.tuples(st.sampled_from(opts or ["--json"]), value).map(list)
        item = st.one_of(pair, pair, st.sampled_from(opts or ["--json"]).map(lambda o: [o]),
                         st.sampled_from(VALUES).map(lambda v: [v]))
        first = (st.one_of(st.sampled_from(POSITIONAL[cmd]).map(lambda v: [v]), st.just([]))
                 if cmd in POSITIONAL else st.just([]))
        return st.tuples(first, st.lists(item, max_size=5)).map(
            lambda t: [cmd, *t[0], *(x for it in t[1] for x in it)])
    return st.sampled_from(sorted(OPTIONS) + ["--version", "bogus"]).flatmap(for_command)


class WorkStarted(BaseException):
    """The stand-in for the work: the command accepted its arguments."""


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    """The example folder's inputs, made once: a plan, a system file, a user's file."""
    d = tmp_path_factory.mktemp("stage")
    p = sdlcs.get_preset("sliding_box")
    sdlcs.solve(p.system, p.task, delta=0.1).save(d / "plan.npz")
    shutil.copy(ROOT / "examples" / "sliding_box.toml", d / "robot.toml")
    (d / "notes.txt").write_text("a user's notes\n")
    (d / "folder").mkdir()
    return d


@pytest.fixture(scope="module")
def sandbox(stage, tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz")
    work = base / "work"
    shutil.copytree(stage, work)
    return base, work


@pytest.fixture(autouse=True, scope="module")
def no_work(stage):
    import sdlcs.api
    import sdlcs.control.closedloop
    import sdlcs.evaluation.montecarlo
    import sdlcs.evaluation.parallel
    import sdlcs.report.plotting
    import sdlcs.report.reproduce

    from sdlcs.solvers.base import BACKENDS, load_backend

    def stop(*a, **k):
        raise WorkStarted()

    def build_then_stop(self, problem, settings):
        if hasattr(self, "build"):
            self.build(problem, settings)  # SCIP: every parameter set, no search
        raise WorkStarted()

    mp = pytest.MonkeyPatch()
    for name in BACKENDS:
        mp.setattr(type(load_backend(name)), "solve", build_then_stop)
    for mod, name in ((sdlcs.evaluation.montecarlo, "run_units"),
                      (sdlcs.evaluation.parallel, "run_units"), (sdlcs.report.reproduce, "run_units"),
                      (sdlcs.control.closedloop, "closed_loop"), (sdlcs.report.plotting, "plot")):
        mp.setattr(mod, name, stop)
    yield
    mp.undo()


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def check_one(args: list[str], base: Path, work: Path, stage: Path) -> None:
    outside_before = sorted(os.listdir(base.parent)), sorted(os.listdir(ROOT))
    inputs = {n: (stage / n).read_bytes() for n in ("plan.npz", "plan.json", "robot.toml", "notes.txt")}
    out, err = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    os.chdir(work)
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                code = main(args)
            except WorkStarted:
                code = 0
    finally:
        os.chdir(cwd)
    text = err.getvalue()
    assert code in (0, 1, 2), (args, code, text)
    assert "Traceback" not in text and "internal error" not in text, (args, text)
    if code in (1, 2):
        lines = [ln for ln in text.strip().splitlines() if not ln.startswith(("WARNING", "INFO", "DEBUG"))]
        assert len(lines) == 1, (args, text)
    # nothing written outside the example's folder (base), no input changed
    assert (sorted(os.listdir(base.parent)), sorted(os.listdir(ROOT))) == outside_before, args
    assert set(os.listdir(base)) <= {"work", "outside.npz", "outside.json", "outside"}, (args, os.listdir(base))
    assert not Path("/proc/sdlcs").exists()
    for n, data in inputs.items():
        assert (work / n).read_bytes() == data, (args, n)


#: Argument lists this test (or a person) found to fail once, kept as explicit cases.
FOUND = [
    ["solve", "sliding_box", "--time-limit", "inf", "--json"],
    ["solve", "sliding_box", "--threads", "100000", "--json"],
    ["evaluate", "plan.npz", "--out", "plan.npz"],
    ["evaluate", "plan.npz", "--seed", "-1"],
    ["sweep", "sliding_box", "--seeds", "-1"],
    ["reproduce", "--out", "notes.txt"],
    ["reproduce", "--samples", "0"],
    ["sweep", "sliding_box", "--out", "notes.txt"],
    ["solve", "sliding_box", "--out", ""],
    ["schema", "--out", "folder"],
    ["plot", "plan.npz", "--out", "plan.npz/x.png"],
]


@pytest.mark.parametrize("args", FOUND, ids=[" ".join(a) for a in FOUND])
def test_found_cases(args, sandbox, stage):
    base, work = sandbox
    check_one(args, base, work, stage)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(args=_example_args())
def test_random_argument_lists(args, sandbox, stage):
    base, work = sandbox
    check_one(args, base, work, stage)
