"""Closed-loop shrinking-horizon re-planning (sdlcs.control.closedloop)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.cli import main
from sdlcs.control.closedloop import FALLBACK_PATHS, PATHS, closed_loop
from sdlcs.formulations.miqpcc import x0_free_options
from sdlcs.model.transforms import subtask
from sdlcs.solvers.modesearch import FixedModeQP, mode_neighbors
from sdlcs.errors import TaskError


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


def test_fixed_mode_qp_reproduces_the_miqp_optimum():
    p = sdlcs.get_preset("cartpole")
    plan = sdlcs.solve(p.system, p.task, delta=0.1)
    c = compile_(p.system, p.task.with_delta(0.1), "miqpcc", **x0_free_options())
    qp = FixedModeQP(c.problem)
    v, secs = qp.solve(p.task.x0, plan.z)
    assert v is not None and secs < 1.0
    assert c.problem.objective(v) == pytest.approx(plan.objective, rel=1e-5)
    # another initial state: the same model, only x̄_0's bounds move
    v2, _ = qp.solve(p.task.x0 + np.array([1e-4, 0, 0, 0]), plan.z)
    if v2 is not None:
        assert np.allclose(c.problem.extract(v2)["x"][0], p.task.x0 + np.array([1e-4, 0, 0, 0]))


def test_closed_loop_end_to_end_on_the_box():
    p = sdlcs.get_preset("sliding_box")
    res = closed_loop(p.system, p.task, delta=0.1, samples=4, seed=2)
    N = p.task.N
    assert res.samples == 4 and res.trajectories.shape == (4, N + 1, p.system.nx)
    assert res.solve_times.size == 4 * (N - 1) == sum(res.info["paths"].values())
    assert set(res.path) <= set(PATHS)
    assert np.array_equal(res.fallback, np.isin(res.path, FALLBACK_PATHS))
    assert 0 <= res.ci_low <= res.rate <= res.ci_high <= 1
    tm = res.timing()
    assert tm["replans"] == 4 * (N - 1) and tm["qp_median"] < 0.5
    assert np.all(np.isfinite(res.inputs)) and res.cost_mean > 0
    # the trajectories start at x0 and follow the applied inputs
    assert np.allclose(res.trajectories[:, 0], p.task.x0)
    assert res.summary()["rate"] == res.rate


def test_closed_loop_results_do_not_depend_on_jobs():
    p = sdlcs.get_preset("sliding_box")
    plan = sdlcs.solve(p.system, p.task, delta=0.1)
    a = closed_loop(p.system, p.task, delta=0.1, samples=4, seed=5, open_loop=plan, jobs=1)
    b = closed_loop(p.system, p.task, delta=0.1, samples=4, seed=5, open_loop=plan, jobs=2, chunk=2)
    assert np.array_equal(a.trajectories, b.trajectories) and a.violations == b.violations


def test_closed_loop_validates_arguments():
    p = sdlcs.get_preset("sliding_box")
    with pytest.raises(TaskError):
        closed_loop(p.system, p.task, samples=0)
    with pytest.raises(TaskError):
        closed_loop(p.system, p.task, budget="all")


def test_cli_closed_loop(capsys):
    assert main(["closed-loop", "sliding_box", "--delta", "0.1", "--samples", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == 2 and "time_median" in out and "rate" in out


@pytest.mark.slow
def test_closed_loop_cartpole_keeps_the_budget_without_tightening():
    p = sdlcs.get_preset("cartpole")
    res = closed_loop(p.system, p.task, delta=0.1, samples=40, seed=1, jobs=2)
    assert res.rate <= 0.1
