import numpy as np
import pytest

import sdlcs
from sdlcs import ChanceConstraint, Task
from sdlcs.errors import TaskError


def task(**kw):
    base = dict(N=5, x0=[0.0, 0.0], Q=np.zeros((2, 2)), R=[[1.0]], delta=0.1, eps=0.01, M=10.0, lambda_u=5.0)
    base.update(kw)
    return Task(**base)


@pytest.mark.parametrize("delta", [-0.1, 0.0, 0.51, np.nan])
def test_delta_range(delta):
    with pytest.raises(TaskError):
        task(delta=delta)


def test_eps_and_horizon():
    with pytest.raises(TaskError, match="ε"):
        task(eps=0.0)
    with pytest.raises(TaskError, match="horizon"):
        task(N=0)


def test_q_psd_and_r_pd():
    with pytest.raises(TaskError, match="semidefinite"):
        task(Q=np.diag([1.0, -1.0]))
    with pytest.raises(TaskError, match="positive definite"):
        task(R=[[0.0]])


def test_m_smaller_than_lambda_u_rejected_against_system():
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError, match="M=0.5 is smaller than lambda_u"):
        p.task.replace(M=0.5).check_against(p.system)


def test_two_sided_split_and_steps():
    c = ChanceConstraint([1.0, 0.0], lo=-1.0, hi=2.0, steps=range(3), share=0.1, name="x1")
    t = task(constraints=[c])
    ineq = t.inequalities()
    assert len(ineq) == 6
    np.testing.assert_allclose(ineq.share, 0.05)
    np.testing.assert_allclose(ineq.b[:3], 2.0)
    np.testing.assert_allclose(ineq.b[3:], 1.0)
    np.testing.assert_allclose(ineq.a[3:], [[-1.0, 0.0]] * 3)
    with pytest.raises(TaskError, match="outside 0..N"):
        task(constraints=[ChanceConstraint([1.0, 0.0], hi=1.0, steps=[7], share=0.1)])
    with pytest.raises(TaskError, match="lo=3.0 exceeds hi=1.0"):
        ChanceConstraint([1.0, 0.0], lo=3.0, hi=1.0, share=0.1)


def test_roundtrip_dict():
    p = sdlcs.get_preset("sliding_box")
    t2 = Task.from_dict(p.task.to_dict())
    assert t2.to_dict() == p.task.to_dict()


def test_cartpole_budget():
    p = sdlcs.get_preset("cartpole")
    # Δ/(4N) per constraint per step and per terminal pair, Δ/2 for complementarity (BENCHMARKS.md)
    assert p.task.total_risk(p.system) == pytest.approx(0.5 + 0.5 + 2 / 80)
    assert p.task.theta(p.system) == pytest.approx(0.1 / (2 * 20 * 2))


def test_r_definite_to_a_relative_tolerance_and_bounds_named_by_the_system():
    task(R=np.diag([1.0, 1e-9]))  # cond 1e9: positive definite
    with pytest.raises(TaskError, match=r"R: must be positive definite .* counts as 0"):
        task(R=np.diag([1.0, 1e-12]))
    with pytest.raises(TaskError, match=r"R: must be positive definite .* it is zero"):
        task(R=np.zeros((1, 1)))
    p = sdlcs.get_preset("cartpole")
    with pytest.raises(TaskError, match=r"lambda_u: must be a list of 2 numbers \(one per contact: wall 1, wall 2\)"):
        p.task.replace(lambda_u=[1.0, 2.0, 3.0]).bounds(p.system)
    with pytest.raises(TaskError, match=r"u_max\[force\]: is nan"):
        p.task.replace(u_max=[np.nan]).bounds(p.system)
