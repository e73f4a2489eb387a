"""The bad-input contract of docs/errors.md: one test per class of bad input.

Each case checks the error class (and its builtin), that the message names the place and
the fix, and, for the command line, the exit code and a one-line message without a
traceback.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import sdlcs
from sdlcs.cli import main
from sdlcs.errors import (InfeasibleTaskError, ModelError, ModelTypeError, NoPlanError, PlanFileError, SdlcsError,
                          ShapeError, SolverNotAvailableError, TaskError)
from sdlcs.io.files import FileFormatError, load

ROOT = Path(__file__).resolve().parents[1]
BLOCK = (ROOT / "examples" / "block_wall.toml").read_text()


def variant(tmp_path: Path, old: str, new: str, name: str = "robot.toml") -> Path:
    assert old in BLOCK, old
    f = tmp_path / name
    f.write_text(BLOCK.replace(old, new))
    return f


def cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip()


def assert_one_line(err: str) -> None:
    assert err.startswith("sdlcs: error: "), err
    assert "\n" not in err and "Traceback" not in err


# (id, old, new, error class, message fragments); every one is exit code 2
FILE_CASES = [
    ("shape-system", 'Bc = [0, "1/m"]', 'Bc = [0, "1/m", 3]', ShapeError,
     ["system.Bc", "must be 2×1", "one per state: position, velocity", "got a list of 3 numbers"]),
    ("shape-task", "x0 = [0, 0]", "x0 = [0, 0, 0]", TaskError, ["task.x0", "list of 2 numbers", "position"]),
    ("shape-ragged", '[0, "-b/m"]]', "[0]]", ShapeError, ["system.Ac", "row 2 has 1"]),
    ("nan", '[0, "-b/m"]]', "[0, nan]]", ModelError, ["system.Ac[velocity, velocity]", "nan"]),
    ("inf", "D = [[-1, 0]]", "D = [[-1, inf]]", ModelError, ["system.D[wall, velocity]", "inf", "finite"]),
    ("inf-task", "x0 = [0, 0]", "x0 = [0, -inf]", TaskError, ["task.x0[velocity]", "inf"]),
    ("nonsym-W", "W = { diag = [1e-8, 1e-8] }", "W = [[1e-8, 1e-9], [0, 1e-8]]", ModelError,
     ["system.uncertainty.W", "symmetric", "[position, velocity]"]),
    ("nonpsd-W", "W = { diag = [1e-8, 1e-8] }", "W = [[1e-8, 1e-7], [1e-7, 1e-8]]", ModelError,
     ["system.uncertainty.W", "positive semidefinite", "eigenvalue"]),
    ("nonpsd-Sigma0", "x0 = [0, 0]", "x0 = [0, 0]\nSigma0 = [-1e-6, 0]", TaskError, ["task.Sigma0", "semidefinite"]),
    ("nonsym-Q", "Q = 0", "Q = [[1, 2], [0, 1]]", TaskError, ["task.Q", "symmetric"]),
    ("nonpsd-Q", "Q = 0", "Q = -1", TaskError, ["task.Q", "positive semidefinite"]),
    ("R-not-pd", "R = 0.01", "R = 0", TaskError, ["task.R", "positive definite", "positive weight"]),
    ("negative-std", "std_h = [2e-5]", "std_h = [-2e-5]", ModelError,
     ["system.uncertainty.std_h[wall]", "negative", "standard deviation"]),
    ("delta-high", "delta = 0.1", "delta = 0.7", TaskError, ["delta", "(0, 0.5]", "0.7"]),
    ("delta-zero", "delta = 0.1", "delta = 0", TaskError, ["delta", "(0, 0.5]"]),
    ("delta-negative", "delta = 0.1", "delta = -0.1", TaskError, ["delta", "(0, 0.5]"]),
    ("eps-zero", "eps = 5e-4", "eps = 0", TaskError, ["eps", "positive"]),
    ("eps-negative", "eps = 5e-4", "eps = -1e-3", TaskError, ["eps", "positive"]),
    ("M-below-lambda_u", "M = 100", "M = 5", TaskError, ["task.M", "lambda_u[wall] = 10", "raise M or lower lambda_u"]),
    ("empty-horizon", "N = 20", "N = 0", TaskError, ["task.N", "at least 1", "empty horizon"]),
    ("empty-steps", 'steps = "N-4..N"', "steps = []", TaskError, ["task.constraints#2.steps", "empty"]),
    ("unknown-field", "eps = 5e-4", "epsilon = 5e-4", FileFormatError,
     ["task.epsilon", "unknown field 'epsilon'", "did you mean 'eps'?"]),
    ("unknown-table", "[system]\n", "[sytem]\n", FileFormatError, ["unknown field 'sytem'", "did you mean 'system'?"]),
    ("unknown-constraint-key", 'ge = "p_wall + 0.02"', 'lo = "p_wall + 0.02"', FileFormatError,
     ["task.constraints#2.lo", "did you mean 'ge'?"]),
    ("unknown-state", 'row = "velocity"', 'row = "velocty"', ModelError, ["no state named 'velocty'",
                                                                        "did you mean 'velocity'?"]),
    ("wrong-type", "N = 20", "N = 20.5", FileFormatError, ["task.N", "expected an integer"]),
    ("bad-expression", '"1/m"', '"1/mass"', FileFormatError, ["system.Bc[2]", "unknown name 'mass'"]),
    ("truncated", "[task]\nN = 20", "[task\nN = ", FileFormatError, ["not valid TOML", "line", "truncated"]),
    ("missing-matrix-file", 'F = [["1/k"]]', 'F = "F.npy"', FileFormatError, ["system.F", "'F.npy' not found",
                                                                              "relative to the folder"]),
    ("format-version", "format = 1", "format = 2", FileFormatError, ["format = 2", "reads system file format 1"]),
    ("mixed-forms", "D = [[-1, 0]]", "D = [[-1, 0]]\nA = [[1, 0], [0, 1]]", ModelError,
     ["mixes discrete-time (A) and continuous-time"]),
]


@pytest.mark.parametrize("case", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_file_case_raises_documented_error(tmp_path, case):
    _, old, new, cls, fragments = case
    f = variant(tmp_path, old, new)
    with pytest.raises(cls) as ei:
        load(f)
    msg = str(ei.value)
    assert isinstance(ei.value, SdlcsError) and isinstance(ei.value, (ValueError, TypeError))
    assert msg.startswith(str(f)), msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


@pytest.mark.parametrize("case", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_file_case_exits_2_with_one_line(tmp_path, capsys, case):
    f = variant(tmp_path, case[1], case[2])
    code, out, err = cli(capsys, "check", str(f))
    assert code == 2
    assert_one_line(err)
    code, out, err = cli(capsys, "check", str(f), "--json")
    assert code == 2 and json.loads(out)["status"] == "bad_input"


def test_unknown_field_carries_field_and_suggestion(tmp_path):
    with pytest.raises(FileFormatError) as ei:
        load(variant(tmp_path, "eps = 5e-4", "epsilon = 5e-4"))
    assert ei.value.field == "task.epsilon" and ei.value.suggestion == "eps"
    assert ei.value.path.endswith("robot.toml")


# ------------------------------------------------------------------- Python constructors

def test_python_wrong_shape_nan_psd_std():
    ok = dict(A=np.eye(2), B=[[0], [1]], C=[[0], [1]], g=[0, 0], D=[[1, 0]], E=[[0]], F=[[1]], h=[0])
    with pytest.raises(ModelError, match="B must have 2 rows"):  # (a ModelError, not yet a ShapeError)
        sdlcs.SDLCS(**{**ok, "B": [[0, 1], [1, 0], [0, 0]]})
    with pytest.raises(ShapeError, match=r"D: must be 1×2: 1 row \(one per contact: lambda1\)"):
        sdlcs.SDLCS(**{**ok, "D": [[1, 0, 0]]})
    with pytest.raises(ModelError, match=r"A\[x1, x2\]: is nan"):
        sdlcs.SDLCS(**{**ok, "A": [[1, np.nan], [0, 1]]})
    with pytest.raises(ModelError, match="positive semidefinite"):
        sdlcs.SDLCS(**ok, W=[[1, 2], [2, 1]])
    with pytest.raises(ModelError, match="symmetric"):
        sdlcs.SDLCS(**ok, W=[[1, 0.5], [0, 1]])
    with pytest.raises(ModelError, match=r"std_h\[lambda1\]: is -1.0, negative"):
        sdlcs.SDLCS(**ok, std_h=[-1.0])
    with pytest.raises(ModelTypeError):
        sdlcs.SDLCS(**{**ok, "A": "eye"})
    s = sdlcs.SDLCS(**ok)
    base = dict(N=5, x0=[0, 0], Q=np.zeros((2, 2)), R=[[1.0]], lambda_u=10, M=100)
    for kw, frag in ((dict(delta=0.6), "(0, 0.5]"), (dict(delta=0.0), "(0, 0.5]"), (dict(eps=0.0), "positive"),
                     (dict(N=0), "empty horizon"), (dict(R=[[0.0]]), "positive definite"),
                     (dict(Q=[[1, 0], [0, -1]]), "semidefinite"), (dict(x0=[0, np.inf]), "finite")):
        with pytest.raises(TaskError, match=frag.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                           .replace("]", r"\]")):
            sdlcs.Task(**{**base, **kw})
    with pytest.raises(TaskError, match="smaller than lambda_u"):
        sdlcs.Task(**{**base, "M": 1.0}).check_against(s)
    with pytest.raises(TaskError, match="x0 has 3 entries"):
        sdlcs.Task(**{**base, "x0": [0, 0, 0], "Q": np.zeros((3, 3))}).check_against(s)


@pytest.mark.parametrize("W,ok", [
    ([[1e-8, 1e-9], [0.0, 1e-8]], False),              # asymmetric by 0.1 of the largest entry
    ([[1e-8, 1e-18], [0.0, 1e-8]], True),              # by 1e-10 of it
    ([[1e-8, 1e-8], [1e-8, 1e-8]], True),              # singular: semidefinite
    ([[1e-8, 1.0001e-8], [1.0001e-8, 1e-8]], False),   # smallest eigenvalue -1e-12 = -1e-4 of the largest entry
])
def test_a_file_and_python_judge_a_covariance_alike(tmp_path, W, ok):
    system = load(ROOT / "examples" / "block_wall.toml").system
    f = variant(tmp_path, "W = { diag = [1e-8, 1e-8] }", f"W = {W!r}")
    if ok:
        assert np.array_equal(load(f).system.W, system.replace(W=W).W)
        return
    with pytest.raises(ModelError) as from_file:
        load(f)
    with pytest.raises(ModelError) as from_python:
        system.replace(W=W)
    # the same check and message, after the prefix (the file names the file and the field, Python the system)
    in_file = str(from_file.value).split(": ", 2)[2].replace("system.uncertainty.W", "W")
    assert in_file == str(from_python.value).split(": ", 2)[2]


def test_cli_delta_eps_outside_range_exit_2(capsys):
    f = str(ROOT / "examples" / "block_wall.toml")
    for args in (["--delta", "0.7"], ["--delta", "0"], ["--eps", "0"], ["--eps", "-1"]):
        code, _, err = cli(capsys, "check", f, *args)
        assert code == 2
        assert_one_line(err)


def test_unknown_set_key_suggests(capsys):
    code, _, err = cli(capsys, "check", str(ROOT / "examples" / "block_wall.toml"), "--set", "kk=3")
    assert code == 2 and "did you mean 'k'?" in err
    assert_one_line(err)


# ------------------------------------------------------------------------- missing files

def test_missing_system_file(tmp_path, capsys):
    with pytest.raises(FileFormatError, match="no such file"):
        load(tmp_path / "nope.toml")
    code, _, err = cli(capsys, "solve", str(tmp_path / "nope.toml"))
    assert code == 2 and "no such file" in err
    assert_one_line(err)


def test_not_utf8_and_directory(tmp_path, capsys):
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FileFormatError, match="not UTF-8"):
        load(f)
    (tmp_path / "dir.toml").mkdir()
    code, _, err = cli(capsys, "check", str(tmp_path / "dir.toml"))
    assert code == 2 and "not a file" in err


@pytest.mark.parametrize("content,kind,frag", [
    (np.eye(3), "npy", "must be 2×2"),
    (np.ones((2, 2, 2)), "npy", "3-D"),
    (np.array(["a", "b"]), "npy", "real numbers"),
    ("1,2,3\n4,5,6\n", "csv", "must be 2×2"),
    ("1,2\nx,y\n", "csv", "'A.csv', line 2, column 1: is not a number"),
    (b"\x93NUMPY garbage", "npy", "is not a valid numpy file"),
])
def test_matrix_file_of_wrong_shape_or_content(tmp_path, capsys, content, kind, frag):
    m = tmp_path / f"A.{kind}"
    if isinstance(content, np.ndarray):
        np.save(m, content)
    elif isinstance(content, bytes):
        m.write_bytes(content)
    else:
        m.write_text(content)
    f = variant(tmp_path, 'Ac = [[0, 1],\n      [0, "-b/m"]]', f'Ac = "A.{kind}"')
    with pytest.raises((ShapeError, FileFormatError)) as ei:
        load(f)
    assert frag in str(ei.value) and "system.Ac" in str(ei.value)
    code, _, err = cli(capsys, "check", str(f))
    assert code == 2
    assert_one_line(err)


# --------------------------------------------------------------------------- infeasible

def test_infeasible_by_precheck_exits_1_with_smallest_delta(tmp_path, capsys):
    f = tmp_path / "cart.toml"
    text = (ROOT / "examples" / "cartpole.toml").read_text()
    text = text.replace('psi_model = "param"', 'psi_model = "full"')
    f.write_text(text.replace("lambda_wc = 1.0 ", "lambda_wc = 100.0 "))
    with pytest.raises(InfeasibleTaskError) as ei:
        sdlcs.solve(*(lambda p: (p.system, p.task))(load(f)))
    assert ei.value.delta_min > 0.5 and ei.value.details and isinstance(ei.value, ValueError)
    for cmd in ("check", "solve"):
        code, _, err = cli(capsys, cmd, str(f))
        assert code == 1
        assert_one_line(err)
        assert "precheck (Lemma IV.1)" in err and "smallest Δ" in err and "raise ε" in err


def test_infeasible_by_the_solver_exits_1_naming_what_to_relax(tmp_path, capsys):
    f = variant(tmp_path, "u_max = 10", "u_max = 0.1")   # the block cannot reach the wall
    p = load(f)
    with pytest.raises(NoPlanError) as ei:
        sdlcs.solve(p.system, p.task)
    assert ei.value.result.termination.value == "infeasible"
    assert "proved the problem infeasible" in str(ei.value)
    code, _, err = cli(capsys, "solve", str(f))
    assert code == 1
    assert "proved the problem infeasible" in err and "relax the state chance constraints" in err
    assert "widen the input box" in err


# ------------------------------------------------------------------------- time limits

def _patched_scip(monkeypatch, incumbent: bool) -> None:
    from sdlcs.solvers.base import Termination
    from sdlcs.solvers.scip import ScipBackend

    real = ScipBackend.solve

    def solve(self, problem, settings):
        r = real(self, problem, settings)
        if incumbent:
            return dataclasses.replace(r, termination=Termination.FEASIBLE, bound=0.9 * r.objective, gap=0.1,
                                       message="time limit reached")
        return dataclasses.replace(r, termination=Termination.TIME_LIMIT_NO_INCUMBENT, x=None, objective=float("nan"),
                                   bound=0.5, gap=float("inf"), message="time limit reached")

    monkeypatch.setattr(ScipBackend, "solve", solve)


def test_time_limit_with_incumbent_is_a_plan_with_its_gap(monkeypatch, capsys):
    _patched_scip(monkeypatch, incumbent=True)
    f = str(ROOT / "examples" / "block_wall.toml")
    p = load(f)
    plan = sdlcs.solve(p.system, p.task, time_limit=5)
    assert plan.status == "feasible" and plan.gap == 0.1
    code, out, err = cli(capsys, "solve", f, "--time-limit", "5")
    assert code == 0 and "NOT proved optimal: gap 0.1" in out
    code, out, _ = cli(capsys, "solve", f, "--time-limit", "5", "--json")
    assert code == 0 and json.loads(out)["status"] == "feasible" and json.loads(out)["gap"] == 0.1


def test_time_limit_without_incumbent_exits_1(monkeypatch, capsys):
    _patched_scip(monkeypatch, incumbent=False)
    f = str(ROOT / "examples" / "block_wall.toml")
    p = load(f)
    with pytest.raises(NoPlanError, match="time limit was reached before any feasible point"):
        sdlcs.solve(p.system, p.task, time_limit=5)
    code, _, err = cli(capsys, "solve", f, "--time-limit", "5")
    assert code == 1 and "raise --time-limit" in err
    code, out, _ = cli(capsys, "solve", f, "--time-limit", "5", "--json")
    assert code == 1 and json.loads(out)["status"] == "time_limit_no_incumbent"


# ------------------------------------------------------------------- solvers and plans

def test_missing_optional_solver_says_pip_install(monkeypatch, capsys):
    from sdlcs.solvers import gurobi

    monkeypatch.setattr(gurobi.GurobiBackend, "available", lambda self: False)
    f = str(ROOT / "examples" / "block_wall.toml")
    p = load(f)
    with pytest.raises(SolverNotAvailableError, match="pip install") as ei:
        sdlcs.solve(p.system, p.task, solver="gurobi")
    assert isinstance(ei.value, ImportError)
    code, _, err = cli(capsys, "solve", f, "--solver", "gurobi")
    assert code == 2 and "pip install" in err
    assert_one_line(err)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    p = load(ROOT / "examples" / "block_wall.toml")
    path = tmp_path_factory.mktemp("plan") / "plan.npz"
    sdlcs.solve(p.system, p.task).save(path)
    return path


def _rewrite_manifest(src: Path, dst: Path, **changes) -> None:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    man = json.loads(arrays["__manifest__"].tobytes().decode())
    man.update(changes)
    arrays["__manifest__"] = np.frombuffer(json.dumps(man).encode(), dtype=np.uint8)
    np.savez(dst, **arrays)


def test_plan_file_of_incompatible_version(plan_file, tmp_path, capsys):
    bad = tmp_path / "old.npz"
    _rewrite_manifest(plan_file, bad, format="2.0")
    with pytest.raises(PlanFileError, match="has plan format 2.0"):
        sdlcs.Plan.load(bad)
    for args in (["evaluate", str(bad)], ["plot", str(bad), "--out", str(tmp_path / "f.png")]):
        code, _, err = cli(capsys, *args)
        assert code == 2 and "re-create it with this version" in err
        assert_one_line(err)


def test_plan_file_missing_corrupt_or_not_a_plan(plan_file, tmp_path, capsys):
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    other = tmp_path / "other.npz"
    _rewrite_manifest(plan_file, other, kind="sdlcs.evaluation")
    for path, frag in ((tmp_path / "none.npz", "does not exist"), (tmp_path / "junk.npz", "not a readable"),
                       (other, "not an sdlcs plan")):
        code, _, err = cli(capsys, "evaluate", str(path))
        assert code == 2 and frag in err, err
        assert_one_line(err)
