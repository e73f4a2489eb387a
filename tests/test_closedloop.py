"""The closed-loop harness (sdlcs.control.closedloop): controllers, plants, verdicts, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import beta

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.cli import main
from sdlcs.control.closedloop import (CONTROLLERS, FALLBACK_PATHS, PATHS, EpisodeSample, LCSPlant, closed_loop,
                                      run_episodes)
from sdlcs.errors import TaskError
from sdlcs.evaluation.montecarlo import evaluate
from sdlcs.formulations.miqpcc import x0_free_options
from sdlcs.model.transforms import subtask
from sdlcs.solvers.modesearch import FixedModeQP, mode_neighbors

LANDING = "examples/soft_landing.toml"


def test_subtask_keeps_the_remaining_risks():
    p = sdlcs.get_preset("cartpole")
    task, s = p.task, p.system
    ineq = task.inequalities()
    for t in (1, 10, 19):
        st = subtask(s, task, t, task.x0)
        si = st.inequalities()
        keep = ineq.k > t
        assert st.N == task.N - t and len(si) == int(keep.sum())
        assert np.array_equal(si.k, ineq.k[keep] - t)
        assert np.allclose(si.share * st.delta, ineq.share[keep] * task.delta)   # same individual risks
        assert st.theta(s) == pytest.approx(task.theta(s))
        full = subtask(s, task, t, task.x0, budget="full")
        assert full.total_risk(s) == pytest.approx(task.total_risk(s))
    with pytest.raises(TaskError):
        subtask(s, task, 20, task.x0)
    with pytest.raises(TaskError):
        subtask(s, task, 1, task.x0, budget="some")


def test_mode_neighbors_move_one_switch():
    z = np.array([[1, 0], [1, 0], [0, 0], [0, 1]], float)
    nb = mode_neighbors(z)
    assert all(np.abs(n - z).sum() == 1 for n in nb)
    flips = {tuple(np.argwhere(n != z)[0]) for n in nb}
    assert (1, 0) in flips and (2, 0) in flips and (0, 0) in flips and (3, 1) in flips and (2, 1) in flips
    assert (1, 1) not in flips
    ends = {tuple(np.argwhere(n != z)[0]) for n in mode_neighbors(z, ends=True)}
    assert ends == flips | {(3, 0)}                     # the last step of the phase that lasts to the end


def test_fixed_mode_qp_reproduces_the_miqp_optimum():
    p = sdlcs.get_preset("cartpole")
    plan = sdlcs.solve(p.system, p.task, delta=0.1)
    c = compile_(p.system, p.task.with_delta(0.1), "miqpcc", **x0_free_options())
    qp = FixedModeQP(c.problem)
    v, _ = qp.solve(p.task.x0, plan.z)
    assert v is not None
    assert c.problem.objective(v) == pytest.approx(plan.objective, rel=1e-5)
    # another initial state: the same model, only x̄_0's bounds move
    v2, _ = qp.solve(p.task.x0 + np.array([1e-4, 0, 0, 0]), plan.z)
    if v2 is not None:
        assert np.allclose(c.problem.extract(v2)["x"][0], p.task.x0 + np.array([1e-4, 0, 0, 0]))


def test_lcs_plant_steps_the_exact_lcp_of_its_episode():
    s = sdlcs.load_system(LANDING)
    task = sdlcs.load_task(LANDING)
    N = task.N
    w = np.full((N, s.nx), 1e-4)
    sm = EpisodeSample(index=0, C=None, F=np.array([[2e-3]]), h=np.array([1e-3]), w=w, v=None)
    plant = LCSPlant(s)
    x = plant.reset(np.array([0.0, -0.1]), sm)
    x1, ok = plant.step(x, np.array([0.0]))
    assert ok
    # oracle by hand: one contact, y = z + F λ + h with F = 2e-3, h = 1e-3 (the sample's)
    A, B, C, g = s.A, s.B, s.C, s.g
    y0 = s.D @ x + 1e-3
    lam = max(0.0, -y0[0] / 2e-3)
    expect = A @ x + B @ np.array([0.0]) + C[:, 0] * lam + g + w[0]
    assert np.allclose(x1, expect, rtol=1e-12, atol=1e-14)


def test_closed_loop_end_to_end_on_the_box():
    p = sdlcs.get_preset("sliding_box")
    res = closed_loop(p.system, p.task, controller="shrinking", delta=0.1, samples=3, seed=2)
    N = p.task.N
    assert res.samples == 3 and res.trajectories.shape == (3, N + 1, p.system.nx)
    assert res.latency.shape == (3, N) and sum(res.path_counts.values()) == 3 * N
    assert set(res.path.ravel()) <= set(PATHS)
    # the interval is the exact binomial one, computed here from the beta quantiles
    k, n = res.violations, res.samples
    lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
    assert res.ci_low == pytest.approx(lo, abs=1e-9) and res.ci_high == pytest.approx(hi, abs=1e-9)
    # the verdict follows from the trajectories and the task's untightened rows
    ineq = p.task.inequalities()
    vals = np.einsum("slj,lj->sl", res.trajectories[:, ineq.k], ineq.a)
    assert res.violations == int(((vals > ineq.b + 1e-9 * np.maximum(1, np.abs(ineq.b))).any(axis=1)).sum())
    cost = np.einsum("ski,ij,skj->s", res.inputs, p.task.R, res.inputs)
    assert res.cost_mean == pytest.approx(cost.mean())
    assert np.allclose(res.trajectories[:, 0], p.task.x0)
    sm = res.summary()
    for key in ("violation_rate", "ci_low", "ci_high", "episodes", "cost_mean", "cost_std", "latency_p50",
                "latency_p99", "latency_max", "deadline_misses", "slack_steps", *(f"path_{q}" for q in PATHS)):
        assert key in sm
    assert sm["violation_rate"] == res.rate and sm["episodes"] == 3
    assert set(FALLBACK_PATHS) <= set(PATHS)


def test_open_loop_controller_matches_the_monte_carlo():
    # the harness's open-loop baseline and the Monte Carlo share the seed layout and the LCP step
    p = sdlcs.get_preset("sliding_box")
    plan = sdlcs.solve(p.system, p.task, delta=0.1)
    res = closed_loop(p.system, p.task, controller="open-loop", delta=0.1, samples=64, seed=7, open_loop=plan)
    ev = evaluate(plan, 64, seed=7, keep_trajectories=True)
    assert np.allclose(res.trajectories, ev.trajectories, rtol=0, atol=1e-12)
    assert res.violations == ev.violations
    assert np.all(res.path == "open-loop") and np.all(res.verified)


def test_closed_loop_results_do_not_depend_on_jobs():
    p = sdlcs.get_preset("sliding_box")
    plan = sdlcs.solve(p.system, p.task, delta=0.1)
    a = closed_loop(p.system, p.task, controller="shrinking", delta=0.1, samples=3, seed=5, open_loop=plan, jobs=1)
    b = closed_loop(p.system, p.task, controller="shrinking", delta=0.1, samples=3, seed=5, open_loop=plan, jobs=2,
                    chunk=2)
    assert np.array_equal(a.trajectories, b.trajectories) and a.violations == b.violations
    assert np.array_equal(a.path, b.path)


def test_a_plant_is_pluggable():
    # a plant that ignores contact altogether: the harness steps whatever it is given
    s = sdlcs.load_system(LANDING)
    task = sdlcs.load_task(LANDING)

    class Free:
        def __init__(self, system):
            self.s = system

        def reset(self, x0, sample):
            return np.asarray(x0, float).copy()

        def step(self, x, u, prefer=None):
            return self.s.A @ x + self.s.B @ u + self.s.g, True

    res = closed_loop(s, task, controller="open-loop", samples=2, seed=0, plant=Free)
    plan = sdlcs.solve(s, task)
    x = task.x0.copy()
    for t in range(task.N):
        x = s.A @ x + s.B @ plan.u[t] + s.g
    assert np.allclose(res.trajectories[0, -1], x)


def test_closed_loop_validates_arguments():
    p = sdlcs.get_preset("sliding_box")
    with pytest.raises(TaskError):
        closed_loop(p.system, p.task, samples=0)
    with pytest.raises(TaskError):
        closed_loop(p.system, p.task, budget="all")
    with pytest.raises(TaskError):
        closed_loop(p.system, p.task, controller="pid")
    with pytest.raises(TaskError, match="elastic"):
        closed_loop(p.system, p.task, controller="mpc", method="miqpcc-consistent")
    assert set(CONTROLLERS) == {"mpc", "shrinking", "deterministic", "open-loop", "certified"}
    assert callable(run_episodes)


def test_cli_closed_loop_on_a_file_with_baselines(capsys, tmp_path):
    code = main(["closed-loop", LANDING, "--episodes", "2", "--deadline", "5", "--controller",
                 "mpc,deterministic,open-loop", "--json", "--out", str(tmp_path / "cl")])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("violation_rate", "ci_low", "ci_high", "episodes", "cost_mean", "cost_std", "latency_p50",
                "latency_p99", "latency_max", "deadline_misses", "slack_steps", "paths"):
        assert key in out
    assert out["episodes"] == 2 and out["controller"] == "mpc"
    assert set(out["baselines"]) == {"deterministic", "open-loop"}
    assert (tmp_path / "cl" / "closed_loop.json").exists() and (tmp_path / "cl" / "latency.png").exists()
    assert (tmp_path / "cl" / "trajectories.png").exists()
    assert main(["closed-loop", LANDING, "--controller", "pid"]) == 2
    assert main(["closed-loop", LANDING, "--episodes", "0"]) == 2


@pytest.mark.slow
def test_closed_loop_cartpole_keeps_the_budget_without_tightening():
    # the paper's formulation, re-planned: the exact upper bound of the exact-LCP violation is within Δ
    p = sdlcs.get_preset("cartpole")
    res = closed_loop(p.system, p.task, controller="mpc", delta=0.1, samples=100, seed=1, jobs=2)
    assert res.ci_high <= 0.1
