"""The inputs half of the hardening contract (docs/errors.md, section "Inputs").

Every case runs the real command (``sdlcs.cli.main`` in-process) or the real API call and
checks the exit code or the error class, that the message is one line without a traceback,
that it does not quote what a file holds, and that no file in the working folder was lost
or changed.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

import sdlcs
from sdlcs.cli import main
from sdlcs.errors import ModelTypeError, PlanFileError, SdlcsError, TaskError
from sdlcs.io.files import FileFormatError, load, loads
from sdlcs.io.files.paths import ALLOW_PATH_ENV, PathOutsideError, allowed_roots, allowing, contained_path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
BLOCK = (EXAMPLES / "block_wall.toml").read_text()
SECRET = "SECRET_TOKEN=abc123"


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (symlinks not followed) and the hash of its bytes."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.is_symlink():
            out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def cli(capsys, folder: Path, *args: str) -> tuple[int, str, str]:
    """Run ``sdlcs ARGS`` in-process; check that no file under ``folder`` was lost or changed."""
    before = snapshot(folder)
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    after = snapshot(folder)
    assert {k: v for k, v in after.items() if k in before} == before, "a file was lost or changed"
    return code, cap.out, cap.err.strip()


def assert_one_line(err: str, *absent: str) -> None:
    assert err.startswith("sdlcs: error: "), err
    assert "\n" not in err and "Traceback" not in err, err
    for a in absent:
        assert a not in err, err


@pytest.fixture
def layout(tmp_path):
    """``tmp_path/outside/secret.txt`` (not a matrix) and ``tmp_path/proj/robot.toml`` (a good file)."""
    out = tmp_path / "outside"
    out.mkdir()
    (out / "secret.txt").write_text(SECRET + "\n")
    (out / "secret.csv").write_text(SECRET + "\n")
    (out / "D.csv").write_text("-1, 0\n")
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "robot.toml").write_text(BLOCK)
    return tmp_path


def with_D(layout: Path, value: str, name: str = "robot.toml", where: str = "proj") -> Path:
    f = layout / where / name
    f.parent.mkdir(parents=True, exist_ok=True)
    assert "D = [[-1, 0]]" in BLOCK
    f.write_text(BLOCK.replace("D = [[-1, 0]]", f"D = {value}"))
    return f


# --------------------------------------------------------------------------- containment


@pytest.mark.parametrize("value", ['"../outside/secret.txt"', '"../outside/D.csv"', '{ file = "../outside/D.csv" }',
                                   '"sub/../../outside/D.csv"'])
def test_dotdot_matrix_path_is_refused_before_reading(layout, capsys, value):
    f = with_D(layout, value)
    with pytest.raises(PathOutsideError) as ei:
        load(f)
    assert ei.value.field == "system.D" and ei.value.path == str(f)
    assert "outside the folder of the file" in str(ei.value) and "--allow-path" in str(ei.value)
    code, _, err = cli(capsys, layout, "check", f)
    assert code == 2
    assert_one_line(err, SECRET, "SECRET")


def test_absolute_matrix_path_outside_is_refused(layout, capsys):
    f = with_D(layout, json.dumps(str(layout / "outside" / "D.csv")))
    code, _, err = cli(capsys, layout, "check", f)
    assert code == 2 and "system.D" in err and "outside the folder" in err
    assert_one_line(err)
    # an absolute path inside the folder is fine
    (layout / "proj" / "D.csv").write_text("-1, 0\n")
    g = with_D(layout, json.dumps(str(layout / "proj" / "D.csv")), name="abs_inside.toml")
    assert np.array_equal(load(g).system.D, [[-1.0, 0.0]])


def test_symlink_out_of_the_folder_is_refused(layout, capsys):
    proj = layout / "proj"
    (proj / "D.csv").symlink_to(layout / "outside" / "secret.csv")
    (proj / "passwd.csv").symlink_to("/etc/passwd")
    for target in ("D.csv", "passwd.csv"):
        f = with_D(layout, f'"{target}"', name=f"link_{target}.toml")
        code, _, err = cli(capsys, layout, "check", f)
        assert code == 2 and "is a symlink that points outside the folder" in err, err
        assert_one_line(err, SECRET, "root:")
    # a symlink that stays inside the folder is followed
    (proj / "real.csv").write_text("-1, 0\n")
    (proj / "inside.csv").symlink_to(proj / "real.csv")
    assert np.array_equal(load(with_D(layout, '"inside.csv"', name="in.toml")).system.D, [[-1.0, 0.0]])
    # and a folder that is itself a symlink out is refused too
    (proj / "linked").symlink_to(layout / "outside")
    with pytest.raises(PathOutsideError, match="symlink"):
        load(with_D(layout, '"linked/D.csv"', name="dirlink.toml"))


def test_system_file_chains_stay_in_each_folder(layout, capsys):
    proj = layout / "proj"
    sub = proj / "sub"
    sub.mkdir()
    (sub / "base.toml").write_text(BLOCK)
    (proj / "D.csv").write_text("-1, 0\n")
    top = proj / "top.toml"
    top.write_text(BLOCK.split("[system]")[0] + '[system]\nfile = "sub/base.toml"\n\n[task]' + BLOCK.split("[task]")[1])
    assert load(top).system.nx == 2  # deeper is fine
    # the included file names a matrix one level up: outside *its* folder, although inside the top one
    (sub / "base.toml").write_text(BLOCK.replace("D = [[-1, 0]]", 'D = "../D.csv"'))
    with pytest.raises(PathOutsideError) as ei:
        load(top)
    assert str(sub / "base.toml") in str(ei.value) and ei.value.field == "system.D"
    assert load(top, allow_paths=[proj]).system.nx == 2
    code, _, err = cli(capsys, layout, "check", top)
    assert code == 2 and "base.toml: system.D" in err
    assert_one_line(err)
    assert cli(capsys, layout, "check", top, "--allow-path", proj)[0] == 0
    # file = chains out of the folder, relative and absolute, are refused before the file is opened
    for name, target in (("up.toml", "../outside/x.toml"), ("etc.toml", "/etc/os-release"),
                         ("far.toml", "../../../../../../../etc/passwd")):
        f = proj / name
        f.write_text(f'[system]\nfile = "{target}"\n')
        code, _, err = cli(capsys, layout, "check", f)
        assert code == 2 and "system.file: the system file" in err and "outside the folder" in err, err
        assert_one_line(err, "root:", "NAME=")
    # a chain that leaves through an included file
    (sub / "hop.toml").write_text('[system]\nfile = "../../outside/x.toml"\n')
    (layout / "outside" / "x.toml").write_text(BLOCK)
    f = proj / "hop_top.toml"
    f.write_text('[system]\nfile = "sub/hop.toml"\n')
    with pytest.raises(PathOutsideError, match="hop.toml: system.file"):
        load(f)
    assert load(f, allow_paths=[layout / "outside"]).system.nx == 2


def test_allow_path_widens_only_what_it_names(layout, capsys):
    f = with_D(layout, '"../outside/D.csv"')
    assert cli(capsys, layout, "check", f, "--allow-path", layout / "outside")[0] == 0
    assert os.environ.get(ALLOW_PATH_ENV) is None  # restored after the command
    code, _, err = cli(capsys, layout, "check", f, "--allow-path", layout / "proj")
    assert code == 2 and "outside the folder" in err
    code, _, err = cli(capsys, layout, "check", f, "--allow-path", layout / "nowhere")
    assert code == 2 and "--allow-path" in err and "no such folder" in err
    assert_one_line(err)
    # in Python
    assert load(f, allow_paths=[layout / "outside"]).system.D.shape == (1, 2)
    assert loads(f.read_text(), base=layout / "proj", allow_paths=[layout / "outside"]).system.D.shape == (1, 2)
    with pytest.raises(PathOutsideError):
        loads(f.read_text(), base=layout / "proj")
    assert sdlcs.load_system(f, allow_paths=[layout / "outside"]).nx == 2
    assert sdlcs.load_task(f, allow_paths=[layout / "outside"]).N == 20
    assert sdlcs.load_preset(f, allow_paths=[layout / "outside"]).task.N == 20


def test_allowing_passes_folders_to_worker_processes_and_restores(tmp_path, monkeypatch):
    monkeypatch.delenv(ALLOW_PATH_ENV, raising=False)
    with allowing([tmp_path]):
        assert os.environ[ALLOW_PATH_ENV] == str(tmp_path.resolve())
        assert allowed_roots() == (tmp_path.resolve(),)
        with allowing([tmp_path / ".."]):
            assert allowed_roots() == (tmp_path.parent.resolve(), tmp_path.resolve())
        assert allowed_roots() == (tmp_path.resolve(),)
    assert ALLOW_PATH_ENV not in os.environ


def test_contained_path_is_one_rule_for_any_table(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "m.npy").write_bytes(b"")
    assert contained_path("m.npy", tmp_path / "a", what="mesh") == (tmp_path / "a" / "m.npy").resolve()
    assert contained_path(".", tmp_path / "a", what="folder") == (tmp_path / "a").resolve()
    with pytest.raises(PathOutsideError, match=r"^x\.toml: drake\.urdf: the mesh '\.\./b' is outside") as ei:
        contained_path("../b", tmp_path / "a", what="mesh", where="x.toml: drake.urdf: ", field="drake.urdf")
    assert ei.value.field == "drake.urdf" and isinstance(ei.value, FileFormatError)
    assert contained_path("../b", tmp_path / "a", what="mesh", allow=[tmp_path]) == (tmp_path / "b").resolve()
    # a prefix of the folder's name is not inside it
    (tmp_path / "ab").mkdir()
    with pytest.raises(PathOutsideError):
        contained_path("../ab/x", tmp_path / "a", what="mesh")


# --------------------------------------------------------------------------- what errors quote


@pytest.mark.parametrize("content,frag", [
    (SECRET + "\n", "line 1, column 1: is not a number"),
    ("1, 2\n# comment\n3, SECRET\n", "line 3, column 2: is not a number"),
    ("1, 2\n3\n", "line 2 has 1 columns, line 1 has 2"),
    ("1,,2\n", "line 1, column 2: is empty"),
    ("# nothing\n\n", "holds no numbers"),
    (b"\xff\xfeSECRET", "not UTF-8 text"),
])
def test_matrix_text_errors_name_line_and_column_not_the_text(tmp_path, capsys, content, frag):
    m = tmp_path / "D.csv"
    m.write_bytes(content if isinstance(content, bytes) else content.encode())
    f = tmp_path / "robot.toml"
    f.write_text(BLOCK.replace("D = [[-1, 0]]", 'D = "D.csv"'))
    with pytest.raises(SdlcsError) as ei:
        load(f)
    assert frag in str(ei.value) and "'D.csv'" in str(ei.value), str(ei.value)
    code, _, err = cli(capsys, tmp_path, "check", f)
    assert code == 2
    assert_one_line(err, "SECRET")


def test_npy_errors_do_not_quote_the_header(tmp_path, capsys):
    m = tmp_path / "D.npy"
    m.write_bytes(b"\x93NUMPY\x01\x00\x20\x00{'descr': 'SECRET', 'fortran_order': False, 'shape': (2,), }\n")
    f = tmp_path / "robot.toml"
    f.write_text(BLOCK.replace("D = [[-1, 0]]", 'D = "D.npy"'))
    code, _, err = cli(capsys, tmp_path, "check", f)
    assert code == 2 and "'D.npy' is not a valid numpy file" in err
    assert_one_line(err, "SECRET", "descr")
    np.save(m, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    code, _, err = cli(capsys, tmp_path, "check", f)
    assert code == 2 and "pickled" in err
    assert_one_line(err)


@pytest.mark.parametrize("text,frag", [
    (f"{SECRET}\n", "Invalid value (at line 1, column 14)"),
    ("[secret_table]\na = 1\n[secret_table]\n", "a table or key is declared twice (at line 3, column"),
    ("x = { secret = 1, secret = 2 }\n", "a key appears twice in an inline table (at line 1"),
    ("x = 1\n\x01secret = 2\n", "(at line 2, column 1)"),
])
def test_toml_errors_give_line_and_column_not_the_text(tmp_path, capsys, text, frag):
    f = tmp_path / "robot.toml"
    f.write_text(text)
    with pytest.raises(FileFormatError) as ei:
        load(f)
    assert frag in str(ei.value) and "not valid TOML" in str(ei.value), str(ei.value)
    code, _, err = cli(capsys, tmp_path, "check", f)
    assert code == 2
    assert_one_line(err, "secret", "SECRET")


def test_a_utf8_byte_order_mark_is_accepted(tmp_path, capsys):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + BLOCK.encode())
    assert load(f).system.nx == 2
    assert cli(capsys, tmp_path, "check", f)[0] == 0
    m = tmp_path / "D.csv"
    m.write_bytes(b"\xef\xbb\xbf-1, 0\n")
    g = tmp_path / "bom_csv.toml"
    g.write_bytes(b"\xef\xbb\xbf" + BLOCK.replace("D = [[-1, 0]]", 'D = "D.csv"').encode())
    assert np.array_equal(load(g).system.D, [[-1.0, 0.0]])


# --------------------------------------------------------------------------- numbers and expressions


@pytest.mark.parametrize("text,names,value", [
    ("1e2", {"e2": 7.0}, 100.0),          # a parameter named e2 does not change a number
    ("1e2*m", {"m": 2.0}, 200.0),         # and without one the number is not 'unknown name e2'
    ("1E2", {"E2": 7.0}, 100.0),
    ("2.5e-3", {"e": 1.0}, 0.0025),
    (".5e+1", {}, 5.0),
    ("1.e2", {}, 100.0),
    ("2e3x", {"x": 3.0}, 6000.0),         # scientific notation, then implicit multiplication
    ("2e", {"e": 5.0}, 10.0),             # no exponent digits: 2 times the parameter e
    ("4N", {"N": 3.0}, 12.0),
    ("1e-3*Delta", {"Delta": 0.5}, 5e-4),
])
def test_scientific_notation_is_a_number_in_expressions(text, names, value):
    from sdlcs.io.files import evaluate_expression

    assert evaluate_expression(text, names) == value


def test_scientific_notation_is_a_number_everywhere_in_a_file(tmp_path, capsys):
    text = BLOCK.replace("b = 0.5 ", "b = 0.5\ne2 = 7.0\n").replace('F = [["1/k"]]', 'F = [["1e-2"]]')
    text = text.replace('le = "p_wall + 0.06"', 'le = "3e-1 + 6e-2"').replace('share = "Delta/40"',
                                                                              'share = "2.5e-2*Delta"')
    text = text.replace('steps = "N-4..N"', 'steps = "2e1-4..2e1"').replace("k = 100.0", 'k = "1e2"')
    f = tmp_path / "sci.toml"
    f.write_text(text)
    prob = load(f)
    assert prob.system.F[0, 0] == 0.01 and prob.parameters["k"] == 100.0
    cons = prob.task.constraints
    assert cons[0].hi == pytest.approx(0.36) and cons[1].steps == tuple(range(16, 21))
    assert cons[1].share == 0.025
    (tmp_path / "F.csv").write_text("1e-2\n")
    g = tmp_path / "sci_csv.toml"
    g.write_text(text.replace('F = [["1e-2"]]', 'F = "F.csv"'))
    assert load(g).system.F[0, 0] == 0.01
    # --set takes it too, as JSON or as an expression string
    assert cli(capsys, tmp_path, "check", f, "--set", "k=1e2", "--set", 'm="1e0"')[0] == 0
    assert cli(capsys, tmp_path, "check", "cartpole", "--set", "u_max=4e0", "--set", "eps=3e-3")[0] == 0


@pytest.mark.parametrize("value,loc,frag", [
    ('"10**200*10**200"', "parameters.k", "overflows"),
    ('"1e308*10"', "parameters.k", "overflows"),
    ('"1/5e-324"', "parameters.k", "overflows"),
    ('"exp(1000)"', "parameters.k", "overflows"),
    ('"1e400"', "parameters.k", "overflows"),
    ('"inf - inf"', "parameters.k", "NaN"),
    # an infinite k (TOML reads 1e400 as inf) may not vanish into F = 1/k = 0
    ("1e400", "system.F[1,1]", "only because a value in it is infinite"),
    ('"inf"', "system.F[1,1]", "only because a value in it is infinite"),
])
def test_an_expression_that_is_not_finite_is_refused(tmp_path, capsys, value, loc, frag):
    """k = "10**200*10**200" gave inf, so F = 1/k = 0, and 'sdlcs check' passed it."""
    f = tmp_path / "robot.toml"
    f.write_text(BLOCK.replace("k = 100.0 ", f"k = {value} "))
    with pytest.raises(FileFormatError) as ei:
        load(f)
    assert loc in str(ei.value) and frag in str(ei.value), str(ei.value)
    code, _, err = cli(capsys, tmp_path, "check", f)
    assert code == 2
    assert_one_line(err)


def test_an_overflowing_entry_is_refused_but_inf_stays_where_it_is_allowed(tmp_path, capsys):
    f = tmp_path / "robot.toml"
    f.write_text(BLOCK.replace('F = [["1/k"]]', 'F = [["1e200*1e200"]]'))
    with pytest.raises(FileFormatError, match=r"system\.F\[1,1\].*overflows"):
        load(f)
    f.write_text(BLOCK.replace("u_max = 10", 'u_max = "inf"'))
    assert load(f).task.u_max == np.inf
    # an infinite parameter may be a bound (as u_max = "u_max" in examples/cartpole.toml) ...
    code, _, err = cli(capsys, tmp_path, "check", EXAMPLES / "cartpole.toml", "--set", "u_max=inf")
    assert code == 0, err
    # ... but not vanish into a finite entry (JSON reads 1e400 as inf)
    code, _, err = cli(capsys, tmp_path, "check", f, "--set", "k=1e400")
    assert code == 2 and "system.F[1,1]" in err and "infinite" in err
    assert_one_line(err)
    code, _, err = cli(capsys, tmp_path, "check", f, "--set", "k=NaN")
    assert code == 2 and "parameters.k: the override is nan" in err


# --------------------------------------------------------------------------- --set and preset choices


@pytest.mark.parametrize("system", ["cartpole", str(EXAMPLES / "cartpole.toml")])
@pytest.mark.parametrize("value,frags", [
    ("N=0", ["N", "at least 1"]),
    ("N=2.5", ["N", "integer"]),
    ('N="abc"', ["N", "integer"]),
    ('u_max={"a":1}', ["u_max"]),
    ("u_max=NaN", ["u_max", "nan"]),
    ("x0=[1,2]", ["--set x0", "list of 4 numbers", "cart position, pole angle, cart velocity, pole rate",
                  "got a list of 2 numbers"]),
    ("x0=[0,0,NaN,0]", ["--set x0[cart velocity]", "nan"]),
    ("Q=[[1,2],[3,4]]", ["--set Q", "must be 4×4"]),
    ("R=-1", ["R"]),
    ('lambda_u=[1,2,3]', ["--set lambda_u", "one per contact: wall 1, wall 2"]),
    ("std_F=-1", ["--set std_F[wall 1, wall 1]", "negative"]),
    ("W=[[1,2],[2,1]]", ["--set W", "must be 4×4"]),
    ('state_names=["a"]', ["--set state_names", "4 names"]),
    ("u_mx=3", ["--set u_mx: unknown key", "did you mean 'u_max'?"]),
])
def test_set_values_are_named_by_their_key(capsys, tmp_path, system, value, frags):
    code, out, err = cli(capsys, tmp_path, "solve", system, "--set", value)
    assert code == 2 and not out
    assert_one_line(err, "object cannot be interpreted", "unsupported operand", "bad operand", "Traceback")
    for frag in frags:
        assert frag in err, (frag, err)
    if value.startswith(("u_max=NaN",)):
        assert "u_min" not in err
    if value.startswith("x0="):
        assert "Q" not in err


def test_set_task_fields_work_on_files_as_on_presets(capsys, tmp_path):
    """`--set eps=0.003` and `--set delta=0.2` on examples/cartpole.toml (they were 'unknown key')."""
    from sdlcs.cli import build_problem

    f = EXAMPLES / "cartpole.toml"
    for name in ("cartpole", str(f)):
        _, system, task = build_problem(name, ["eps=0.003", "delta=0.2", "N=12", "x0=0", "Q=2", "u_max=inf"], None,
                                        None)
        assert task.eps == 0.003 and task.delta == 0.2 and task.N == 12
        assert np.array_equal(task.x0, np.zeros(4)) and np.array_equal(task.Q, 2 * np.eye(4))
        assert max(max(c.steps) for c in task.constraints) == 12  # the file's steps follow its N
    code, out, err = cli(capsys, tmp_path, "solve", f, "--set", "eps=0.003", "--set", "delta=0.2",
                         "--out", tmp_path / "plan.npz", "--json")
    assert code == 0, err
    plan = sdlcs.Plan.load(tmp_path / "plan.npz")
    assert plan.task.eps == 0.003 and plan.task.delta == 0.2 and json.loads(out)["delta"] == 0.2


def test_set_conflicts_are_refused(capsys, tmp_path):
    for args in (["--set", "N=3", "--set", "N=4"], ["--set", "delta=0.2", "--delta", "0.3"],
                 ["--set", "eps=0.01", "--eps", "0.02"]):
        code, _, err = cli(capsys, tmp_path, "check", "cartpole", *args)
        assert code == 2 and ("given twice" in err or "give it once" in err), err
        assert_one_line(err)
    assert cli(capsys, tmp_path, "check", "cartpole", "--set", "N=3", "--set", "N=3")[0] == 0


@pytest.mark.parametrize("preset,kw,frag", [
    ("cartpole", {"N": 0}, "horizon N must be at least 1"),
    ("cartpole", {"N": 20.0}, "N must be a whole number"),
    ("cartpole", {"dt": 0}, "dt must be a positive"),
    ("cartpole", {"k1": float("inf")}, "k1 must be a positive finite"),
    ("cartpole", {"u_max": -1}, "u_max must be positive"),
    ("cartpole", {"u_max": "inf"}, "u_max must be a positive number or inf, got str"),
    ("cartpole", {"noise_std": -1e-4}, "noise_std must be a finite number >= 0"),
    ("sliding_box", {"mu": float("nan")}, "mu must be a number >= 0, got nan"),
    ("sliding_box", {"psi_model": "ful"}, "psi_model must be one of"),
    ("dual_manipulators", {"share_stiffness_draw": "yes"}, "share_stiffness_draw must be true or false"),
    ("dual_manipulators", {"alpha": 0}, "alpha must be a positive"),
])
def test_presets_check_their_own_choices(preset, kw, frag):
    with pytest.raises(SdlcsError) as ei:
        sdlcs.get_preset(preset, **kw)
    assert f"preset {preset!r}: " in str(ei.value) and frag in str(ei.value), str(ei.value)
    assert str(ei.value).count("preset ") == 1


def test_dual_manipulators_without_stiffness_noise_has_no_shared_draw():
    assert sdlcs.get_preset("dual_manipulators", inv_k_std=0.0).system.shared == ()
    assert len(sdlcs.get_preset("dual_manipulators").system.shared) == 1


# --------------------------------------------------------------------------- plan and evaluation files


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """Plans of the sliding box and the cartpole (saved), and an evaluation of the sliding-box plan."""
    from sdlcs.api import plan_from_result
    from conftest import reference_solve

    d = tmp_path_factory.mktemp("plans")
    out = {}
    for name in ("sliding_box", "cartpole"):
        c, r = reference_solve(name, 0.1)
        out[name] = plan_from_result(c, r)
        out[name].save(d / f"{name}.npz")
    ev = sdlcs.evaluate(out["sliding_box"], 200, seed=1, keep_trajectories=True)
    ev.save(d / "sb_eval.npz")
    sdlcs.evaluate(out["cartpole"], 100, seed=1).save(d / "cp_eval.npz")
    out["dir"] = d
    return out


def _parts(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads(arrays.pop("__manifest__").tobytes().decode())


def _write(path: Path, arrays: dict[str, np.ndarray], man: dict, twin: bool = True) -> Path:
    text = json.dumps(man, indent=1, sort_keys=True)
    np.savez(path, **arrays, __manifest__=np.frombuffer(text.encode(), dtype=np.uint8))
    if twin:
        path.with_suffix(".json").write_text(text + "\n")
    return path


def _edited(plans, tmp_path: Path, name: str = "sliding_box", arrays: dict | None = None, **man_changes) -> Path:
    a, m = _parts(plans["dir"] / f"{name}.npz")
    a.update(arrays or {})
    for key, v in man_changes.items():
        node = m
        *head, last = key.split("__")
        for h in head:
            node = node[h]
        if v is None:
            node.pop(last)
        else:
            node[last] = v
    return _write(tmp_path / "edited.npz", a, m)


def check_refused(capsys, tmp_path, path: Path, *frags: str) -> None:
    with pytest.raises(PlanFileError) as ei:
        sdlcs.Plan.load(path)
    for f in frags:
        assert f in str(ei.value), (f, str(ei.value))
    for args in (["evaluate", path, "--samples", "10"], ["plot", path, "--out", tmp_path / "fig.png"]):
        code, out, err = cli(capsys, tmp_path, *args)
        assert code == 2 and not (tmp_path / "fig.png").exists(), err
        assert_one_line(err, "Traceback", "RuntimeWarning")


def test_a_good_plan_and_its_twin_load(plans, tmp_path, capsys):
    p = sdlcs.Plan.load(plans["dir"] / "sliding_box.npz")
    np.testing.assert_array_equal(p.u, plans["sliding_box"].u)
    # a plan travels without its .json
    a, m = _parts(plans["dir"] / "sliding_box.npz")
    alone = _write(tmp_path / "alone.npz", a, m, twin=False)
    assert sdlcs.Plan.load(alone).N == 20


@pytest.mark.parametrize("edit,frags", [
    ("version", ["disagrees with the manifest inside", "first at format"]),
    ("truncated", ["is not valid JSON (line", "is it truncated?"]),
    ("delta", ["first at task.delta"]),
])
def test_the_json_twin_is_read_and_must_agree(plans, tmp_path, capsys, edit, frags):
    a, m = _parts(plans["dir"] / "sliding_box.npz")
    path = _write(tmp_path / "p.npz", a, m)
    twin = path.with_suffix(".json")
    text = twin.read_text()
    if edit == "version":
        twin.write_text(text.replace('"format": "1.0"', '"format": "2.0"'))
    elif edit == "truncated":
        twin.write_text(text[: len(text) // 2])
    else:
        other = json.loads(text)
        other["task"]["delta"] = 0.2
        twin.write_text(json.dumps(other))
    check_refused(capsys, tmp_path, path, *frags)


@pytest.mark.parametrize("case,frags", [
    ("x-shape", ["the array x is 3×2", "N=20 steps", "21×2"]),
    ("u-nan", ["u[0, 0] is not finite", "re-create it"]),
    ("u-huge", ["u[0, 0] is larger than 1e+100"]),
    ("u-edited", ["does not satisfy its own model", "planned gaps"]),
    ("x-edited", ["does not satisfy its own model", "initial state"]),
    ("z-not-binary", ["modes z are not all 0 or 1"]),
    ("nx", ["describes system 'sliding_box' with nx=3", "its A is 2×2, not 3×3"]),
    ("N", ["the array x is 21×2", "N=30 steps", "31×2"]),
    ("N-short", ["its task is not a valid task", "outside 0..N=10"]),
    ("names", ["names 3 states"]),
    ("nodes-missing", ["the manifest: nodes: required field is missing"]),
    ("nodes-text", ["the manifest: nodes: expected an integer"]),
    ("status", ["the manifest: status"]),
    ("other-system", ["its task is not a valid task of system"]),
])
def test_plans_that_are_not_plans_are_refused_on_load(plans, tmp_path, capsys, case, frags):
    a, _ = _parts(plans["dir"] / "sliding_box.npz")
    ca, cm = _parts(plans["dir"] / "cartpole.npz")
    u = a["u"].copy()
    edits = {
        "x-shape": dict(arrays={"x": a["x"][:3]}),
        "u-nan": dict(arrays={"u": np.full_like(u, np.nan)}),
        "u-huge": dict(arrays={"u": np.full_like(u, 1e300)}),
        "u-edited": dict(arrays={"u": u + 0.5}),
        "x-edited": dict(arrays={"x": a["x"] + 0.1}),
        "z-not-binary": dict(arrays={"z": a["z"] * 0.5}),
        "nx": dict(system__nx=3),
        "N": dict(task__N=30),
        "N-short": dict(task__N=10),
        "names": dict(system__state_names=["a", "b", "c"]),
        "nodes-missing": dict(nodes=None),
        "nodes-text": dict(nodes="12"),
        "status": dict(status="infeasible"),
        # the cartpole's system arrays with the sliding box's manifest: 'another system'
        "other-system": dict(arrays={k: v for k, v in ca.items() if k.startswith("system.")}, system=cm["system"]),
    }[case]
    check_refused(capsys, tmp_path, _edited(plans, tmp_path, **edits), *frags)


def test_plan_file_limits_and_kinds(plans, tmp_path, capsys):
    from sdlcs.io.npz import load_npz

    with pytest.raises(PlanFileError, match="unpacks to more than"):
        load_npz(plans["dir"] / "sliding_box.npz", "plan", "1.0", "", max_bytes=1000)
    (tmp_path / "afolder.npz").mkdir()
    with pytest.raises(PlanFileError, match="is a folder"):
        sdlcs.Plan.load(tmp_path / "afolder.npz")
    with pytest.raises(ModelTypeError):
        sdlcs.Plan.load(None)
    a, m = _parts(plans["dir"] / "sliding_box.npz")
    a["x"] = np.array(["SECRET"] * 3)
    check_refused(capsys, tmp_path, _write(tmp_path / "text.npz", a, m), "the array 'x' holds")
    bad = tmp_path / "bad_manifest.npz"
    np.savez(bad, **{k: v for k, v in _parts(plans["dir"] / "sliding_box.npz")[0].items()},
             __manifest__=np.frombuffer(b'{"kind": "sdlcs.plan", SECRET', dtype=np.uint8))
    check_refused(capsys, tmp_path, bad, "the manifest is not valid JSON (line 1, column")


def test_evaluation_files_are_checked_on_load(plans, tmp_path, capsys):
    good = plans["dir"] / "sb_eval.npz"
    assert sdlcs.Evaluation.load(good).samples == 200
    a, m = _parts(good)
    cases = [({"samples": None}, {}, "samples: required field is missing"),
             ({"violations": 100000}, {}, "do not agree with its 200 samples"),
             ({}, {"mean": a["mean"][:5]}, "but an evaluation of 200 samples of a plan with N=4 steps"),
             ({}, {"trajectories": a["trajectories"][:10]}, "the array trajectories is"),
             ({}, {"per_step": a["per_step"] + 2}, "not all in [0, 1]")]
    for mc, ac, frag in cases:
        mm, aa = json.loads(json.dumps(m)), dict(a)
        for k, v in mc.items():
            if v is None:
                mm.pop(k)
            else:
                mm[k] = v
        aa.update(ac)
        path = _write(tmp_path / "e.npz", aa, mm)
        with pytest.raises(PlanFileError, match=frag.replace("[", r"\[").replace("]", r"\]")):
            sdlcs.Evaluation.load(path)
        code, _, err = cli(capsys, tmp_path, "plot", plans["dir"] / "sliding_box.npz", "--eval", path, "--out",
                           tmp_path / "f.png")
        assert code == 2 and not (tmp_path / "f.png").exists()
        assert_one_line(err)


def test_plot_refuses_an_evaluation_of_another_plan(plans, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    d = plans["dir"]
    code, _, err = cli(capsys, tmp_path, "plot", d / "sliding_box.npz", "--eval", d / "cp_eval.npz", "--out",
                       tmp_path / "mixed.png")
    assert code == 2 and not (tmp_path / "mixed.png").exists()
    assert "evaluation is of another plan (system 'cartpole'" in err and "sliding_box" in err
    assert_one_line(err)
    assert cli(capsys, tmp_path, "plot", d / "sliding_box.npz", "--eval", d / "sb_eval.npz", "--out",
               tmp_path / "ok.png")[0] == 0
    from sdlcs.report.plotting import plot

    with pytest.raises(TaskError, match="another plan"):
        plot(plans["cartpole"], sdlcs.Evaluation.load(d / "sb_eval.npz"))
    with pytest.raises(ModelTypeError, match="plan must be an sdlcs.Plan"):
        plot(None)


# --------------------------------------------------------------------------- evaluate: arguments and limits


@pytest.mark.parametrize("kw,err,frag", [
    ({"plan": None}, ModelTypeError, "plan must be an sdlcs.Plan"),
    ({"plan": "plan.npz"}, ModelTypeError, "got str"),
    ({"system": "cartpole"}, ModelTypeError, "system must be an sdlcs.SDLCS or None"),
    ({"other_preset": True}, TaskError, "system 'cartpole' has nx=4, nu=1, nc=2, but the plan was made for "
                                        "'sliding_box' with nx=2, nu=1, nc=3"),
    ({"seed": -1}, TaskError, "seed: must be an integer in [0, 2000000000]"),
    ({"seed": 1.5}, ModelTypeError, "seed: must be an integer in [0, 2000000000]"),
    ({"seed": 2_000_000_001}, TaskError, "seed: must be an integer in [0, 2000000000]"),
    ({"samples": 10 ** 12}, TaskError, "more than the limit of 1e+10"),
    ({"samples": 2.0}, TaskError, "samples must be a positive integer"),
    ({"confidence": "0.9"}, TaskError, "confidence must be a number in (0, 1)"),
    ({"jobs": 0}, TaskError, "jobs must be an integer >= 1"),
    ({"chunk_blocks": 1.5}, TaskError, "chunk_blocks must be an integer >= 1"),
    ({"samples": 10 ** 9, "keep_trajectories": True}, TaskError, "GiB, more than the limit of 4 GiB"),
])
def test_evaluate_refuses_bad_arguments_before_any_work(plans, kw, err, frag):
    kw = dict(kw)
    plan = kw.pop("plan", plans["sliding_box"])
    if kw.pop("other_preset", False):
        kw["system"] = sdlcs.get_preset("cartpole").system
    kw.setdefault("samples", 100)
    with pytest.raises(err) as ei:
        sdlcs.evaluate(plan, **kw)
    assert frag in str(ei.value) and "\n" not in str(ei.value), str(ei.value)


def test_cli_evaluate_refuses_an_absurd_sample_count_at_once(plans, tmp_path, capsys):
    code, out, err = cli(capsys, tmp_path, "evaluate", plans["dir"] / "sliding_box.npz", "--samples",
                         "1000000000000")
    assert code == 2 and "--samples: must be in [1, 10000000000], got 1000000000000" in err and not out
    assert "\n" not in err and "Traceback" not in err, err


def test_evaluation_chunks_are_made_lazily_and_folded_in_order():
    from sdlcs.evaluation.montecarlo import BLOCK, _Blocks, _Fold

    big = _Blocks(model=None, seed=0, samples=10 ** 10, chunk_blocks=4, keep=False)
    assert len(big) == -(-(-(-10 ** 10 // BLOCK)) // 4)  # no list of 2.4 million blocks is built
    last = big[-1][2]
    assert last[-1] == (-(-10 ** 10 // BLOCK) - 1, 10 ** 10 - (-(-10 ** 10 // BLOCK) - 1) * BLOCK)
    fold = _Fold(keep=False)
    rng = np.random.default_rng(0)

    def res(i):
        x = rng.standard_normal((7, 3, 2))
        return [{"n": 7, "violations": i, "per_ineq": np.array([i]), "first_counts": np.array([0]),
                 "step_counts": np.zeros(3, np.int64), "unsolved": 0, "choices": 0, "choice_samples": 0,
                 "ambiguous": 0, "ambiguous_samples": 0, "sum_x": x.sum(axis=0), "lam_min": 1.0, "w_min": 1.0,
                 "comp_max": 0.0, "sum_d": x.sum(axis=0), "sum_dd": np.einsum("ski,skj->kij", x, x)}]
    chunks = [res(i) for i in range(4)]
    for i in (2, 0, 3, 1):  # arrival out of order
        fold.arrive(i, chunks[i])
    assert fold.next == 4 and all(c == [] for c in chunks)  # folded, and the stored results freed
    assert fold.tot["violations"] == 0 + 1 + 2 + 3 and fold.moments[0] == 28


# --------------------------------------------------------------------------- covariance


def _exact_cov(x: np.ndarray) -> np.ndarray:
    """The sample covariance in exact rational arithmetic (the oracle)."""
    from fractions import Fraction

    rows = [[Fraction(float(v)) for v in r] for r in x]
    n, d = len(rows), len(rows[0])
    mean = [sum(r[j] for r in rows) / n for j in range(d)]
    return np.array([[float(sum((r[i] - mean[i]) * (r[j] - mean[j]) for r in rows) / (n - 1)) for j in range(d)]
                     for i in range(d)])


@pytest.mark.parametrize("offset,spread", [(1e8, 1e-3), (1e6, 0.0), (-3e4, 1e-7), (0.0, 1.0)])
def test_merged_covariance_is_exact_for_large_means_and_small_spread(offset, spread):
    from sdlcs.evaluation.montecarlo import block_moments, deviation_sums, merge_moments

    rng = np.random.default_rng(5)
    x = offset + spread * rng.standard_normal((300, 1, 3))
    x[:, 0, 2] = offset  # a state without any spread, as the dual manipulators' arms
    oracle = _exact_cov(x[:, 0, :])
    acc = None
    for lo, hi in ((0, 128), (128, 129), (129, 300)):  # uneven blocks, one of a single sample
        c = x[0]  # any fixed centre near the mean, the same for all blocks (evaluate takes the plan's x̄)
        ds = deviation_sums(x[lo:hi], c)
        mb = block_moments(hi - lo, ds["sum_d"], ds["sum_dd"])
        acc = (hi - lo, mb["mean_b"], mb["m2"]) if acc is None else merge_moments(*acc, hi - lo, mb["mean_b"],
                                                                                    mb["m2"])
    cov = acc[2][0] / (acc[0] - 1)
    assert acc[0] == 300
    scale = max(spread ** 2, 1e-300)
    np.testing.assert_allclose(cov, oracle, rtol=1e-12, atol=1e-14 * scale)
    assert np.all(np.diag(cov) >= 0) and cov[2, 2] == 0.0
    # the raw formula E[x x'] - E[x] E[x]' fails where the oracle is exact (so this test can fail)
    raw = (np.einsum("si,sj->ij", x[:, 0], x[:, 0]) - 300 * np.outer(x[:, 0].mean(0), x[:, 0].mean(0))) / 299
    if offset >= 1e6 and spread > 0:
        assert np.abs(raw - oracle).max() > 1e3 * max(np.abs(oracle).max(), 1e-300)


def test_evaluation_covariance_of_the_dual_manipulators_has_no_negative_variance():
    """Evaluation.cov had negative variances for the arm states (large means, no spread): cancellation."""
    from sdlcs.api import plan_from_result
    from conftest import reference_solve

    plan = plan_from_result(*reference_solve("dual_manipulators", 0.3))
    ev = sdlcs.evaluate(plan, 2 * 4096 + 321, seed=3, keep_trajectories=True)
    var = np.diagonal(ev.cov, axis1=1, axis2=2)
    assert (var >= 0).all() and np.isfinite(np.sqrt(var)).all()
    for s in (2, 4):  # the arm positions are driven by u alone: no spread at all
        assert np.abs(var[:, s]).max() <= 1e-24 * max(1.0, np.abs(ev.mean[:, s]).max()) ** 2
    # against an independent two-pass covariance of the same trajectories
    for k in (0, 5, 20):
        np.testing.assert_allclose(ev.cov[k], np.cov(ev.trajectories[:, k, :], rowvar=False), rtol=1e-8, atol=1e-22)
    # the mean is still the sum in block order, bit for bit
    np.testing.assert_array_equal(ev.mean, sdlcs.evaluate(plan, 2 * 4096 + 321, seed=3, chunk_blocks=1).mean)


# --------------------------------------------------------------------------- options and API types


@pytest.mark.parametrize("args,frags", [
    (["--log-level", "BOGUS", "systems"], ["--log-level", "'BOGUS' is not a logging level", "DEBUG, INFO"]),
    (["--log-level", "debg", "systems"], ["did you mean DEBUG?"]),
    (["sweep", "cartpole", "--deltas", ""], ["--deltas: is empty"]),
    (["sweep", "cartpole", "--deltas", " , "], ["--deltas: is empty"]),
    (["sweep", "cartpole", "--deltas", "0.1,,0.2"], ["--deltas: '0.1,,0.2' has an empty item"]),
    (["sweep", "cartpole", "--deltas", "0.1,"], ["has an empty item"]),
    (["sweep", "cartpole", "--deltas", "0.1,x"], ["--deltas: give comma-separated numbers"]),
    (["sweep", "cartpole", "--methods", ""], ["--methods: is empty"]),
])
def test_options_that_would_be_ignored_are_refused(tmp_path, capsys, monkeypatch, args, frags):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, tmp_path, *args, *(["--out", "s.csv"] if args[0] == "sweep" else []))
    assert code == 2 and not out and not (tmp_path / "s.csv").exists()
    assert_one_line(err)
    for f in frags:
        assert f in err, (f, err)
    assert cli(capsys, tmp_path, "--log-level", "info", "systems", "--json")[0] == 0


def test_none_or_the_wrong_type_is_named_by_the_api():
    p = sdlcs.get_preset("sliding_box")
    cases = [(lambda: sdlcs.solve(None, p.task), "solve: system must be an sdlcs.SDLCS, got NoneType"),
             (lambda: sdlcs.solve(p.system, None), "solve: task must be an sdlcs.Task, got NoneType"),
             (lambda: sdlcs.compile(p.task, p.system), "compile: system must be an sdlcs.SDLCS, got Task"),
             (lambda: sdlcs.dumps(None), "dumps: system must be an sdlcs.SDLCS"),
             (lambda: sdlcs.load_task(EXAMPLES / "block_wall.toml", system="x"), "system must be an sdlcs.SDLCS"),
             (lambda: sdlcs.load(None), "expected the path of a system file")]
    for call, frag in cases:
        with pytest.raises(ModelTypeError) as ei:
            call()
        assert frag in str(ei.value), str(ei.value)


def test_a_plan_named_without_its_suffix_is_suggested(plans, tmp_path, capsys):
    code, _, err = cli(capsys, tmp_path, "evaluate", plans["dir"] / "sliding_box")
    assert code == 2 and "did you mean" in err and "sliding_box.npz" in err
    assert_one_line(err)


@pytest.mark.parametrize("table,frag", [
    ("deltas = [0.7]", "reproduce.deltas#1: Δ = 0.7 is outside (0, 0.5]"),
    ("deltas = []", "reproduce.deltas: is empty"),
    ("erm_betas = [1e3, -1]", "reproduce.erm_betas#2: β = -1.0 must be a positive"),
    ("ccc_delta_z = 1.5", "reproduce.ccc_delta_z: Δ_z = 1.5 must be in (0, 1)"),
    ("deltas = [0.1]\n[reproduce.paper_rates]\nmiqpcc = [1.5]", "reproduce.paper_rates.miqpcc#1: a violation rate"),
])
def test_a_reproduce_table_is_checked_when_it_is_read(tmp_path, capsys, table, frag):
    f = tmp_path / "robot.toml"
    f.write_text(BLOCK + f"\n[reproduce]\n{table}\n")
    with pytest.raises(SdlcsError) as ei:
        sdlcs.load_preset(f)
    assert frag in str(ei.value), str(ei.value)
    code, _, err = cli(capsys, tmp_path, "reproduce", "--systems", f, "--out", tmp_path / "rep", "--samples", "10")
    assert code == 2 and frag in err and not (tmp_path / "rep").exists()
    assert_one_line(err)


def test_set_lists_hold_numbers_only(capsys, tmp_path):
    for value in ("x0=[true,0,0,0]", "x0=[null,0,0,0]", 'x0=["0",0,0,0]', "W=[[1e-8, false]]"):
        code, _, err = cli(capsys, tmp_path, "check", "cartpole", "--set", value)
        assert code == 2 and "expected a number or a JSON list of numbers" in err, err
        assert_one_line(err)


def test_an_npz_matrix_file_that_unpacks_too_large_is_refused(tmp_path, monkeypatch):
    import sdlcs.io.files.arrays as arrays

    np.savez_compressed(tmp_path / "D.npz", D=np.zeros((1, 2)))
    f = tmp_path / "robot.toml"
    f.write_text(BLOCK.replace("D = [[-1, 0]]", 'D = "D.npz"'))
    assert load(f).system.D.shape == (1, 2)
    np.savez_compressed(tmp_path / "D.npz", D=np.zeros((1000, 1000)))  # 8 MB of zeros, 8 kB packed
    monkeypatch.setattr(arrays, "MAX_FILE_BYTES", 100_000)  # a zip bomb needs no gigabytes to be shown
    assert (tmp_path / "D.npz").stat().st_size < 100_000
    with pytest.raises(FileFormatError, match="unpacks to more than"):
        load(f)
