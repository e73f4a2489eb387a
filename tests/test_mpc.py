"""The deadline MPC (sdlcs.control.mpc), its condensed QPs and the elastic problem."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import norm

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import explain_infeasible, solve_compiled
from sdlcs.cli import build_problem, main
from sdlcs.control.mpc import EXACT_EPS, MPC, PATHS, contact_task, window_task
from sdlcs.errors import NoPlanError, ShapeError, TaskError
from sdlcs.evaluation.step import lcs_step
from sdlcs.formulations.miqpcc import x0_free_options
from sdlcs.model.transforms import TERMINAL_SET, decided_rows, locked_steps, receding_task, split_task, subtask
from sdlcs.solvers.condensed import CondensedQP, qp_backend_available
from sdlcs.solvers.modesearch import FixedModeQP

LANDING = "examples/soft_landing.toml"


def _landing():
    return sdlcs.load_system(LANDING), sdlcs.load_task(LANDING)


def _problem(name):
    """The soft-landing file as it is, or a preset at Δ = 0.1."""
    if name == LANDING:
        return _landing()
    p = sdlcs.get_preset(name)
    return p.system, p.task.with_delta(0.1)


# ------------------------------------------------------------------------------------
# condensed fixed-mode QPs
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["cartpole", "sliding_box"])
def test_condensed_qp_matches_the_sparse_model_on_highs(name):
    # oracle: the uncondensed MIQP with its binaries fixed, solved by HiGHS (another model, another solver)
    p = sdlcs.get_preset(name)
    task = p.task.with_delta(0.1)
    plan = sdlcs.solve(p.system, task)
    c = compile_(p.system, task, "miqpcc", **x0_free_options())
    ref = FixedModeQP(c.problem)
    q = CondensedQP(c.problem)
    rng = np.random.default_rng(0)
    compared = 0
    for i in range(6):
        x0 = task.x0 + (0 if i == 0 else 1e-3) * rng.standard_normal(p.system.nx)
        r = q.solve(x0, plan.z)
        v, _ = ref.solve(x0, plan.z)
        if v is None or ref.h.getModelStatus() != ref._hs.HighsModelStatus.kOptimal:
            continue
        assert r.v is not None and r.status == "optimal"
        assert c.problem.objective(r.v) == pytest.approx(c.problem.objective(v), rel=1e-6, abs=1e-9)
        assert np.allclose(c.problem.extract(r.v)["x"][0], x0)
        compared += 1
    assert compared >= 1
    # the MIQP's own optimum with its modes, from its own x0
    assert c.problem.objective(q.solve(task.x0, plan.z).v) == pytest.approx(plan.objective, rel=1e-6)


def test_condensed_backends_agree():
    p = sdlcs.get_preset("sliding_box")
    task = p.task.with_delta(0.1)
    plan = sdlcs.solve(p.system, task)
    c = compile_(p.system, task, "miqpcc", **x0_free_options())
    objs = {}
    for be in ("daqp", "highs", "piqp", "osqp"):
        if not qp_backend_available(be):
            continue
        r = CondensedQP(c.problem, be).solve(task.x0, plan.z)
        assert r.v is not None, be
        objs[be] = c.problem.objective(r.v)
    assert {"daqp", "highs"} <= set(objs)
    for be, o in objs.items():
        assert o == pytest.approx(plan.objective, rel=1e-5), be
    with pytest.raises(ShapeError):
        CondensedQP(c.problem, "nonexistent")


def test_condensed_qp_reports_infeasible_modes():
    s, task = _landing()
    c = compile_(s, task, "miqpcc", **x0_free_options())
    q = CondensedQP(c.problem)
    # contact with the ground at every step from 0.3 m up: the gap rows (14i) cannot hold
    r = q.solve(task.x0, np.ones((task.N, 1)))
    assert r.v is None and r.status != "optimal"


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", LANDING])
def test_daqp_hot_starts_from_its_last_working_set(name):
    # an update keeps the last working set: the same QP again starts from where it ended
    # (1 iteration against 21 on the cartpole, 72 on the box, 26 on the file); with the
    # working set reset at each update the second solve repeated the first
    s, task = _problem(name)
    plan = sdlcs.solve(s, task)
    c = compile_(s, task, "miqpcc", **x0_free_options())
    q = CondensedQP(c.problem, "daqp")
    first = q.solve(task.x0, plan.z)
    again = q.solve(task.x0, plan.z)
    assert first.status == again.status == "optimal"
    assert again.iterations < first.iterations
    # the optimum is HiGHS' on the same condensed QP
    ref = CondensedQP(c.problem, "highs").solve(task.x0, plan.z)
    assert c.problem.objective(again.v) == pytest.approx(c.problem.objective(ref.v), rel=1e-7, abs=1e-9)
    assert c.problem.objective(again.v) == pytest.approx(plan.objective, rel=1e-6)


# ------------------------------------------------------------------------------------
# the elastic problem
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["cartpole", LANDING])
def test_elastic_is_exact_where_a_plan_exists(name):
    s, task = _problem(name)
    plan = sdlcs.solve(s, task)
    ep = solve_compiled(compile_(s, task, "elastic"))
    assert ep.info["slack_total"] == pytest.approx(0.0, abs=1e-7)
    assert ep.objective == pytest.approx(plan.objective, rel=1e-5, abs=1e-7)


def test_elastic_explains_an_infeasible_task_and_its_relaxation_suffices():
    # the landing speed bound 0.2 m/s cannot bring the body from 0.3 m down by step N-3
    system, task = build_problem(LANDING, ["v_land=0.2"], None, None)[1:]
    with pytest.raises(NoPlanError):
        sdlcs.solve(system, task)
    ex = explain_infeasible(system, task)
    rel = ex["relaxations"]
    assert rel and ex["slack_total"] > 1e-4
    assert all(r.slack > 0 for r in rel) and [r.slack for r in rel] == sorted((r.slack for r in rel), reverse=True)
    names = {r.constraint for r in rel}
    assert names <= {"landing speed", "ground squeeze", "landed"}
    # oracle: the task with exactly those bounds loosened by the slack (and nothing else) has a plan
    ineq = task.inequalities()
    b = ineq.b.copy()
    for r in rel:
        b[ineq.names.index(r.name)] += r.slack * (1 + 1e-6) + 1e-9
    loosened = split_task(task, b=b)
    plan = sdlcs.solve(system, loosened)
    assert plan.objective <= ex["objective"] * (1 + 1e-4) + 1e-6
    # and the elastic plan itself meets the loosened rows: verified by solve_compiled
    assert ex["plan"].status in ("optimal", "feasible")


def test_elastic_refuses_strengthening_options():
    s, task = _landing()
    with pytest.raises(TaskError, match="hard state"):
        compile_(s, task, "elastic", formulation="default")
    with pytest.raises(TaskError, match="penalty"):
        compile_(s, task, "elastic", penalty=-1)
    with pytest.raises(TaskError, match="allocation"):
        compile_(s, task, "elastic", allocation="joint")


def test_an_elastic_point_is_verified_against_the_rows_its_slack_loosened():
    # the one verification hook (Compiled.finish): the plan carries the model's margins and
    # its slack; the check uses the rows loosened by that slack
    from sdlcs.formulations.base import PointMargins

    system, task = build_problem(LANDING, ["v_land=0.2"], None, None)[1:]   # infeasible without slack
    c = compile_(system, task, "elastic")
    plan = solve_compiled(c)
    pm = c.point_margins(plan.point)
    assert isinstance(pm, PointMargins)
    assert np.array_equal(pm.margins.tightening, c.margins.tightening)
    slack = pm.info["slack"]
    assert slack.sum() > 1e-4
    assert np.allclose(pm.check.tightening, c.margins.tightening - c.finish.norm * slack)
    assert not np.allclose(pm.check.tightening, pm.margins.tightening)
    assert plan.info["slack_total"] == pytest.approx(float(slack.sum()))


def test_cli_solve_prints_the_elastic_explanation(capsys):
    code = main(["solve", LANDING, "--set", "v_land=0.2"])
    err = capsys.readouterr().err
    assert code == 1
    assert "elastic problem" in err and "relax by" in err and "@k=" in err
    code = main(["solve", LANDING, "--set", "v_land=0.2", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["status"] == "infeasible"
    assert out["elastic"]["relaxations"] and out["elastic"]["slack_total"] > 0


# ------------------------------------------------------------------------------------
# the receding window
# ------------------------------------------------------------------------------------
def test_receding_task_keeps_the_rows_and_holds_the_terminal_set():
    p = sdlcs.get_preset("cartpole")
    s, task = p.system, p.task
    N, H = task.N, 8
    ineq = task.inequalities()
    for t in (0, 5, 15, 19, 25):
        rt = receding_task(s, task, t, task.x0, H)
        ri = rt.inequalities()
        assert rt.N == H
        inside = [(l, int(ineq.k[l]) - t) for l in range(len(ineq)) if t < ineq.k[l] <= min(t + H, N)]
        term = [(l, kk - t) for l in range(len(ineq)) if ineq.k[l] == N for kk in range(max(N, t) + 1, t + H + 1)]
        assert len(ri) == len(inside) + len(term)
        soft = np.array([TERMINAL_SET in nm for nm in ri.names])
        assert soft.sum() == len(term)
        assert np.all(ri.k[soft] + t > N) and np.all(ri.k[~soft] + t <= N)
        # allocated: every row keeps its individual risk
        assert np.allclose(np.sort(ri.share * rt.delta),
                           np.sort([ineq.share[l] * task.delta for l, _ in inside + term]))
        assert rt.theta(s) == pytest.approx(task.theta(s))
    hard = receding_task(s, task, 15, task.x0, H, terminal_set=False)
    assert not any(TERMINAL_SET in nm for nm in hard.inequalities().names)
    with pytest.raises(TaskError):
        receding_task(s, task, 0, task.x0, 0)


# ------------------------------------------------------------------------------------
# the controller
# ------------------------------------------------------------------------------------
class _Clock:
    """An injected clock: every reading advances it by ``tick`` seconds."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick = 0.0, tick

    def __call__(self) -> float:
        self.now += self.tick
        return self.now


def test_step_accounts_for_its_deadline_with_an_injected_clock():
    s, task = _landing()
    # a clock so slow that the deadline is gone before the first try: nothing runs, the
    # previous plan's next input is returned, flagged, and counted as a miss
    slow = MPC(s, task, deadline=0.5, background=None, clock=_Clock(1.0))
    slow.reset()
    r = slow.step(task.x0)
    assert r.path == "shifted" and not r.verified and r.qps == 0
    assert r.deadline_miss and r.latency > 0.5
    assert np.allclose(r.u, slow._initial[task.x0.tobytes()].u[0])
    # a fast clock: every try fits, the QP answers, no miss; the latency is what the clock said
    fast = MPC(s, task, deadline=0.5, background=None, clock=_Clock(1e-6))
    fast.reset()
    r = fast.step(task.x0)
    assert r.path == "qp" and r.verified and not r.deadline_miss and r.qps == 1
    assert r.latency == pytest.approx(1e-6 * round(r.latency / 1e-6))
    assert fast.t == 1


def test_a_receding_horizon_shorter_than_the_task_resets_and_steps():
    # H = 10 on the cartpole: the first plan's mode polish met a fixed-mode QP on which
    # HiGHS' QP solver cycles (455,812 iterations in 3 s, no end); its iteration limit
    # now ends that QP as not solved, and the polish goes on without it
    p = sdlcs.get_preset("cartpole")
    task = p.task.with_delta(0.1)
    qp = FixedModeQP(compile_(p.system, task, "miqpcc").problem)
    assert qp.h.getOptionValue("qp_iteration_limit")[1] < 10**6
    with MPC(p.system, task, horizon=10, background=None) as ctrl:
        ctrl.reset()
        x = task.x0
        for _ in range(3):
            r = ctrl.step(x)
            assert r.verified or r.path == "shifted"
            x = lcs_step(p.system, x[None], r.u).x[0]


def test_mpc_validates_its_arguments():
    s, task = _landing()
    with pytest.raises(TaskError):
        MPC(s, task, mode="tube")
    with pytest.raises(TaskError):
        MPC(s, task, deadline=0)
    with pytest.raises(TaskError):
        MPC(s, task, method="erm")
    with pytest.raises(TaskError, match="contact"):
        MPC(s, task, contact="soft")
    # the defaults chosen by measurement (docs/mpc.md): exact contact in shrinking mode, relaxed in receding
    assert MPC(s, task, mode="shrinking", background=None).contact == "exact"
    assert MPC(s, task, background=None).contact == "relaxed"
    ctrl = MPC(s, task, background=None)
    with pytest.raises(TaskError, match="reset"):
        ctrl.step(task.x0)
    ctrl.reset()
    with pytest.raises(ShapeError):
        ctrl.step(np.zeros(3))
    with pytest.raises(TaskError):
        ctrl.step(np.array([np.nan, 0.0]))


def test_a_python_built_system_runs_an_episode():
    # the system of examples/soft_landing.py, built in Python
    m, k, grav, dt, N = 1.0, 500.0, 9.81, 0.05, 12
    system = sdlcs.SDLCS.from_continuous(Ac=[[0, 1], [0, 0]], Bc=[[0], [1 / m]], Cc=[[0], [1 / m]], gc=[0, -grav],
                                         D=[[1, 0]], E=[[0]], F=[[1 / k]], h=[0], dt=dt, W=np.diag([1e-8, 1e-6]),
                                         std_F=[[1e-6]], std_h=[1e-5])
    task = sdlcs.Task(N=N, x0=[0.2, 0.0], Q=np.zeros((2, 2)), R=[[1e-3]], eps=1e-3, M=100, lambda_u=30, u_min=0,
                      u_max=30, psi_model="param", delta=0.1, constraints=[
                          sdlcs.ChanceConstraint([0, 1], lo=-0.6, steps=range(N + 1), share=1 / (4 * (N + 1))),
                          sdlcs.ChanceConstraint([1, 0], hi=0.01, steps=range(N - 2, N + 1), share=1 / 12)])
    with sdlcs.MPC(system, task, horizon=8, deadline=10.0, background=None) as ctrl:
        ctrl.reset()
        x = task.x0.copy()
        for t in range(N + 3):          # receding mode runs past the task's horizon (terminal set held)
            r = ctrl.step(x)
            assert r.path in PATHS and r.verified == (r.path != "shifted")
            x = lcs_step(system, x[None], r.u).x[0]
        assert x[0] <= 0.01 + 1e-6


def test_process_background_result_is_adopted_later_and_step_does_not_wait():
    s, task = _landing()
    with MPC(s, task, deadline=10.0, background="process") as ctrl:
        ctrl.reset()
        x = task.x0.copy()
        r0 = ctrl.step(x)
        assert ctrl._bg.submit(0, task.x0)            # ask for the MIQP from x0, as a failed step would
        x = lcs_step(s, x[None], r0.u).x[0]
        r1 = ctrl.step(x)                              # returns whether or not the worker is done
        assert r1.path in PATHS
        res = ctrl._bg.wait(120.0)                     # the test waits; step never does
        assert res is not None and res["z"] is not None and res["t"] == 0
        x = lcs_step(s, x[None], r1.u).x[0]
        r2 = ctrl.step(x)
        assert "background" in r2.phases               # its modes were tried at step 2
        assert ctrl.stats["background_results"] == 1


def _run(system, task, episodes, **kw):
    from sdlcs.control.closedloop import closed_loop

    return closed_loop(system, task, samples=episodes, seed=4, **kw)


@pytest.mark.parametrize("name,controller", [("cartpole", "mpc"), ("sliding_box", "mpc"), (LANDING, "mpc"),
                                             ("cartpole", "shrinking"), ("sliding_box", "shrinking"),
                                             ("dual_manipulators", "shrinking"), (LANDING, "shrinking")])
def test_mpc_end_to_end_deadline_accounting_and_verification(name, controller):
    s, task = _problem(name)
    deadline = 5.0        # generous: the test checks the accounting, not the speed
    res = _run(s, task, 2, controller=controller, deadline=deadline)
    assert res.info["contact"] == ("exact" if controller == "shrinking" else "relaxed")
    N = task.N
    assert res.latency.shape == (2, N) and np.all(res.latency > 0)
    # every step returns within its deadline or is counted as a miss
    assert np.array_equal(res.deadline_miss, res.latency > deadline)
    assert res.summary()["deadline_misses"] == int(res.deadline_miss.sum())
    # every returned input is verified or flagged (only the previous plan's input is unverified)
    assert set(res.path.ravel()) <= set(PATHS)
    assert np.array_equal(~res.verified, res.path == "shifted")
    assert np.all(res.slack[res.path != "elastic"] == 0)
    assert np.all(np.isfinite(res.inputs))
    assert np.allclose(res.trajectories[:, 0], task.x0)


@pytest.mark.slow
def test_mpc_end_to_end_on_the_dual_manipulators():
    p = sdlcs.get_preset("dual_manipulators")
    res = _run(p.system, p.task.with_delta(0.3), 2, controller="mpc", deadline=10.0)
    assert np.array_equal(res.deadline_miss, res.latency > 10.0)
    assert np.array_equal(~res.verified, res.path == "shifted")


def test_same_seed_same_results_for_any_jobs():
    s, task = _landing()
    plan = sdlcs.solve(s, task)
    for controller in ("mpc", "shrinking"):        # the receding (relaxed) and shrinking (exact contact) defaults
        a = _run(s, task, 3, controller=controller, open_loop=plan, jobs=1)
        b = _run(s, task, 3, controller=controller, open_loop=plan, jobs=2, chunk=1)
        assert np.array_equal(a.trajectories, b.trajectories) and np.array_equal(a.path, b.path)
        assert a.violations == b.violations and a.cost_mean == b.cost_mean


def _replay_error(system, plan):
    """Largest gap between a plan's states and the exact LCP's one-step answer to its inputs (an independent oracle)."""
    X, U = np.asarray(plan["x"]), np.asarray(plan["u"])
    return max(float(np.abs(lcs_step(system, X[k][None], U[k][None]).x[0] - X[k + 1]).max()) for k in range(len(U)))


@pytest.mark.parametrize("name", ["cartpole", "dual_manipulators"])
def test_exact_contact_windows_plan_the_force_the_exact_lcp_gives(name):
    # contact="exact" (the default) plans the forces of the exact LCP at the mean; the task's ε-relaxed
    # complementarity plans phantom forces that the LCP does not give (the cause of the closed loop's premium)
    p = sdlcs.get_preset(name)
    err = {}
    for contact in ("exact", "relaxed"):
        with MPC(p.system, p.task, mode="shrinking", background=None, contact=contact) as ctrl:
            ctrl.reset()
            r = ctrl.step(p.task.x0)
            assert r.verified
            err[contact] = _replay_error(p.system, r.plan)
    assert err["exact"] < 1e-4 < 1e-3 < err["relaxed"]


def test_contact_task_gives_the_pairs_risk_to_the_state_rows():
    p = sdlcs.get_preset("cartpole")
    tk = contact_task(p.system, p.task, "exact")
    assert tk.psi_model == "none" and tk.eps == min(p.task.eps, EXACT_EPS)
    assert contact_task(p.system, p.task, "relaxed") is p.task
    m_exact = compile_(p.system, tk, "miqpcc").margins
    m_task = compile_(p.system, p.task, "miqpcc").margins
    assert np.all(m_exact.psi == 0) and np.any(m_task.psi > 0)
    # Boole's split with no risk on the pairs: the state rows alone spend the task's total, in the same proportions
    s_exact, s_task = tk.inequalities().share, p.task.inequalities().share
    assert s_exact.sum() == pytest.approx(p.task.total_risk(p.system), rel=1e-9)
    assert tk.total_risk(p.system) == pytest.approx(p.task.total_risk(p.system), rel=1e-9)
    assert np.allclose(s_exact / s_exact.sum(), s_task / s_task.sum())
    # so every state row's margin (eq. 13's kappa, a larger risk) is smaller, and the same Sigma
    assert np.allclose(m_exact.kappa, m_task.kappa) and np.all(m_exact.alpha < m_task.alpha)
    with pytest.raises(TaskError, match="contact"):
        contact_task(p.system, p.task, "soft")


# ------------------------------------------------------------------------------------
# decided rows
# ------------------------------------------------------------------------------------
def _unmoved_steps(system, a, H, rng):
    """Leading window steps at which a' x does not move when the inputs and forces do (simulated: an oracle)."""
    vals = []
    for _ in range(4):
        x = np.zeros(system.nx)
        row = []
        for _k in range(H):
            u, lam = rng.normal(size=system.nu), rng.uniform(0, 3, size=system.nc)
            x = system.A @ x + system.B @ u + system.C @ lam + system.g
            row.append(float(a @ x))
        vals.append(row)
    moved = np.ptp(np.array(vals), axis=0) > 1e-12
    return int(np.argmax(moved)) if moved.any() else H


def _triple_integrator():
    """Position, speed, acceleration; the input is the jerk, one contact pushes on the acceleration."""
    dt, N = 0.1, 8
    system = sdlcs.SDLCS.from_continuous(Ac=[[0, 1, 0], [0, 0, 1], [0, 0, 0]], Bc=[[0], [0], [1]], Cc=[[0], [0], [1]],
                                         gc=[0, 0, 0], D=[[1, 0, 0]], E=[[0]], F=[[1.0]], h=[0.5], dt=dt,
                                         W=np.diag([1e-6, 1e-6, 1e-6]))
    task = sdlcs.Task(N=N, x0=[0.0, 0.0, 0.0], Q=np.zeros((3, 3)), R=[[1.0]], eps=1e-3, M=100, lambda_u=30,
                      delta=0.1, constraints=[
                          sdlcs.ChanceConstraint([1, 0, 0], lo=-1.0, hi=1.0, steps=range(N + 1),
                                                 share=1 / (4 * (N + 1))),
                          sdlcs.ChanceConstraint([0, 1, 0], lo=-2.0, steps=range(N + 1), share=1 / (4 * (N + 1)))])
    return system, task


@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators", LANDING, "triple"])
def test_decided_rows_are_those_no_input_or_force_reaches_and_an_earlier_replan_held(name):
    s, task = _triple_integrator() if name == "triple" else _problem(name)
    rng = np.random.default_rng(3)
    seen = 0
    for t in (0, 1, 2, 5):
        full = subtask(s, task, t, task.x0)
        ineq = full.inequalities()
        ell = np.array([_unmoved_steps(s, ineq.a[l], full.N, rng) for l in range(len(ineq))])
        # decided: the row at window step j does not move (j <= ell), and the re-plan at
        # t + j - ell - 1 >= 0 reached it (none at t = 0)
        want = (ineq.k <= ell) & (t + ineq.k >= ell + 1) & (t >= 1)
        got = decided_rows(s, full, t)
        assert np.array_equal(got, want), (t, ineq.names)
        seen += int(got.sum())
        # the MPC's window leaves exactly those out
        kept = window_task(s, task, "shrinking", t, task.x0, task.N, "allocated").inequalities()
        assert list(kept.names) == [nm for nm, d in zip(ineq.names, got) if not d]
    assert seen > 0                     # every system here has a row that its next input cannot reach
    if name == "triple":                # the position row: two steps out of reach (a jerk input)
        assert locked_steps(s, np.array([1.0, 0, 0]), 10) == 2
    # receding windows of H steps: a row stays if the re-plan that reaches it does not see it (ell + 1 > H),
    # and the terminal set past N (a cost) always stays
    for H in (1, 2, 6):
        for t in (1, 4, task.N - 1, task.N + 3):
            full = receding_task(s, task, t, task.x0, H)
            ineq = full.inequalities()
            ell = np.array([_unmoved_steps(s, ineq.a[l], H + 2, rng) for l in range(len(ineq))])
            term = np.array([TERMINAL_SET in nm for nm in ineq.names], bool)
            want = (ineq.k <= ell) & (t + ineq.k >= ell + 1) & (ell + 1 <= H) & ~term
            assert np.array_equal(decided_rows(s, full, t, H), want), (H, t)
            kept = window_task(s, task, "receding", t, task.x0, H, "allocated").inequalities()
            assert list(kept.names) == [nm for nm, d in zip(ineq.names, want) if not d]


def test_a_decided_row_past_its_bound_is_reported_and_is_no_slack():
    s, task = _landing()
    N = task.N
    with MPC(s, task, mode="shrinking", background=None) as ctrl:
        ctrl.reset()
        x = task.x0
        for t in range(N - 1):           # the noise-free landing, up to the last step
            r = ctrl.step(x)
            assert r.verified and r.decided == []
            x = lcs_step(s, x[None], r.u).x[0]
        assert x[0] < 0                  # on the spring floor
        # a measured state whose next height lies past the ground-squeeze bound whatever the thrust
        # (the next height is z + dt v; the thrust moves only the speed)
        x = np.array([x[0], (-0.051 - x[0]) / s.A[0, 1]])
        r = ctrl.step(x)
    assert r.verified and r.path != "elastic" and r.slack == 0.0 and r.relaxed == []
    assert [nm for nm, _ in r.decided] == [f"ground squeeze <= 0.05 @k={N}"]     # -height <= 0.05
    # the oracle: the next height's mean against the bound its one-step margin gives (sigma_1 from W alone:
    # the force enters the speed, not the height)
    row = [c for c in contact_task(s, task, "exact").constraints if c.name == "ground squeeze"][0]
    alpha = norm.isf(row.share * task.delta)
    z_next = x[0] + s.A[0, 1] * x[1]        # A = I + dt Ac (Euler)
    assert z_next == pytest.approx(-0.051)
    assert r.decided[0][1] == pytest.approx((-0.05 + alpha * np.sqrt(s.W[0, 0])) - z_next, rel=1e-6)
    assert r.plan["x"][1][0] == pytest.approx(z_next, abs=1e-9)


def test_closed_loop_on_the_landing_file_needs_no_slack():
    # the soft-landing file's only slack steps were its decided rows (a height the thrust can no longer move)
    s, task = _landing()
    res = _run(s, task, 30, controller="shrinking")
    sm = res.summary()
    assert sm["slack_steps"] == 0 and sm["unverified_steps"] == 0
    assert sm["decided_steps"] == int(res.decided.sum()) > 0
    # kept in, those rows are the slack steps; the inputs here are the same
    old = _run(s, task, 30, controller="shrinking", keep_decided=True)
    assert old.summary()["slack_steps"] == sm["decided_steps"] and not old.decided.any()
    assert np.allclose(old.inputs, res.inputs, rtol=0, atol=1e-7)
    assert res.info["keep_decided"] is False and old.info["keep_decided"] is True


def test_states_are_solved_by_a_dense_lu_and_a_singular_block_is_refused():
    # the condensation's state solve against numpy's own solve, and a block that does not
    # determine the states (a zero row) is a ShapeError, not a LAPACK warning or NaNs
    import scipy.sparse as sp

    from sdlcs.solvers.condensed import _solve_states
    rng = np.random.default_rng(1)
    E = np.eye(12) - np.tril(rng.normal(size=(12, 12)) * 0.3, -1)
    B = rng.normal(size=(12, 40))
    assert np.allclose(_solve_states(sp.csc_matrix(E), B), np.linalg.solve(E, B), atol=1e-12)
    E[5] = 0.0
    with pytest.raises(ShapeError, match="do not determine the states"):
        _solve_states(sp.csc_matrix(E), B)
