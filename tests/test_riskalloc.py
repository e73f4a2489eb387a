"""Iterative risk allocation (sdlcs.control.riskalloc)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.errors import TaskError
from sdlcs.control.riskalloc import RiskAllocation, comp_risk_needed, iterative_risk_allocation, task_for, uniform_allocation
from sdlcs.model.transforms import split_task
from sdlcs.verify import verify_point


@functools.lru_cache(maxsize=None)
def ira_cartpole():
    p = sdlcs.get_preset("cartpole")
    return iterative_risk_allocation(p.system, p.task, delta=0.1, max_iter=4)


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators"])
def test_split_task_keeps_every_inequality_and_margin(name):
    p = sdlcs.get_preset(name)
    t1 = split_task(p.task)
    a, b = p.task.inequalities(), t1.inequalities()
    assert np.array_equal(a.a, b.a) and np.array_equal(a.b, b.b) and np.array_equal(a.k, b.k)
    assert np.allclose(a.share, b.share)
    m0, m1 = compile_(p.system, p.task).margins, compile_(p.system, t1).margins
    assert np.allclose(m0.tightening, m1.tightening)


def test_split_task_checks_lengths():
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError):
        split_task(p.task, b=np.zeros(3))


def test_uniform_allocation_sums_to_delta():
    for name in ("cartpole", "sliding_box", "dual_manipulators"):
        p = sdlcs.get_preset(name)
        al = uniform_allocation(p.system, p.task)
        assert al.total == pytest.approx(p.task.delta, rel=1e-9) and al.total <= p.task.delta
        tk = task_for(p.task, al)
        assert tk.total_risk(p.system) == pytest.approx(1.0, rel=1e-9)


def test_ira_lowers_the_cost_and_keeps_the_budget():
    res = ira_cartpole()
    assert isinstance(res, RiskAllocation)
    plan = res.plan
    ra = plan.info["risk_allocation"]
    assert ra == res.to_dict() and res.iterations == len(res.history) == ra["iterations"]
    assert plan.objective < res.uniform_objective * (1 - 1e-3)
    assert res.cost_reduction == pytest.approx(1 - plan.objective / res.uniform_objective)
    costs = [h.objective for h in res.history]
    assert all(b <= a * (1 + 1e-6) for a, b in zip(costs, costs[1:])), costs   # warm-started, monotone
    # the allocation is what the plan's task carries, and it sums to at most Δ (Boole)
    assert plan.task.total_risk(plan.system) <= 1.0 + 1e-9
    assert ra["allocation"]["total"] <= 0.1 * (1 + 1e-9)
    c = compile_(plan.system, plan.task)
    ver = verify_point(plan.system, plan.task, c.margins, {"x": plan.x, "u": plan.u, "lam": plan.lam, "z": plan.z})
    assert ver.ok, ver.worst


def test_ira_beats_the_papers_uniform_split():
    p = sdlcs.get_preset("cartpole")
    paper = sdlcs.solve(p.system, p.task, delta=0.1)
    assert ira_cartpole().plan.objective < paper.objective


def test_comp_risk_needed_is_at_most_theta():
    plan = ira_cartpole().plan
    assert 0.0 <= comp_risk_needed(plan) <= plan.theta * (1 + 1e-6)


def test_ira_validates_arguments():
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError):
        iterative_risk_allocation(p.system, p.task, mix=1.0)
    with pytest.raises(TaskError):
        iterative_risk_allocation(p.system, p.task, max_iter=0)


@pytest.mark.slow
def test_ira_sliding_box():
    p = sdlcs.get_preset("sliding_box")
    res = iterative_risk_allocation(p.system, p.task, delta=0.1, max_iter=6)
    assert res.plan.objective < res.uniform_objective


@pytest.mark.slow
def test_ira_dual_manipulators():
    """Risk allocation on the dual manipulators: never worse than the uniform split, within Δ,
    and a plan that passes the model's verification."""
    p = sdlcs.get_preset("dual_manipulators")
    res = iterative_risk_allocation(p.system, p.task, delta=0.3, max_iter=3)
    plan = res.plan
    assert plan.objective <= res.uniform_objective * (1 + 1e-6)
    costs = [h.objective for h in res.history]
    assert all(b <= a * (1 + 1e-6) for a, b in zip(costs, costs[1:])), costs
    assert plan.info["risk_allocation"]["allocation"]["total"] <= 0.3 * (1 + 1e-9)
    c = compile_(plan.system, plan.task)
    ver = verify_point(plan.system, plan.task, c.margins, {"x": plan.x, "u": plan.u, "lam": plan.lam, "z": plan.z})
    assert ver.ok, ver.worst
