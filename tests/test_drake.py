"""sdlcs.drake: LCS models from Drake plants, parameter stds, files, and the replay in Drake's simulator.

Oracles independent of the code under test: the paper's cartpole preset (hand-derived
matrices), a sliding box's LCS derived here by hand, Drake's own simulator stepping the
same state, and Monte Carlo draws of the physical parameters themselves.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI"):
    import pydrake  # noqa: F401  CI installs the test extra, which has Drake: a missing pydrake fails there
else:
    pytest.importorskip("pydrake", reason="the Drake tests need pydrake: pip install 'sdlcs[drake]'")

import sdlcs  # noqa: E402
from sdlcs.cli import main  # noqa: E402
from sdlcs.drake import ContactSpec, DrakeModel, ParameterStd, build_system  # noqa: E402
from sdlcs.drake.build import build_plant  # noqa: E402
from sdlcs.drake.lcs import arrays_at  # noqa: E402
from sdlcs.drake.simulate import DrakeSimulator, evaluate_drake  # noqa: E402
from sdlcs.errors import ModelError, SdlcsError  # noqa: E402
from sdlcs.evaluation.step import lcs_step  # noqa: E402
from sdlcs.io.files import FileFormatError, load, loads  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "examples" / "drake"
CARTPOLE_URDF = EX / "cartpole.urdf"
BOX_SDF = EX / "sliding_box.sdf"


def cartpole_model(scheme: str = "euler", dt: float = 0.033, parameters=(), k: float = 10.0) -> DrakeModel:
    return DrakeModel(model=str(CARTPOLE_URDF), dt=dt, scheme=scheme, parameters=tuple(parameters),
                      contacts=(ContactSpec("wall 1", "tip", "wall_1", stiffness=k),
                                ContactSpec("wall 2", "tip", "wall_2", stiffness=k)))


def box_model(parameters=(), m: float = 4.0, k: float = 1e4, mu: float = 0.025) -> DrakeModel:
    return DrakeModel(model=str(BOX_SDF), dt=0.033, q=(0.0, -m * 9.81 / k), parameters=tuple(parameters),
                      contacts=(ContactSpec("table", "box", "table_top", stiffness=k, friction=mu,
                                            tangent=(1.0, 0.0, 0.0)),))


# ------------------------------------------------------------------------------------ models

def test_cartpole_urdf_equals_the_preset_in_the_papers_scheme():
    # The preset's matrices are derived by hand (eq. 15); the LCS here comes from the URDF's
    # masses and geometry.  Stated tolerance: 1e-9 absolute (finite differences of the dynamics
    # with a relative step 1e-6 are exact to ~1e-10 on these entries), 1e-6 relative on stds.
    ds = build_system(cartpole_model(parameters=[ParameterStd("stiffness", 1e-3, ("wall 1",)),
                                                 ParameterStd("stiffness", 1e-3, ("wall 2",))]))
    s, p = ds.system, sdlcs.get_preset("cartpole").system
    for name in ("A", "B", "C", "g", "D", "E", "F", "h"):
        np.testing.assert_allclose(getattr(s, name), getattr(p, name), rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(s.std_F, p.std_F, rtol=1e-6, atol=0)   # std(1/k) = std(k)/k^2 = 1e-5
    assert s.contact_names == ("wall 1", "wall 2") and s.input_names == ("push",)


def test_stewart_trinkle_differs_from_the_papers_scheme_at_first_order_in_dt():
    # Stewart-Trinkle measures the gap at the next step and moves q by v+; the differences to
    # explicit Euler vanish like dt (D: dt J_n, A: dt^2 A_q) or dt^2 (F: dt^2 J M^-1 J').
    def diff(dt):
        st = build_system(cartpole_model("stewart-trinkle", dt)).system
        eu = build_system(cartpole_model("euler", dt)).system
        return {k: float(np.abs(getattr(st, k) - getattr(eu, k)).max()) for k in "ABCDEFgh"}

    d1, d2 = diff(0.02), diff(0.01)
    for k in "ABCDF":
        assert d1[k] > 0, k
        ratio = d1[k] / d2[k]
        assert 1.8 < ratio < 4.3, (k, ratio)
    assert diff(0.033)["F"] == pytest.approx(0.033 ** 2 / 0.1, rel=1e-6)   # dt^2 J M^-1 J' = dt^2 / m_p


def test_sliding_box_rows_equal_a_hand_derivation():
    m, k, mu, dt, g = 4.0, 1e4, 0.025, 0.033, 9.81
    s = build_system(box_model()).system
    assert s.contact_names == ("table", "table slip", "table t+", "table t-")
    A = np.eye(4) + np.diag([dt, dt], 2)
    B = np.array([[dt * dt / m], [0], [dt / m], [0]])
    C = np.array([[0, 0, dt * dt / m, -dt * dt / m], [dt * dt / m, 0, 0, 0],
                  [0, 0, dt / m, -dt / m], [dt / m, 0, 0, 0]])
    gvec = np.array([0, -dt * dt * g, 0, -dt * g])
    D = np.array([[0, 1, 0, dt], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, -1, 0]])
    E = np.array([[0], [0], [dt / m], [-dt / m]])
    F = np.array([[1 / k + dt * dt / m, 0, 0, 0], [mu, 0, -1, -1], [0, 1, dt / m, -dt / m], [0, 1, -dt / m, dt / m]])
    h = np.array([-dt * dt * g, 0, 0, 0])
    for name, want in zip("ABCgDEFh", (A, B, C, gvec, D, E, F, h)):
        np.testing.assert_allclose(getattr(s, name), want, rtol=0, atol=1e-9, err_msg=name)


def test_lcs_from_plant_takes_a_users_plant_and_context():
    from sdlcs.drake import lcs_from_plant

    b = build_plant(cartpole_model())
    s = lcs_from_plant(b.plant, b.plant_context, cartpole_model().contacts, dt=0.033, scheme="euler")
    np.testing.assert_allclose(s.A, sdlcs.get_preset("cartpole").system.A, atol=1e-9)
    with pytest.raises(ModelError, match="no single collision geometry named 'tipp'"):
        lcs_from_plant(b.plant, b.plant_context, [ContactSpec("w", "tipp", "wall_1", stiffness=1.0)], dt=0.033)


# ------------------------------------------------------------------- parameter uncertainty

def test_parameter_stds_match_derivatives_by_hand_and_a_monte_carlo_of_the_parameters():
    # A box with three uncertain parameters: friction (moves F[slip, table]), mass (C and F,
    # entries of both signs: one shared, signed draw) and a table offset (moves h[table]).
    m, dt = 4.0, 0.033
    params = [ParameterStd("friction", 2e-3, ("table",)), ParameterStd("mass", 0.04, body="box"),
              ParameterStd("offset", 1e-4, ("table",))]
    model = box_model(params)
    ds = build_system(model)
    s = ds.system
    assert ds.nominal == {"friction(table)": 0.025, "mass(box)": 4.0, "offset(table)": 0.0}
    # the derivatives, by hand from the LCS of test_sliding_box_rows_equal_a_hand_derivation
    nominal = build_system(box_model()).system
    S = ds.sensitivity
    np.testing.assert_allclose(S["mass(box)"]["C"], -nominal.C / m, rtol=1e-6, atol=1e-12)
    dF = np.zeros((4, 4))
    dF[0, 0] = -dt * dt / m ** 2
    dF[2, 2:] = [-dt / m ** 2, dt / m ** 2]
    dF[3, 2:] = [dt / m ** 2, -dt / m ** 2]
    np.testing.assert_allclose(S["mass(box)"]["F"], dF, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(S["friction(table)"]["F"], np.eye(4)[1][:, None] * np.eye(4)[0][None, :], atol=1e-9)
    np.testing.assert_allclose(S["offset(table)"]["h"], [1, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(s.std_F[1, 0], 2e-3, rtol=1e-9)        # std of F[slip, table] = std of μ
    np.testing.assert_allclose(s.std_h, [1e-4, 0, 0, 0], rtol=1e-6)   # an offset moves the gap one for one
    np.testing.assert_allclose(s.std_C, np.abs(nominal.C) / m * 0.04, rtol=1e-6, atol=1e-15)
    assert len(s.shared) == 1 and set(s.shared_signs[0]) == {1.0, -1.0}   # one parameter, one (signed) draw
    assert set(ds.dropped["mass(box)"]) == {"B", "E"}                   # what eq. (3) holds deterministic
    # Monte Carlo of the physical parameters: the covariance of the entries of C, F, h over
    # 400 LCSs built at drawn parameter values against the SDLCS's own (Σ loading loading')
    keys, cov_model = _model_covariance(s)
    built = build_plant(model)
    built.plant.SetPositions(built.plant_context, np.asarray(model.q))
    rng = np.random.default_rng(7)
    vals = np.empty((400, len(keys)))
    for i in range(400):
        sample = {p.label: ds.nominal[p.label] + p.std * z for p, z in zip(params, rng.standard_normal(3))}
        arr = arrays_at(model, built, sample).arrays()
        vals[i] = [arr[e[0]][e[1:]] for e in keys]
    emp = np.cov(vals, rowvar=False)
    sd_m, sd_e = np.sqrt(np.diag(cov_model)), np.sqrt(np.diag(emp))
    np.testing.assert_allclose(sd_e, sd_m, rtol=0.15)     # std estimate: 1/sqrt(2n) = 3.5 %
    np.testing.assert_allclose(emp / np.outer(sd_e, sd_e), cov_model / np.outer(sd_m, sd_m), atol=0.05)


def test_file_parameter_stds_match_finite_differences_of_the_files_own_parameters():
    # Independent finite differences through the whole file pipeline: the file built again with
    # a [parameters] value moved by ±h (the friction μ of the sliding box, the finger stiffness
    # of the two-finger box: one draw shared by both fingers).
    for fname, par, std_par, rows in (("sliding_box.toml", "mu", "mu_std", [(1, 0)]),
                                      ("two_finger_box.toml", "k_finger", "k_std", [(0, 0), (1, 1)])):
        f = EX / fname
        prob = load(f)
        p0, sigma = prob.parameters[par], prob.parameters[std_par]
        h = 1e-3 * p0
        dF = (load(f, **{par: p0 + h}).system.F - load(f, **{par: p0 - h}).system.F) / (2 * h)
        want = np.abs(dF) * sigma
        for i, j in rows:
            assert prob.system.std_F[i, j] == pytest.approx(want[i, j], rel=1e-5), (fname, i, j)
        if fname == "sliding_box.toml":                          # its one uncertain parameter moves one entry
            assert np.count_nonzero(prob.system.std_F) == 1
    s = load(EX / "two_finger_box.toml").system
    assert s.shared == ((("F", 0, 0), ("F", 1, 1)),)          # one stiffness, both fingers: one draw


def _model_covariance(system):
    """The SDLCS's own covariance of its uncertain (C, F, h) entries: Σ over draws of loading loading'."""
    draws, stds = system.uncertain_entries()
    keys = sorted({e for d in draws for e in d})
    idx = {e: i for i, e in enumerate(keys)}
    L = np.zeros((len(keys), len(draws)))
    pos = 0
    for j, d in enumerate(draws):
        for e in d:
            L[idx[e], j] = stds[pos]
            pos += 1
    return keys, L @ L.T


def test_one_parameter_that_moves_many_entries_is_one_shared_draw_in_the_rollouts():
    # The shared, signed draw of a mass drives C entries of both signs: in the LCP Monte Carlo's
    # own parameter sampling (RolloutModel.params) they move in opposite directions, one draw.
    from sdlcs.evaluation.montecarlo import RolloutModel

    s = build_system(cartpole_model(parameters=[ParameterStd("mass", 0.01, body="pole")])).system
    assert s.shared == ((("C", 3, 0), ("C", 3, 1)),) and s.shared_signs == ((-1.0, 1.0),)
    plan = _plan_stub(s)
    rm = RolloutModel.from_plan(plan)
    C, _, _ = rm.params(np.random.default_rng(0).standard_normal((200, rm.n_draws)))
    c0, c1 = C[:, 3, 0] - s.C[3, 0], C[:, 3, 1] - s.C[3, 1]
    # a heavier pole shrinks both |C[3,0]| and |C[3,1]|: C[3,0] > 0 falls while C[3,1] < 0 rises
    assert np.corrcoef(c0, c1)[0, 1] == pytest.approx(-1.0)
    np.testing.assert_allclose(c0, -c1, rtol=1e-12)
    assert np.std(c0) == pytest.approx(0.066 * 1, rel=0.15)            # |dC/dm| σ = dt/(l m_p²) · 0.01


def _plan_stub(system):
    p = sdlcs.get_preset("cartpole")
    return sdlcs.solve(system.replace(W=p.system.W), p.task, method="deterministic")


def test_two_parameters_on_one_entry_are_refused_and_the_finite_differences_are_checked():
    from sdlcs.drake.lcs import checked_jacobian

    with pytest.raises(ModelError, match=r"both move F\[wall 1, wall 1\]"):
        build_system(cartpole_model("stewart-trinkle", parameters=[ParameterStd("stiffness", 1e-3, ("wall 1",)),
                                                                   ParameterStd("mass", 0.01, body="pole")]))
    assert checked_jacobian(lambda x: x ** 3, np.array([1.0]), "f")[0, 0] == pytest.approx(3.0, rel=1e-9)
    for kinked in (lambda x: np.abs(x), lambda x: np.maximum(x - 2e-6, 0.0)):   # a kink at x0, and one nearby
        with pytest.raises(ModelError, match="not smooth"):
            checked_jacobian(kinked, np.array([0.0]), "f")


# ------------------------------------------------------------------- Drake's simulator

@pytest.mark.parametrize("values", [{}, {"stiffness(wall 2)": 20.0}, {"mass(pole)": 0.2}, {"offset(wall 2)": 0.005}])
def test_drake_steps_like_the_stewart_trinkle_lcs_at_each_samples_parameters(values):
    # A pole tip pressed into a soft wall: Drake's point contact (TAMSI) and the LCS built at
    # the same parameter values take the same step (the LCS is linearized: agreement to 1e-5).
    params = [ParameterStd("stiffness", 1.0, ("wall 2",)), ParameterStd("mass", 0.01, body="pole"),
              ParameterStd("offset", 1e-3, ("wall 2",))]
    model = cartpole_model("euler", parameters=params)
    st = cartpole_model("stewart-trinkle", parameters=params)
    built = build_plant(st)
    sim = DrakeSimulator(model)
    x = np.array([-0.16, 0.0, 0.0, 0.0])
    sim.reset(x, values)
    xd = sim.step([0.3])
    arr = arrays_at(st, built, values).arrays()
    lcs = sdlcs.SDLCS(**arr)
    r = lcs_step(lcs, x[None], np.array([0.3]))
    assert r.lam[0, 1] > 0.02                                    # the wall pushes
    np.testing.assert_allclose(xd, r.x[0], atol=2e-5)
    sim.reset(x)                                                 # back to the nominal values: as a fresh plant
    fresh = DrakeSimulator(model)
    fresh.reset(x)
    np.testing.assert_array_equal(sim.step([0.3]), fresh.step([0.3]))


def test_drake_replay_of_the_urdf_cartpole_plan_is_reproducible_and_counts_like_the_lcp_evaluation():
    prob = load(EX / "cartpole.toml")
    plan = sdlcs.solve(prob.system, prob.task)
    ev1 = evaluate_drake(plan, prob.drake, 30, seed=3)
    ev2 = evaluate_drake(plan, prob.drake, 30, seed=3, keep_trajectories=True)
    assert ev1.replay == "drake" and ev1.violations == ev2.violations and ev1.samples == 30
    np.testing.assert_array_equal(ev1.mean, ev2.mean)
    # the rule of the LCP Monte Carlo, applied by hand to Drake's trajectories
    ineq = plan.task.inequalities()
    x = ev2.trajectories
    bad = (np.einsum("slj,lj->sl", x[:, ineq.k, :], ineq.a) > ineq.b + 1e-9 * np.maximum(1, np.abs(ineq.b))).any(1)
    assert int(bad.sum()) == ev2.violations
    assert (ev2.ci_low, ev2.ci_high) == sdlcs.evaluation.montecarlo.clopper_pearson(ev2.violations, 30)
    # without noise and with the nominal parameters, Drake follows the rollout of the LCS in its
    # own time stepping (Stewart-Trinkle) to the linearization's error (|angle| <= 0.1 rad here),
    # and that of the paper's explicit Euler to the time stepping's (O(dt))
    st = build_system(prob.drake.replace(scheme="stewart-trinkle")).system
    sim = DrakeSimulator(prob.drake)
    xd = sim.reset(plan.task.x0)
    x_eu, x_st = plan.task.x0[None], plan.task.x0[None]
    for k in range(plan.N):
        xd = sim.step(plan.u[k])
        x_eu = lcs_step(plan.system, x_eu, plan.u[k]).x
        x_st = lcs_step(st, x_st, plan.u[k]).x
    assert np.abs(xd - x_st[0]).max() < 0.02 < np.abs(xd - x_eu[0]).max() < 0.3


# ------------------------------------------------------------------------------- files, CLI

def test_the_cartpole_file_solves_and_is_evaluated_in_both_simulators(tmp_path, capsys):
    plan_file = tmp_path / "cp.npz"
    assert main(["solve", str(EX / "cartpole.toml"), "--out", str(plan_file)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(plan_file), "--samples", "400", "--replay", "eps-consistent", "--json"]) == 0
    lcp = json.loads(capsys.readouterr().out)
    assert main(["evaluate", str(plan_file), "--simulator", "drake", "--samples", "40", "--json"]) == 0
    drk = json.loads(capsys.readouterr().out)
    assert lcp["replay"] == "eps-consistent" and drk["replay"] == "drake" and drk["samples"] == 40
    assert drk["violations"] == round(40 * drk["violation_rate"])
    # the plan at Δ = 0.1 meets its budget in the ε-consistent replay: the exact 95 % lower bound is below Δ
    assert lcp["ci_low"] <= 0.1


def test_drake_files_work_with_every_command_that_takes_a_system(tmp_path, capsys):
    f = str(EX / "cartpole.toml")
    plan_file = tmp_path / "cp.npz"
    assert main(["solve", f, "--out", str(plan_file)]) == 0
    capsys.readouterr()
    # --system names the model explicitly; two Drake steps per plan step
    assert main(["evaluate", str(plan_file), "--simulator", "drake", "--system", f, "--substeps", "2",
                 "--samples", "5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 5
    assert main(["evaluate", str(plan_file), "--substeps", "2"]) == 2          # an option of --simulator drake only
    assert "--simulator drake" in capsys.readouterr().err
    assert main(["closed-loop", f, "--samples", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)
    assert main(["reproduce", "--systems", f, "--samples", "50", "--no-baselines", "--out", str(tmp_path / "r"),
                 "--json"]) == 0
    assert (tmp_path / "r" / "report.md").exists()


def test_check_reports_the_drake_built_system(capsys):
    assert main(["check", str(EX / "cartpole.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["system"]["contacts"] == ["wall 1", "wall 2"] and out["system"]["uncertain_draws"] == 2


def _write(tmp_path, table, model_name="cartpole.urdf", extra=""):
    shutil.copy(CARTPOLE_URDF, tmp_path / "cartpole.urdf")
    text = f"""
[system]
{extra}
[system.drake]
model = "{model_name}"
dt = 0.033
scheme = "euler"
{table}
"""
    f = tmp_path / "robot.toml"
    f.write_text(text)
    return f


_CONTACTS = """
[[system.drake.contacts]]
name = "wall 1"
between = ["tip", "wall_1"]
stiffness = 10
"""


@pytest.mark.parametrize("case,table,model_name,pattern", [
    ("missing model file", _CONTACTS, "nope.urdf", r"system\.drake\.model: the model file 'nope\.urdf' does not exist"),
    ("unknown geometry", _CONTACTS.replace('"tip"', '"tipp"'), "cartpole.urdf",
     r"contact 'wall 1': no collision geometry or body named 'tipp' in cartpole\.urdf; did you mean 'tip'\?"),
    ("body without contact geometry", _CONTACTS.replace('"tip"', '"cart"'), "cartpole.urdf",
     r"contact 'wall 1': the body 'cart' of cartpole\.urdf has no collision geometry"),
    ("unknown body of a mass", _CONTACTS + '[[system.drake.uncertain]]\nparameter = "mass"\nbody = "poll"\nstd = 0.01\n',
     "cartpole.urdf", r"parameter 'mass\(poll\)': no body named 'poll' in cartpole\.urdf; its bodies are"),
    ("model outside the folder", _CONTACTS, "../outside/cartpole.urdf",
     r"system\.drake\.model: the robot model '\.\./outside/cartpole\.urdf' is outside the folder of the file .*"
     r"--allow-path"),
    ("unknown actuator", _CONTACTS + 'inputs = ["shove"]\n', "cartpole.urdf",
     r"no actuator named 'shove' in cartpole\.urdf; its actuators are push"),
    ("rigid contact in the euler scheme", _CONTACTS.replace("stiffness = 10", ""), "cartpole.urdf",
     r"the euler scheme .* give contact 'wall 1' a stiffness"),
])
def test_bad_drake_input_gets_one_line_errors(tmp_path, capsys, case, table, model_name, pattern):
    (tmp_path / "outside").mkdir()
    shutil.copy(CARTPOLE_URDF, tmp_path / "outside" / "cartpole.urdf")
    sub = tmp_path / "sys"
    sub.mkdir()
    if case == "unknown actuator":   # inputs belong before the contacts' array of tables
        table = 'inputs = ["shove"]\n' + _CONTACTS
    f = _write(sub, table, model_name)
    with pytest.raises(SdlcsError, match=pattern):
        load(f)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sdlcs: error: ") and "\n" not in err and "Traceback" not in err


def test_the_json_schema_describes_the_drake_table(capsys):
    jsonschema = pytest.importorskip("jsonschema")
    import tomllib

    assert main(["schema"]) == 0
    v = jsonschema.Draft202012Validator(json.loads(capsys.readouterr().out))
    for f in sorted(EX.glob("*.toml")):
        assert not list(v.iter_errors(tomllib.loads(f.read_text()))), f
    bad = {"system": {"drake": {"model": "m.urdf", "dt": 0.01, "contacts": [{"name": "c", "between": ["a"]}]}}}
    assert list(v.iter_errors(bad))                        # a contact is between two geometries
    bad = {"system": {"drake": {"model": "m.urdf", "dt": 0.01, "contacts": [], "scheme": "rk4"}}}
    assert list(v.iter_errors(bad))


def test_a_symlink_out_of_the_folder_is_refused(tmp_path):
    other = tmp_path / "elsewhere"
    other.mkdir()
    shutil.copy(CARTPOLE_URDF, other / "cartpole.urdf")
    sub = tmp_path / "sys"
    sub.mkdir()
    f = _write(sub, _CONTACTS, "link.urdf")
    (sub / "link.urdf").symlink_to(other / "cartpole.urdf")
    with pytest.raises(FileFormatError, match="outside the folder of the file"):
        load(f)


def test_a_drake_table_takes_no_matrices_and_no_entry_stds(tmp_path):
    with pytest.raises(FileFormatError, match=r"remove A"):
        load(_write(tmp_path, _CONTACTS, extra="A = [[1]]"))
    f = _write(tmp_path, _CONTACTS)
    f.write_text(f.read_text() + "\n[system.uncertainty]\nstd_F = 1e-5\n")
    with pytest.raises(FileFormatError, match=r"remove std_F"):
        load(f)


def test_missing_pydrake_names_the_pip_install(tmp_path, monkeypatch):
    from sdlcs.drake.spec import DrakeNotAvailableError, require_pydrake

    import sdlcs.io.files.drake as fd

    fd._built.cache_clear()
    monkeypatch.setitem(sys.modules, "pydrake", None)
    with pytest.raises(DrakeNotAvailableError, match=r"pip install 'sdlcs\[drake\]'"):
        require_pydrake()
    with pytest.raises(DrakeNotAvailableError, match=r"pip install"):
        load(_write(tmp_path, _CONTACTS))
    assert issubclass(DrakeNotAvailableError, ImportError) and DrakeNotAvailableError.exit_code == 2


def test_import_sdlcs_does_not_import_pydrake():
    code = "import sys, sdlcs, sdlcs.cli, sdlcs.io.files, sdlcs.drake; print('pydrake' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_evaluate_with_drake_needs_a_drake_model(tmp_path, capsys):
    plan_file = tmp_path / "p.npz"
    assert main(["solve", "cartpole", "--out", str(plan_file)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(plan_file), "--simulator", "drake"]) == 2
    assert "records no Drake model" in capsys.readouterr().err


def test_signed_shared_draws_survive_files_and_plans(tmp_path):
    from sdlcs.io.files import dumps
    from sdlcs.plan import Plan

    s = build_system(cartpole_model(parameters=[ParameterStd("mass", 0.01, body="pole")])).system
    text = dumps(s)
    assert '"-C[4,1]"' in text
    back = loads(text).system
    assert back.shared == s.shared and back.shared_signs == s.shared_signs
    np.testing.assert_array_equal(back.uncertain_entries()[1], s.uncertain_entries()[1])
    plan = _plan_stub(s)
    plan.save(tmp_path / "p.npz")
    assert Plan.load(tmp_path / "p.npz").system.shared_signs == ((-1.0, 1.0),)


@pytest.mark.slow
@pytest.mark.parametrize("name,state", [("sliding_box", "position"), ("two_finger_box", "box position")])
def test_the_geometry_examples_solve_evaluate_and_plot_from_their_files_alone(tmp_path, capsys, name, state):
    pytest.importorskip("matplotlib")
    f = str(EX / f"{name}.toml")
    plan, ev = str(tmp_path / "plan.npz"), str(tmp_path / "eval.npz")
    assert main(["solve", f, "--out", plan, "--json"]) == 0
    sol = json.loads(capsys.readouterr().out)
    assert sol["status"] in ("optimal", "feasible")
    assert main(["evaluate", plan, "--samples", "1000", "--keep-trajectories", "--out", ev, "--json"]) == 0
    lcp = json.loads(capsys.readouterr().out)
    assert main(["evaluate", plan, "--simulator", "drake", "--samples", "100", "--json"]) == 0
    drk = json.loads(capsys.readouterr().out)
    assert lcp["samples"] == 1000 and drk["samples"] == 100 and drk["replay"] == "drake"
    assert main(["plot", plan, "--eval", ev, "--state", state, "--dt", "0.033", "--out", str(tmp_path / "f.png")]) == 0
    assert (tmp_path / "f.png").stat().st_size > 10_000


# ------------------------------------------------------------------------------------ closed loop in Drake

def test_the_drake_plant_draws_evaluate_drakes_parameters_for_each_episode():
    from sdlcs.control.closedloop import EpisodeSample
    from sdlcs.drake.simulate import DRAKE_STREAM, drake_plant, sample_parameters

    prob = load(EX / "cartpole.toml")
    model, s = prob.drake, prob.system
    assert model.parameters, "the cartpole file has uncertain physical parameters"
    nominal = build_system(model).nominal
    plant = drake_plant(model, seed=5)(s)
    x0 = np.asarray(prob.task.x0, float)
    u = np.full(s.nu, 0.7)
    for i in (0, 3):
        sample = EpisodeSample(index=i, C=None, F=None, h=s.h, w=np.zeros((prob.task.N, s.nx)), v=None)
        x = plant.reset(x0, sample)
        x1, ok = plant.step(x, u)
        # the oracle: the documented stream of evaluate_drake's sample i, stepped by hand in Drake
        rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence(5, spawn_key=(DRAKE_STREAM, i))))
        values = sample_parameters(model, nominal, rng.standard_normal(len(model.parameters)))
        sim = DrakeSimulator(model)
        sim.reset(x0, values)
        assert ok and np.array_equal(x1, sim.step(u))
    w = np.random.default_rng(1).normal(size=(prob.task.N, s.nx))
    plant.reset(x0, EpisodeSample(index=0, C=None, F=None, h=s.h, w=w, v=None))
    y1, _ = plant.step(x0, u)
    plant.reset(x0, EpisodeSample(index=0, C=None, F=None, h=s.h, w=np.zeros_like(w), v=None))
    z1, _ = plant.step(x0, u)
    assert np.allclose(y1 - z1, w[0], rtol=0, atol=1e-12)    # the episode's noise w_0 is added after the step


def test_closed_loop_runs_the_controllers_in_drake_from_the_cli(tmp_path, capsys):
    f = str(EX / "cartpole.toml")
    args = ["closed-loop", f, "--simulator", "drake", "--controller", "shrinking,open-loop", "--episodes", "3",
            "--seed", "2", "--json"]
    assert main(args) == 0
    a = json.loads(capsys.readouterr().out)
    assert main([*args, "--jobs", "2"]) == 0
    b = json.loads(capsys.readouterr().out)
    for k in ("violations", "cost_mean", "slack_steps", "unverified_steps", "paths"):
        assert a[k] == b[k], k                                # a fixed seed: the same episodes for any --jobs
        assert a["baselines"]["open-loop"][k] == b["baselines"]["open-loop"][k], k
    assert a["episodes"] == 3 and a["controller"] == "shrinking" and a["simulator"] == "drake"
    assert sum(a["paths"].values()) == a["steps"]            # every step took a counted path
    # a preset has no Drake model: one line, exit 2
    assert main(["closed-loop", "cartpole", "--simulator", "drake", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "needs a system file with a [system.drake] table" in err and "\n" not in err.strip()
