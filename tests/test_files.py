"""System and task files (sdlcs.io.files), the Python API around them, and the CLI that reads them."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import sdlcs
from sdlcs.evaluation.montecarlo import clopper_pearson
from sdlcs.cli import main
from sdlcs.errors import ModelError, ShapeError, TaskError
from sdlcs.io.files import FileFormatError, dumps, load, load_preset, load_system, load_task, loads

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PRESETS = ("cartpole", "sliding_box", "dual_manipulators")

MINI = """
[system]
states = ["p", "v"]
inputs = ["u"]
contacts = ["wall"]
A = [[1, 0.1], [0, 1]]
B = [0, 0.1]
C = [0, -0.1]
D = [[-1, 0]]
F = [[0.01]]
h = [0.3]

[task]
N = 5
x0 = [0, 0]
R = 1
"""


def same_system(a: sdlcs.SDLCS, b: sdlcs.SDLCS) -> None:
    aa, bb = a.arrays(), b.arrays()
    assert aa.keys() == bb.keys()
    for k in aa:
        assert np.array_equal(aa[k], bb[k]), k
    assert a.to_dict() == b.to_dict()


# ------------------------------------------------------------------------------- presets

@pytest.mark.parametrize("name", PRESETS)
def test_example_file_builds_exactly_the_preset(name):
    ref = sdlcs.get_preset(name)
    got = load_preset(EXAMPLES / f"{name}.toml")
    same_system(got.system, ref.system)
    assert got.task.to_dict() == ref.task.to_dict()
    for c1, c2 in zip(got.task.constraints, ref.task.constraints):
        assert np.array_equal(c1.a, c2.a) and c1.steps == c2.steps and c1.share == c2.share
    assert got.table_deltas == ref.table_deltas
    assert got.paper_rates == ref.paper_rates
    assert got.constrained_state == ref.constrained_state and got.table == ref.table
    assert got.erm_betas == ref.erm_betas and got.ccc_delta_z == ref.ccc_delta_z


@pytest.mark.parametrize("name", PRESETS)
def test_example_file_at_another_delta_and_parameter(name):
    ref = sdlcs.get_preset(name, delta=0.2, lambda_wc=2.0)
    got = load_preset(EXAMPLES / f"{name}.toml", delta=0.2, lambda_wc=2.0)
    same_system(got.system, ref.system)
    assert got.task.to_dict() == ref.task.to_dict()


@pytest.mark.parametrize("name", PRESETS)
def test_dumps_round_trip_is_bit_exact(name):
    ref = sdlcs.get_preset(name)
    back = loads(dumps(ref.system, ref.task, dt=0.033))
    same_system(back.system, ref.system)
    assert back.task.to_dict() == ref.task.to_dict()
    assert back.dt == 0.033


def test_get_preset_takes_a_file_path_and_reproduce_specs_work():
    from sdlcs.report.reproduce import plan_specs

    p = sdlcs.get_preset(str(EXAMPLES / "block_wall.toml"))
    assert Path(p.name).is_file() and p.name == str((EXAMPLES / "block_wall.toml").resolve())
    assert sdlcs.get_preset(p.name).system.name == "block and wall"
    specs = plan_specs(p)
    assert [s.method for s in specs] == ["miqpcc", "erm", "erm", "erm", "ccc-nlp"]
    assert all(s.paper is None for s in specs) and p.table_deltas == (0.1,)
    assert p.choices["dt"] == 0.05 and p.choices["k"] == 100.0
    assert p.constrained_state == 0


# ------------------------------------------------------------------------- value forms

def test_matrix_forms_scalars_diag_vectors_and_expressions():
    text = """
[parameters]
m = 2.0
k = "4m"               # implicit multiplication, refers to m above
[system]
states = ["p", "v"]
inputs = ["u"]
contacts = ["c"]
dt = 0.1
Ac = [[0, 1], [0, "-k/m"]]
Bc = [0, "1/m"]        # a column
Cc = 0                 # every entry
gc = [0, -9.81]
D = [[-1, 0]]
E = 0
F = { diag = ["1/k"] }
h = "sqrt(4)*0.1"
[system.uncertainty]
W = 1e-6               # 1e-6 I
V = [1e-8]             # the diagonal
std_F = 1e-5           # every entry
[task]
N = 4
x0 = [0, 0]
Q = [1, 2]             # diag(1, 2)
R = 0.5                # 0.5 I
Sigma0 = { diag = [1e-6, 0] }
"""
    p = loads(text)
    s, t = p.system, p.task
    assert np.array_equal(s.A, np.eye(2) + 0.1 * np.array([[0, 1], [0, -4.0]]))
    assert np.array_equal(s.B, 0.1 * np.array([[0.0], [0.5]]))
    assert np.array_equal(s.C, np.zeros((2, 1))) and np.allclose(s.g, [0, -0.981])
    assert np.array_equal(s.F, [[0.125]]) and np.isclose(s.h[0], 0.2)
    assert np.array_equal(s.W, 1e-6 * np.eye(2)) and np.array_equal(s.V, [[1e-8]]) and s.std_F[0, 0] == 1e-5
    assert np.array_equal(t.Q, np.diag([1.0, 2.0])) and np.array_equal(t.R, [[0.5]])
    assert np.array_equal(t.Sigma0, np.diag([1e-6, 0.0]))
    assert p.dt == 0.1 and p.parameters == {"m": 2.0, "k": 8.0}


def test_continuous_file_equals_from_continuous():
    text = MINI.replace("A = [[1, 0.1], [0, 1]]\nB = [0, 0.1]\nC = [0, -0.1]",
                        "dt = 0.1\nAc = [[0, 1], [0, 0]]\nBc = [0, 1]\nCc = [0, -1]\n")
    text = text.replace("h = [0.3]", "h = [0.3]\n[system.uncertainty]\nstd_Cc = [0, 0.5]")
    s = loads(text).system
    ref = sdlcs.SDLCS.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[0], [-1]], [0, 0], [[-1, 0]], [[0]], [[0.01]],
                                      [0.3], 0.1, std_Cc=[[0], [0.5]], state_names=["p", "v"], input_names=["u"],
                                      contact_names=["wall"], name="system")
    same_system(s, ref)


def test_matrix_files_relative_to_the_toml(tmp_path):
    d = tmp_path / "robot"
    (d / "data").mkdir(parents=True)
    np.save(d / "data" / "A.npy", np.array([[1.0, 0.1], [0.0, 1.0]]))
    (d / "data" / "D.csv").write_text("# contact row\n-1, 0\n")
    (d / "W.txt").write_text("1e-8 0\n0 1e-8\n")
    np.savez(d / "many.npz", F=np.array([[0.01]]), other=np.zeros(3))
    np.savez(d / "one.npz", only=np.array([0.3]))
    text = (MINI.replace("A = [[1, 0.1], [0, 1]]", 'A = "data/A.npy"')
            .replace("D = [[-1, 0]]", 'D = "data/D.csv"')
            .replace("F = [[0.01]]", 'F = { file = "many.npz", key = "F" }')
            .replace("h = [0.3]", 'h = { file = "one.npz" }\n[system.uncertainty]\nW = "W.txt"'))
    (d / "robot.toml").write_text(text)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # read from another working directory: paths are relative to the file, not the cwd
    code = ("import sdlcs, sys; s = sdlcs.load_system(sys.argv[1]); "
            "print(s.A.tolist(), s.D.tolist(), s.F.tolist(), s.h.tolist(), s.W.tolist())")
    r = subprocess.run([sys.executable, "-c", code, str(d / "robot.toml")], cwd=elsewhere, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[[1.0, 0.1], [0.0, 1.0]] [[-1.0, 0.0]] [[0.01]] [0.3] [[1e-08, 0.0], [0.0, 1e-08]]"


def test_steps_share_and_constraint_forms():
    text = MINI + """
[[task.constraints]]
row = "p"
le = 0.31
steps = "0..N-1"
share = "Delta/(4N)"
[[task.constraints]]
name = "terminal"
row = "x2"
ge = -0.1
le = 0.1
steps = "N"
share = 0.05
[[task.constraints]]
a = { p = 1, v = 0.5 }
b = 0.4
steps = "1..2, N"
[[task.constraints]]
a = [0, 1]
ge = -1
steps = [0, 3]
[[task.constraints]]
row = "1"
ge = -1
steps = "all"
share = "0.01*Δ"
"""
    t = loads(text).task
    c = t.constraints
    assert c[0].name == "p" and c[0].steps == (0, 1, 2, 3, 4) and c[0].share == 1 / 20 and c[0].hi == 0.31
    assert c[1].name == "terminal" and np.array_equal(c[1].a, [0, 1]) and c[1].steps == (5,) and c[1].sides == 2
    assert np.array_equal(c[2].a, [1, 0.5]) and c[2].hi == 0.4 and c[2].steps == (1, 2, 5) and c[2].name == "c3"
    assert c[3].lo == -1 and c[3].steps == (0, 3)
    assert c[4].steps == tuple(range(6)) and np.isclose(c[4].share, 0.01) and np.array_equal(c[4].a, [1, 0])
    # the constraints without a share split what is left of Δ/2 over their steps
    left = 0.5 - (c[0].share * 5 + c[1].share * 1 + c[4].share * 6)
    assert np.isclose(c[2].share, left / 5) and np.isclose(c[3].share, left / 5)


def test_shared_entries_by_name_and_index():
    text = """
[system]
states = ["x"]
inputs = ["u"]
contacts = ["left", "right"]
A = 1
B = 1
C = [[1, -1]]
D = [[1], [-1]]
F = { diag = [0.1, 0.1] }
h = [1, 1]
[system.uncertainty]
std_F = { diag = [1e-3, 1e-3] }
std_h = [1e-4, 2e-4]
shared = [["F[left, left]", "F[2,2]"], ["h[1]", "h[right]"]]
"""
    s = loads(text).system
    assert s.shared == ((("F", 0, 0), ("F", 1, 1)), (("h", 0), ("h", 1)))
    assert len(s.uncertain_entries()[0]) == 2


def test_system_include_and_task_for_another_system(tmp_path):
    (tmp_path / "robot.toml").write_text(MINI.split("[task]")[0])
    (tmp_path / "task.toml").write_text('[system]\nfile = "robot.toml"\n\n[task]\nN = 3\nx0 = [0, 0]\nR = 1\n')
    p = load(tmp_path / "task.toml")
    assert p.system.state_names == ("p", "v") and p.task.N == 3
    robot = load_system(tmp_path / "robot.toml")
    assert load(tmp_path / "robot.toml").task is None
    with pytest.raises(FileFormatError, match="no \\[task\\]"):
        load_task(tmp_path / "robot.toml")
    assert load_task(tmp_path / "task.toml", system=robot).N == 3


def test_parameter_overrides_and_their_errors():
    path = EXAMPLES / "block_wall.toml"
    s = load_system(path, k=200)
    assert s.F[0, 0] == 1 / 200
    with pytest.raises(FileFormatError, match="did you mean 'k'"):
        load_system(path, kk=200)
    with pytest.raises(FileFormatError, match="unknown name 'mass'"):
        loads("[parameters]\nm = 1\n" + MINI.replace("F = [[0.01]]", 'F = [["1/mass"]]'))


def test_names_appear_in_errors_tables_and_results():
    bad = MINI.replace("B = [0, 0.1]", "B = [0, 0.1, 3]")
    with pytest.raises(ShapeError, match=r"system\.B: must be 2×1: 2 rows \(one per state: p, v\) and 1 column "
                                         r"\(one per input: u\)"):
        loads(bad)
    with pytest.raises(ModelError, match=r"system\.D\[wall, v\]: is nan"):
        loads(MINI.replace("D = [[-1, 0]]", "D = [[-1, nan]]"))
    with pytest.raises(TaskError, match=r"lambda_u\[wall\]"):
        loads(MINI + "M = 1\nlambda_u = 5\n")
    t = loads(MINI + '[[task.constraints]]\nrow = "p"\nle = 1\nsteps = "N"\n').task
    assert t.inequalities().names == ("p <= 1 @k=5",)


def test_format_version_and_unknown_keys():
    with pytest.raises(FileFormatError, match="reads system file format 1"):
        loads("format = 2\n" + MINI)
    with pytest.raises(FileFormatError) as ei:
        loads(MINI + "epsilon = 0.1\n")
    assert ei.value.field == "task.epsilon" and ei.value.suggestion == "eps"
    assert loads("format = 1\n" + MINI).task.N == 5


# ------------------------------------------------------------------------------ schema

def test_schema_command_and_examples_validate(tmp_path, capsys):
    jsonschema = pytest.importorskip("jsonschema")
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator.check_schema(schema)
    v = jsonschema.Draft202012Validator(schema)
    for f in EXAMPLES.glob("*.toml"):
        assert not list(v.iter_errors(tomllib.loads(f.read_text()))), f
    assert list(v.iter_errors({"task": {"N": 1, "x0": [0], "R": 1, "epsilon": 1}}))
    out = tmp_path / "s.json"
    assert main(["schema", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == schema


def test_docs_complete_example_is_valid(tmp_path):
    text = (ROOT / "docs" / "files.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    full = [b for b in blocks if "[system]" in b and "[task]" in b]
    assert full
    for b in full:
        f = tmp_path / "doc.toml"
        f.write_text(b)
        assert main(["check", str(f)]) == 0


# ------------------------------------------------------------------------- Python API

def test_python_api_reads_like_the_paper(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    system = sdlcs.load_system(EXAMPLES / "block_wall.toml")
    task = sdlcs.load_task(EXAMPLES / "block_wall.toml")
    plan = sdlcs.solve(system, task, delta=0.1)
    assert plan.status in ("optimal", "feasible") and plan.task.delta == 0.1
    ev = sdlcs.evaluate(plan, samples=200, keep_trajectories=True)
    assert ev.trajectories.shape == (200, task.N + 1, 2)
    # the counts agree with the kept trajectories, and the plan is not shown to break Δ
    # (exact binomial: the 99.9 % lower bound of its rate is at most Δ)
    assert ev.violations == round(ev.rate * 200)
    assert clopper_pearson(ev.violations, 200, 0.998)[0] <= 0.1
    for obj in (plan, ev):
        assert "sdlcs" in obj._repr_html_() and "<table>" in obj._repr_html_()
        assert len(repr(obj)) < 200 and "\n" not in repr(obj)
    fig = sdlcs.plot(plan, ev, dt=0.05)
    assert len(fig.axes) == 3  # two constrained states and one input
    labels = [a.get_ylabel() for a in fig.axes]
    assert labels == ["x1: position", "x2: velocity", "u1: push"]
    fig.savefig(tmp_path / "api.png")
    fig2, ax = plt.subplots()
    assert sdlcs.plot(plan, ax=ax, states=["velocity"]) is fig2
    assert sdlcs.plot(plan, sdlcs.evaluate(plan, samples=50), states=[0]).axes
    with pytest.raises(TaskError, match="did you mean 'velocity'"):
        sdlcs.plot(plan, states=["velocty"])
    plt.close("all")


# ------------------------------------------------------- acceptance: a new system, CLI only

def test_new_system_checks_solves_evaluates_and_plots_with_the_cli(tmp_path):
    pytest.importorskip("matplotlib")

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "sdlcs.cli", *args], capture_output=True, text=True,
                              timeout=600, cwd=tmp_path)

    f = str(EXAMPLES / "block_wall.toml")
    r = cli("check", f)
    assert r.returncode == 0, r.stderr
    assert "position, velocity" in r.stdout and "precheck" in r.stdout
    r = cli("solve", f, "--out", "plan.npz", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["system"] == "block and wall"
    r = cli("evaluate", "plan.npz", "--samples", "500", "--keep-trajectories", "--out", "eval.npz", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    # a plan at Δ = 0.1 is not shown to break it: the two-sided 99.8 % interval (so a
    # one-sided 99.9 % lower bound) of its rate starts at or below Δ
    assert out["samples"] == 500 and clopper_pearson(out["violations"], 500, 0.998)[0] <= 0.1
    r = cli("plot", "plan.npz", "--eval", "eval.npz", "--out", "fig.png", "--dt", "0.05")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    r = cli("plot", "plan.npz", "--out", "plan.pdf", "--state", "velocity")
    assert r.returncode == 0 and (tmp_path / "plan.pdf").exists()


def test_soft_landing_script_models_a_system_in_under_40_lines(tmp_path):
    pytest.importorskip("matplotlib")
    script = EXAMPLES / "soft_landing.py"
    assert len(script.read_text().splitlines()) < 40
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                       env={**__import__("os").environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr
    assert "Plan(system='soft landing'" in r.stdout and (tmp_path / "soft_landing.png").exists()


def test_check_reports_system_only_files_and_overrides(tmp_path, capsys):
    (tmp_path / "robot.toml").write_text(MINI.split("[task]")[0])
    assert main(["check", str(tmp_path / "robot.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["system"]["states"] == ["p", "v"] and "no [task]" in out["notes"][0]
    assert main(["check", str(EXAMPLES / "block_wall.toml"), "--set", "k=200", "--delta", "0.2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"]["delta"] == 0.2 and out["precheck"]["ok"]
    assert main(["check", "cartpole"]) == 0  # presets work too
