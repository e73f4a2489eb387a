"""Outputs and runs (docs/errors.md): no output lost or clobbered, no traceback, every argument
checked before any work, solver chatter kept out, Ctrl-C.

Each case runs the real command (``sdlcs.cli.main`` in this process, or ``python -m
sdlcs.cli`` where a signal or the process's file descriptors matter) and checks the exit
code, that the message is one line, and that no file was lost or changed.  Where a case
says "before any work", the work (the solver, the Monte Carlo, the planning of reproduce)
is replaced by a function that fails the test if it is reached.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sdlcs
from sdlcs.cli import main
from sdlcs.io.outputs import TMP_MARK, atomic_open, clean_temporaries, temporary_name

#: The package under test (as installed, or the source tree on PYTHONPATH): subprocesses
#: inherit the environment, so they import the same copy and share its numba cache.
PKG = Path(sdlcs.__file__).resolve().parent


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def tree(root: Path) -> dict[str, str]:
    """Every file under ``root`` (relative path -> content hash)."""
    return {p.relative_to(root).as_posix(): digest(p) for p in sorted(root.rglob("*")) if p.is_file()}


def one_line(err: str) -> str:
    err = err.strip()
    assert err, "no message"
    assert "\n" not in err, f"more than one line:\n{err}"
    assert "Traceback" not in err
    return err


def run_cli(*args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "sdlcs.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


class WorkStarted(BaseException):
    """Raised by a stand-in for the work: the command got past its checks."""


@pytest.fixture
def no_work(monkeypatch):
    """Make every kind of work fail the test: what the command checks must be checked before it."""
    import sdlcs.api
    import sdlcs.control.closedloop
    import sdlcs.evaluation.montecarlo
    import sdlcs.evaluation.parallel
    import sdlcs.report.reproduce

    def stop(*a, **k):
        raise WorkStarted()

    for mod, name in ((sdlcs.api, "solve_compiled"), (sdlcs.evaluation.montecarlo, "run_units"),
                      (sdlcs.evaluation.parallel, "run_units"), (sdlcs.report.reproduce, "run_units"),
                      (sdlcs.control.closedloop, "closed_loop")):
        monkeypatch.setattr(mod, name, stop)


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    p = sdlcs.get_preset("sliding_box")
    sdlcs.solve(p.system, p.task, delta=0.1).save(d / "plan.npz")
    return d


@pytest.fixture
def work(tmp_path, plan_dir, monkeypatch):
    """A folder with a plan (plan.npz + plan.json), as the current directory."""
    for f in ("plan.npz", "plan.json"):
        (tmp_path / f).write_bytes((plan_dir / f).read_bytes())
    monkeypatch.chdir(tmp_path)
    return tmp_path


# --- item 2: no output lost or clobbered -------------------------------------------------------------

@pytest.mark.parametrize("out", ["plan.npz", "plan", "./plan.npz", "ABS", "LINK"])
@pytest.mark.parametrize("force", [[], ["--force"]])
def test_an_output_that_is_an_input_is_refused_even_with_force(work, capsys, no_work, out, force):
    if out == "ABS":
        out = str(work / "plan.npz")
    elif out == "LINK":  # another name of the same file
        os.link(work / "plan.npz", work / "same.npz")
        out = "same.npz"
    before = tree(work)
    assert main(["evaluate", "plan.npz", "--out", out, *force]) == 2
    err = one_line(capsys.readouterr().err)
    assert "is an input of this command" in err
    assert tree(work) == before


def test_plot_refuses_to_write_over_its_plan(work, capsys):
    before = tree(work)
    (work / "fig.png").symlink_to(work / "plan.npz")  # a link to the input is the input
    assert main(["plot", "plan.npz", "--out", "fig.png", "--force"]) == 2
    assert "is an input" in one_line(capsys.readouterr().err)
    assert digest(work / "plan.npz") == before["plan.npz"]


def test_an_existing_file_is_replaced_only_with_force(work, capsys, no_work):
    (work / "package.json").write_text('{"name": "my-package"}')
    before = tree(work)
    # the plan of --out package would be package.npz + package.json: the unrelated package.json is kept
    assert main(["solve", "sliding_box", "--out", "package"]) == 2
    err = one_line(capsys.readouterr().err)
    assert "'package.json' exists" in err and "--force" in err
    assert tree(work) == before
    with pytest.raises(WorkStarted):  # with --force the checks pass and the work starts
        main(["solve", "sliding_box", "--out", "package", "--force"])


def test_force_replaces_both_files_of_an_evaluation(work, capsys):
    assert main(["evaluate", "plan.npz", "--samples", "30", "--out", "e.npz", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["samples"] == 30
    old = tree(work)
    assert main(["evaluate", "plan.npz", "--samples", "40", "--out", "e.npz"]) == 2
    assert "exists" in one_line(capsys.readouterr().err)
    assert tree(work) == old
    assert main(["evaluate", "plan.npz", "--samples", "40", "--out", "e.npz", "--force"]) == 0
    assert sdlcs.Evaluation.load(work / "e.npz").samples == 40
    assert json.loads((work / "e.json").read_text())["samples"] == 40
    assert {k: v for k, v in tree(work).items() if k.startswith("plan")} == {k: v for k, v in old.items()
                                                                           if k.startswith("plan")}


def test_the_overwrite_rule_is_the_same_for_every_command(work, capsys, no_work):
    (work / "taken.png").write_bytes(b"user figure")
    (work / "taken.pdf").write_bytes(b"user figure")
    (work / "taken.json").write_text("{}")
    (work / "taken.csv").write_text("a,b\n1,2\n")
    before = tree(work)
    for args in (["solve", "sliding_box", "--out", "taken"],
                 ["evaluate", "plan.npz", "--out", "taken.npz"],
                 ["plot", "plan.npz", "--out", "taken.png"],
                 ["schema", "--out", "taken.json"],
                 ["sweep", "sliding_box", "--out", "taken.csv"],              # not a sweep table
                 ["sweep", "sliding_box", "--out", "new.csv", "--plot", "taken.png"]):
        assert main(args) == 2, args
        err = one_line(capsys.readouterr().err)
        assert "--force" in err, (args, err)
    assert tree(work) == before


def test_a_sweep_table_is_continued_and_never_thrown_away(work, capsys, no_work):
    from sdlcs.control.sweep import check_table

    (work / "t.csv").write_text("key,system,delta\nabc123,sliding_box,0.1\n")   # a sweep table
    (work / "user.csv").write_text("a,b\n1,2\n")                                 # not one
    (work / "f.png").write_bytes(b"an earlier figure")
    before = tree(work)
    assert check_table(work / "t.csv") is True
    with pytest.raises(sdlcs.OutputError, match="not a sweep table"):
        check_table(work / "user.csv")
    assert check_table(work / "user.csv", force=True) is False  # replaced when forced
    # rerunning a sweep with its figure: the figure needs --force, the table is continued either way
    assert main(["sweep", "sliding_box", "--out", "t.csv", "--plot", "f.png"]) == 2
    assert "--plot 'f.png' exists" in one_line(capsys.readouterr().err)
    with pytest.raises(WorkStarted):
        main(["sweep", "sliding_box", "--out", "t.csv", "--plot", "f.png", "--force"])
    assert tree(work) == before


@pytest.mark.parametrize("out, fragment", [
    ("/proc/x.npz", "cannot write into '/proc'"),
    ("/proc/no/such/x.npz", "cannot write into"),
    ("x.npz", "is a folder"),            # a folder named x.npz
    ("y.npz", "is a folder"),            # a folder named y.json beside y.npz
    ("plan.npz/x.npz", "is a file, not a folder"),
])
def test_an_unwritable_out_is_found_before_the_work(work, capsys, no_work, out, fragment):
    (work / "x.npz").mkdir()
    (work / "y.json").mkdir()
    before = tree(work)
    for cmd in (["solve", "sliding_box"], ["evaluate", "plan.npz"]):
        assert main([*cmd, "--out", out]) == 2
        assert fragment in one_line(capsys.readouterr().err)
    assert tree(work) == before
    assert not Path("/proc/no").exists()


def test_a_read_only_folder_is_found_before_the_work(work, capsys, no_work):
    ro = work / "ro"
    ro.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)], capture_output=True)
    if r.returncode != 0:
        ro.chmod(0o555)
        if os.access(ro, os.W_OK):
            pytest.skip("cannot make a read-only folder here (root without mount)")
    try:
        for cmd in (["solve", "sliding_box"], ["evaluate", "plan.npz"]):
            assert main([*cmd, "--out", "ro/e.npz"]) == 2
            assert "cannot write into" in one_line(capsys.readouterr().err)
        assert main(["reproduce", "--quick", "--out", "ro/rep"]) == 2
        assert "cannot write into" in one_line(capsys.readouterr().err)
    finally:
        if r.returncode == 0:
            subprocess.run(["umount", str(ro)], check=True)
        else:
            ro.chmod(0o755)


def test_temporaries_are_recognisable_and_cleaned_by_the_next_write(work, capsys):
    dead = 2**22 + 12345  # above the largest pid of a default Linux (pid_max 2^22)
    stale = work / f"e.npz{TMP_MARK}{dead}"
    stale.write_bytes(b"left by a killed run")
    alive = work / f"e.npz{TMP_MARK}1"  # pid 1 runs: its temporary is kept
    alive.write_bytes(b"being written")
    user = work / "e.npz.tmp.npz"  # not ours
    user.write_bytes(b"user")
    assert temporary_name(work / "e.npz").name == f"e.npz{TMP_MARK}{os.getpid()}"
    assert main(["evaluate", "plan.npz", "--samples", "10", "--out", "e.npz"]) == 0
    assert not stale.exists() and alive.exists() and user.exists()
    assert not list(work.glob(f"*{TMP_MARK}{os.getpid()}"))
    # an interrupted write leaves the old file and no temporary
    old = digest(work / "e.npz")
    with pytest.raises(KeyboardInterrupt):
        with atomic_open(work / "e.npz") as f:
            f.write(b"half")
            raise KeyboardInterrupt
    assert digest(work / "e.npz") == old
    assert clean_temporaries(work) == [] and not list(work.glob(f"*{TMP_MARK}{os.getpid()}"))


# --- reproduce: its folder ---------------------------------------------------------------------------------

REPRO = ["reproduce", "--quick", "--no-baselines", "--samples", "20"]


@pytest.fixture(scope="module")
def repro(tmp_path_factory):
    """One real quick reproduction (the cartpole, MIQPCC only)."""
    d = tmp_path_factory.mktemp("repro") / "out"
    r = run_cli(*REPRO, "--out", str(d))
    assert r.returncode == 0, r.stderr
    return d


def test_reproduce_records_what_it_wrote(repro):
    man = json.loads((repro / "manifest.json").read_text())
    assert man["kind"] == "sdlcs.reproduce" and man["complete"] is True
    files = set(man["files"])
    on_disk = {p.relative_to(repro).as_posix() for p in repro.rglob("*") if p.is_file()}
    assert files == on_disk  # everything there is recorded, and nothing else
    assert {"report.md", "tables.csv", "manifest.json"} <= files
    assert any(f.startswith("cache/plan-") for f in files) and any(f.startswith("cache/eval-") for f in files)


def test_reproduce_force_deletes_only_what_it_recorded(repro, tmp_path):
    d = tmp_path / "out"
    import shutil

    shutil.copytree(repro, d)
    (d / "cache" / "mine.txt").write_text("user file")
    (d / "cache" / "plan-mine.npz").write_bytes(b"a user's file with a cache-like name")
    (d / "cache" / "sub").mkdir()
    (d / "cache" / "sub" / "deep.txt").write_text("user file in a subfolder")
    (d / "notes.md").write_text("user notes")
    user = {k: v for k, v in tree(d).items() if "mine" in k or "sub/" in k or k == "notes.md"}
    r = run_cli(*REPRO, "--out", str(d), "--force")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert {k: v for k, v in tree(d).items() if k in user} == user  # every user file survived, unchanged
    man = json.loads((d / "manifest.json").read_text())
    assert not any("mine" in f or "sub/" in f or f == "notes.md" for f in man["files"])


def test_reproduce_refuses_a_users_folder_unless_forced(tmp_path, capsys, no_work):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "report.md").write_text("my own report")
    assert main([*REPRO, "--out", str(d)]) == 2
    err = one_line(capsys.readouterr().err)
    assert "not an sdlcs output folder" in err and "--force" in err
    assert (d / "report.md").read_text() == "my own report"
    assert sorted(p.name for p in d.iterdir()) == ["report.md"]
    with pytest.raises(WorkStarted):  # asked: it goes to work
        main([*REPRO, "--out", str(d), "--force"])


@pytest.mark.parametrize("args, fragment", [
    (["--out", "afile.txt"], "is a file, not a folder"),
    (["--samples", "0"], "--samples"),
    (["--samples", "-3"], "--samples"),
    (["--seed", "-1"], "--seed"),
    (["--jobs", "0"], "--jobs"),
    (["--systems", ","], "--systems"),
    (["--systems", "cartpole,nope"], "nope"),
])
def test_reproduce_checks_every_argument_before_any_work(work, capsys, no_work, args, fragment):
    (work / "afile.txt").write_text("keep me")
    before = tree(work)
    assert main(["reproduce", *args]) == 2
    assert fragment in one_line(capsys.readouterr().err)
    assert tree(work) == before  # nothing written: not even the default reproduce-out


# --- item 3 and 6: no traceback; seeds, limits, threads -----------------------------------------------------------

@pytest.mark.parametrize("args, fragment", [
    (["evaluate", "plan.npz", "--seed", "-1"], "--seed"),
    (["evaluate", "plan.npz", "--seed", str(2**31)], "--seed"),
    (["evaluate", "plan.npz", "--samples", "0"], "--samples"),
    (["evaluate", "plan.npz", "--jobs", "0"], "--jobs"),
    (["evaluate", "plan.npz", "--confidence", "1"], "--confidence"),
    (["evaluate", "plan.npz", "--confidence", "nan"], "--confidence"),
    (["sweep", "sliding_box", "--seeds", "-1"], "--seeds"),
    (["sweep", "sliding_box", "--seeds", "1.5"], "--seeds"),
    (["sweep", "sliding_box", "--seeds", ","], "--seeds"),
    (["sweep", "sliding_box", "--samples", "0"], "--samples"),
    (["sweep", "sliding_box", "--methods", ","], "--methods"),
    (["solve", "sliding_box", "--seed", "-1"], "--seed"),
    (["solve", "sliding_box", "--time-limit", "inf"], "--time-limit"),
    (["solve", "sliding_box", "--time-limit", "0"], "--time-limit"),
    (["solve", "sliding_box", "--time-limit", "nan"], "--time-limit"),
    (["solve", "sliding_box", "--threads", "100000"], "--threads"),
    (["solve", "sliding_box", "--threads", "0"], "--threads"),
    (["solve", "sliding_box", "--mip-gap", "2"], "--mip-gap"),
    (["solve", "sliding_box", "--certify", "--samples", "0"], "--samples"),
    (["closed-loop", "sliding_box", "--samples", "0"], "--samples"),
    (["closed-loop", "sliding_box", "--seed", "-5"], "--seed"),
    (["plot", "plan.npz", "--out", "f.png", "--dt", "-1"], "--dt"),
])
def test_bad_arguments_exit_2_before_any_work(work, capsys, no_work, args, fragment):
    before = tree(work)
    assert main(args) == 2
    assert fragment in one_line(capsys.readouterr().err)
    assert main([*args, "--json"] if args[0] != "plot" else args) == 2
    out = capsys.readouterr().out
    if args[0] != "plot":
        obj = json.loads(out)  # stdout is one JSON object
        assert obj["status"] == "bad_input" and fragment in obj["error"]
    assert tree(work) == before


def test_python_evaluate_refuses_a_negative_seed(work):
    plan = sdlcs.Plan.load("plan.npz")
    with pytest.raises(sdlcs.TaskError, match="seed"):
        sdlcs.evaluate(plan, 10, seed=-1)
    with pytest.raises(sdlcs.ModelTypeError, match="seed"):
        sdlcs.evaluate(plan, 10, seed=1.5)


def test_solver_settings_refuse_what_the_solver_would_crash_on():
    for kw in ({"time_limit": float("inf")}, {"time_limit": float("nan")}, {"time_limit": -1.0},
               {"threads": 100000}, {"threads": 0}, {"seed": -1}, {"seed": 2**31}, {"mip_gap": 1.0}):
        with pytest.raises(sdlcs.SdlcsError):
            sdlcs.SolverSettings(**kw)
    # the largest accepted values go through to SCIP as they are (no wrap, no crash)
    p = sdlcs.get_preset("sliding_box")
    plan = sdlcs.solve(p.system, p.task, delta=0.1,
                       settings=sdlcs.SolverSettings(seed=2_000_000_000, threads=64, time_limit=1e9))
    assert plan.status == "optimal"


#: SCIP options under which SoPlex prints "Cannot set feasibility tolerance to small value ...
#: without GMP" at every LP solve, on any machine: SCIP asks for an LP feasibility tolerance
#: (feastol x lpfeastolfactor = 1e-11) below what SoPlex can give without GMP.  A seed that
#: happened to reach such a tolerance did so on one machine and not on another.  (The SoPlex
#: of the PySCIPOpt wheels has no GMP; one built with GMP would not print, and the guards of
#: the two tests below would say so.)
CHATTY = {"numerics/lpfeastolfactor": 1e-3}


def test_soplex_chatter_stays_out_unless_verbose(capfd, caplog):
    """SoPlex's direct print of "... without GMP" goes to the log, not to the output."""
    import logging

    p = sdlcs.get_preset("sliding_box")
    settings = sdlcs.SolverSettings(options=CHATTY)
    with caplog.at_level(logging.DEBUG, logger="sdlcs.solvers.base"):
        plan = sdlcs.solve(p.system, p.task, delta=0.1, settings=settings)
    cap = capfd.readouterr()
    assert plan.status == "optimal"
    assert "GMP" not in cap.err and "GMP" not in cap.out
    # the case does produce the chatter (else this test could not fail): it went to the log
    assert any("without GMP" in r.getMessage() for r in caplog.records)


def test_verbose_solver_log_goes_to_stderr_and_stdout_stays_one_json_object(tmp_path):
    r = run_cli("solve", "sliding_box", "--json", "--verbose", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["status"] == "optimal"
    assert "presolving" in r.stderr.lower() or "solving" in r.stderr.lower()


def test_an_unexpected_error_is_one_line_not_a_traceback(work, capsys, monkeypatch):
    import sdlcs.api

    def boom(*a, **k):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(sdlcs.api, "solve_compiled", boom)
    assert main(["solve", "sliding_box", "--json"]) == 3
    cap = capsys.readouterr()
    err = one_line(cap.err)
    assert "internal error" in err and "ZeroDivisionError" in err and "report" in err
    assert json.loads(cap.out)["error_type"] == "InternalError"


# --- Ctrl-C and the import time -----------------------------------------------------------------------------

def test_import_sdlcs_cli_loads_neither_numpy_nor_the_solvers():
    code = ("import sys, sdlcs.cli; heavy = ('numpy', 'scipy', 'numba', 'pyscipopt', 'pydantic', 'highspy'); "
            "print([m for m in heavy if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


def test_import_sdlcs_keeps_its_public_names():
    code = ("import sdlcs; names = list(sdlcs.__all__); "
            "missing = [n for n in names if getattr(sdlcs, n, None) is None]; "
            "subs = [m for m in ('api', 'model', 'solvers', 'evaluation', 'io', 'presets') "
            "if not hasattr(sdlcs, m)]; print(missing, subs, 'solve' in dir(sdlcs), sdlcs.SdlcsError.__name__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.split() == ["[]", "[]", "True", "SdlcsError"], r.stdout + r.stderr
    assert sdlcs.__all__[:10] == ["SDLCS", "Task", "ChanceConstraint", "Plan", "SolverSettings", "Termination",
                                  "compile", "solve", "get_preset", "__version__"]
    with pytest.raises(AttributeError):
        sdlcs.no_such_name  # noqa: B018


def _interrupt(args, delay, cwd):
    """Start the command in its own process group, send SIGINT to the group (as a terminal's
    Ctrl-C does) after ``delay`` seconds, and return (exit code, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "sdlcs.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=cwd, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    try:
        os.killpg(p.pid, signal.SIGINT)
    except ProcessLookupError:
        pass
    out, err = p.communicate(timeout=120)
    return p.returncode, err


def test_ctrl_c_while_importing_or_working_is_one_line(work):
    # how long the interpreter takes to start here: a signal before that is Python's, not ours
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sdlcs.cli"], check=True)
    start = time.perf_counter() - t0
    seen = set()
    for args in (["solve", "dual_manipulators"], ["evaluate", "plan.npz", "--samples", "3000000", "--jobs", "2"]):
        for extra in (0.0, 1.2):
            code, err = _interrupt(args, 2 * start + extra, work)
            assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
            if code == 130:
                # one line; before it, at most the documented one-time notice of a first compile
                # (docs/errors.md, "The first run"), which a fresh install prints once
                lines = err.strip().splitlines()
                assert lines[-1] == "sdlcs: interrupted", err
                assert all(ln.startswith("WARNING sdlcs.evaluation.kernels: compiling sdlcs's numba kernels")
                           for ln in lines[:-1]) and len(lines) <= 2, err
            seen.add(code)
    assert 130 in seen  # at least one signal came while the command was still running
    assert not list(work.glob(f"*{TMP_MARK}*"))


# --- the first run: a read-only installation ---------------------------------------------------------------

def test_a_read_only_installation_imports_and_caches_its_kernels_elsewhere(tmp_path):
    """The package folder, the home folder and the user's cache folder are all read-only
    (a read-only bind mount): numba would refuse to define a cached kernel; sdlcs points its
    cache at the temporary directory instead."""
    import shutil

    ro = tmp_path / "ro"
    shutil.copytree(PKG, ro / "site" / "sdlcs", ignore=shutil.ignore_patterns("__pycache__"))
    (ro / "home").mkdir()
    (ro / "site" / "bare_kernel.py").write_text("import numba\n\n\n@numba.njit(cache=True)\ndef f(x):\n    return x\n")
    if subprocess.run(["mount", "--bind", str(ro), str(ro)], capture_output=True).returncode != 0:
        pytest.skip("no bind mounts here")
    try:
        assert subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)], capture_output=True).returncode == 0
        tmp = tmp_path / "tmp"
        tmp.mkdir()
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env.update(PYTHONPATH=str(ro / "site"), HOME=str(ro / "home"), XDG_CACHE_HOME=str(ro / "home" / ".cache"),
                   TMPDIR=str(tmp))
        code = ("import sdlcs.evaluation.kernels as k; from sdlcs.evaluation.jitcache import cache_location; "
                "print(cache_location())")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == str(tmp / f"sdlcs-numba-cache-{os.getuid()}")
        # the oracle: numba alone refuses a cached kernel in that installation
        r2 = subprocess.run([sys.executable, "-c", "import bare_kernel"], capture_output=True, text=True, env=env,
                            timeout=120)
        assert r2.returncode != 0 and "cannot cache function" in r2.stderr, r2.stderr[-500:]
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)


def test_no_chatter_from_the_restart_paths_either(capfd, caplog, monkeypatch):
    """The restart rule's extra SCIP runs are kept quiet like the main one.

    ``sdlcs/restart_gap = 0`` makes the rule restart from the root's incumbent on any machine,
    so the solve runs SCIP twice (the root probe, then the refined problem).  A spy counts the
    runs (it calls the real one) and checks that each put its chatter in the log."""
    import logging

    import sdlcs.solvers.scip as scip_backend

    real, runs = scip_backend._optimize, []

    def counted(model, settings):
        before = sum("without GMP" in r.getMessage() for r in caplog.records)
        real(model, settings)
        runs.append(sum("without GMP" in r.getMessage() for r in caplog.records) - before)

    monkeypatch.setattr(scip_backend, "_optimize", counted)
    p = sdlcs.get_preset("sliding_box")
    settings = sdlcs.SolverSettings(options={**CHATTY, "sdlcs/restart_gap": 0.0})
    with caplog.at_level(logging.DEBUG, logger="sdlcs.solvers.base"):
        plan = sdlcs.solve(p.system, p.task, delta=0.1, settings=settings)
    cap = capfd.readouterr()
    assert plan.status == "optimal"
    assert "restart" in plan.info, "the rule did not restart; this case no longer checks the restart path"
    assert len(runs) >= 2 and all(k >= 1 for k in runs), runs
    assert "GMP" not in cap.err and "GMP" not in cap.out
