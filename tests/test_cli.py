import json
import subprocess
import sys

import pytest

from sdlcs.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "sdlcs.cli", *args], capture_output=True, text=True, timeout=300)


def test_solve_json_keys(tmp_path):
    r = run("solve", "cartpole", "--delta", "0.1", "--json", "--out", str(tmp_path / "plan.npz"))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in ("status", "objective", "bound", "gap", "solver", "build_time", "solve_time", "n_variables", "n_binaries"):
        assert k in out
    assert out["status"] == "optimal" and out["n_binaries"] == 40 and out["solver"] == "scip"
    assert (tmp_path / "plan.npz").exists()


@pytest.mark.parametrize("args", [
    ["solve", "cartpole", "--delta", "-0.1"],
    ["solve", "cartpole", "--delta", "0.7"],
    ["solve", "cartpole", "--eps", "0"],
    ["solve", "cartpole", "--eps", "-1"],
    ["solve", "sliding_box", "--set", "W=[[1e-6, 0], [0, -1e-6]]"],
    ["solve", "cartpole", "--set", "x0=[0, 0, 0]"],
    ["solve", "cartpole", "--set", "std_F=[[1e-5, 0, 0]]"],
    ["solve", "cartpol"],
    ["solve", "cartpole", "--solver", "cplex"],
    ["solve", "cartpole", "--set", "u_mx=3"],
    ["solve", "cartpole", "--delta", "abc"],
])
def test_malformed_requests_exit_2_with_one_line(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err and "\n" not in err and "Traceback" not in err


def test_argparse_errors_exit_2(capsys):
    assert main(["solve", "cartpole", "--delta", "abc"]) == 2
    assert "\n" not in capsys.readouterr().err.strip()
    assert main(["solve"]) == 2
    assert "required: system" in capsys.readouterr().err


def test_no_plan_exits_1(capsys):
    assert main(["solve", "cartpole", "--set", "u_max=0.5", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "infeasible"


def test_precheck_exits_1_and_names_delta(capsys):
    assert main(["solve", "cartpole", "--set", 'psi_model="full"', "--set", "lambda_wc=100"]) == 1
    err = capsys.readouterr().err
    assert "smallest Δ" in err and "k=0" in err


def test_systems_and_solvers(capsys):
    assert main(["systems", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["cartpole", "sliding_box", "dual_manipulators"]
    assert main(["solvers", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    scip = [r for r in rows if r["name"] == "scip"][0]
    assert scip["installed"] and "SCIP" in scip["version"]


def test_missing_solver_message_says_pip_install(monkeypatch, capsys):
    from sdlcs.solvers import gurobi

    monkeypatch.setattr(gurobi.GurobiBackend, "available", lambda self: False)
    assert main(["solve", "cartpole", "--solver", "gurobi"]) == 2
    assert "pip install" in capsys.readouterr().err
