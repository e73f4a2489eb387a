"""The one-sided closure of a contact touched without force (docs/modeaware.md, eq. MA-7),
against Monte Carlo rollouts that solve the exact LCP at every step (fixed seed).

A mass rests against a compliant wall with no force (gap 0, λ̄ = 0) while noise shakes it:
the wall catches the samples that move into it and lets the others go.  Holding the
contact's mode (the linear closure) overstates the spread and predicts no mean error; the
one-sided closure predicts both:

- Pr(the wall carries force at step k) against the count of samples behind the wall, inside
  its exact Clopper-Pearson interval while the position is still Gaussian (k ≤ 3, where the
  closure is exact), and within 0.03 at every step (the Gaussian closure of the folded state);
- the mean error and the variance of the velocity at k = 2 (the first state the one-sided
  response of k = 1 reaches, where the moments are exact) within 5 standard errors of the
  sample moments;
- the std at every step within 20 % of the measurement (the issue's goal 1), where the linear
  closure misses it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import beta as beta_dist

import sdlcs
from sdlcs.evaluation.montecarlo import evaluate
from sdlcs.model.propagation import propagate_mode_aware

N = 10
SAMPLES = 20_000
N_CP = 20            # the cartpole preset's horizon


def _clopper_pearson(k: int, n: int, conf: float) -> tuple[float, float]:
    a = 1 - conf
    lo = 0.0 if k == 0 else float(beta_dist.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta_dist.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


@pytest.fixture(scope="module")
def touching():
    k, dt = 200.0, 0.05
    system = sdlcs.SDLCS.from_continuous(Ac=[[0, 1], [0, 0]], Bc=[[0], [1.0]], Cc=[[0], [1.0]], gc=[0, 0],
                                         D=[[1, 0]], E=[[0]], F=[[1 / k]], h=[0.0], dt=dt, W=np.diag([1e-8, 4e-6]),
                                         name="touching wall", state_names=["position", "velocity"],
                                         contact_names=["wall"])
    task = sdlcs.Task(N=N, x0=[0.0, 0.0], Q=100 * np.eye(2), R=[[1.0]], eps=1e-3, M=100, lambda_u=50, u_min=0,
                      u_max=0, psi_model="state", delta=0.2, constraints=[
                          sdlcs.ChanceConstraint([1, 0], lo=-0.1, hi=0.1, steps=range(N + 1), share=1 / (4 * (N + 1)),
                                                 name="position")])
    plan = sdlcs.solve(system, task, method="deterministic")
    assert np.all(plan.lam == 0.0) and np.allclose(plan.y, 0.0, atol=1e-9)       # touched without force
    ev = evaluate(plan, SAMPLES, seed=11, replay="eps-consistent", keep_trajectories=True)
    Sigma0 = np.zeros((2, 2))
    pred = {cl: propagate_mode_aware(system, Sigma0, plan.z, plan.lam, closure=cl, y=plan.y, psi_model="state")
            for cl in ("linear", "eps-consistent")}
    return system, plan, ev, pred


def test_engagement_probability_against_exact_binomial_bounds(touching):
    system, plan, ev, pred = touching
    behind = ev.trajectories[:, :N, 0] < 0.0           # the gap at zero force is the position: force iff < 0
    engaged = pred["eps-consistent"].engaged[:, 0]
    for k in (1, 2, 3):           # the position is still Gaussian: the wall's force has not reached it
        lo, hi = _clopper_pearson(int(behind[:, k].sum()), SAMPLES, 0.999)
        assert lo <= engaged[k] <= hi, (k, lo, engaged[k], hi)
    # later the Gaussian closure of the folded state drifts (by about 0.025 at k = N - 1)
    assert np.max(np.abs(behind[:, 1:].mean(axis=0) - engaged[1:])) < 0.03
    assert np.all(pred["linear"].engaged[:, 0] == 0.0)     # the linear closure leaves a contact without force open


def test_mean_and_variance_where_the_closure_is_exact(touching):
    system, plan, ev, pred = touching
    x2 = ev.trajectories[:, 2, 1] - plan.x[2, 1]       # velocity: the first state the response of k = 1 reaches
    se_mean = x2.std() / np.sqrt(SAMPLES)
    c = x2 - x2.mean()
    se_var = np.sqrt((np.mean(c ** 4) - np.mean(c ** 2) ** 2) / SAMPLES)
    cl = pred["eps-consistent"]
    assert abs(cl.mean[2, 1] - x2.mean()) < 5 * se_mean
    assert abs(cl.Sigma_x[2, 1, 1] - x2.var()) < 5 * se_var
    assert x2.mean() > 5 * se_mean                           # the wall pushes the mean away: the linear closure's 0 fails
    assert pred["linear"].mean is not None and np.all(pred["linear"].mean == 0.0)


def test_std_within_twenty_percent_where_the_linear_closure_misses(touching):
    system, plan, ev, pred = touching
    meas = np.sqrt(ev.cov[1:, 0, 0])
    ratio = {cl: meas / np.sqrt(p.Sigma_x[1:, 0, 0]) for cl, p in pred.items()}
    assert np.all(np.abs(ratio["eps-consistent"] - 1.0) < 0.2), ratio["eps-consistent"]
    assert abs(ratio["linear"][-1] - 1.0) > 0.2, ratio["linear"]


def test_closure_predicts_the_cartpole_consistent_plan_that_rests_the_pole_on_a_wall():
    """Round 1's goal-1 miss: the consistent + mode-aware cartpole plan (Δ = 0.1) rests the pole on a
    wall with no force; the linear closure predicts a terminal pole-angle std far below the
    Monte Carlo.  The one-sided closure of that replay predicts the std within 20 % and the
    mean error within 5 standard errors, under both replays (fixed seeds)."""
    from sdlcs.control.modeaware import solve_mode_aware
    from sdlcs.evaluation.spread import spread_report

    p = sdlcs.get_preset("cartpole")
    paper = sdlcs.solve(p.system, p.task.with_delta(0.1))
    plan = solve_mode_aware(p.system, p.task, delta=0.1, method="miqpcc-consistent", initial=paper).plan
    evs = [evaluate(plan, SAMPLES, seed=s, replay=rep) for s, rep in ((7, "exact"), (8, "eps-consistent"))]
    rep = spread_report(plan, evs)
    pole = plan.system.state_names.index("pole angle")
    for ev in evs:
        r = ev.replay
        assert abs(rep.ratio(r, "mode-aware")[N_CP, pole] - 1.0) > 0.2        # the miss of the linear closure
        assert abs(rep.ratio(r, "closure")[N_CP, pole] - 1.0) < 0.2, rep.ratio(r, "closure")[N_CP, pole]
        se = np.sqrt(ev.cov[N_CP, pole, pole] / ev.samples)
        assert abs(rep.predicted_mean[r][N_CP, pole] - rep.measured_mean[r][N_CP, pole]) < 5 * se
