"""Every formulation option of the MIQPCC compiler keeps the paper's optimal objective.

The options (valid big-M per row, mode fixing, convex-hull cuts, indicator constraints,
branching priorities, MIP starts) change how the model is written, never its feasible set in
(x̄, u, λ, z).  This file checks that

- ``formulation="paper"`` is exactly the paper's model (one M in every row, nothing fixed);
- every option and the defaults give the paper formulation's optimum to 1e-6 relative, against
  reference optima stored here (computed once to a 1e-9 gap with tight feasibility
  tolerances; see ``REFERENCE``).  A representative case per preset runs by default, the full
  grid of presets x Δ x options under ``-m slow``;
- the bounds, fixings and cuts are valid: the paper's optimal plans at smaller Δ (feasible for
  every larger Δ and for the deterministic twin, since the feasible set grows with Δ) satisfy
  every strengthened model, the LP bounds agree with an independent LP solver, and the hull cuts
  hold on the mode polytopes they are built from.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest
import scipy.sparse as sp

import sdlcs
from sdlcs.api import compile as compile_
from sdlcs.api import plan_from_result
from sdlcs.errors import TaskError
from sdlcs.formulations import common as cm
from sdlcs.formulations import strengthen as st
from sdlcs.formulations.miqpcc import DEFAULT_OPTIONS, PAPER_OPTIONS, resolve_options
from sdlcs.solvers.base import SolverSettings, Termination, get_backend

#: Optimal objectives of the paper's formulation, by (system, Δ) with Δ None = deterministic.
#: Cartpole and box: Gurobi 14 on formulation="paper", MIPGap 1e-9, Feasibility/Optimality/
#: IntFeas tolerances 1e-9 (proved gaps below 1e-15).  Dual manipulators (beyond the pip
#: licence of Gurobi): SCIP 10 at a 1e-7 gap (proved gaps 7e-11 .. 1.7e-7), agreeing with
#: formulation="paper" at a 1e-6 gap.
REFERENCE: dict[tuple[str, float | None], float] = {
    ("cartpole", 0.5): 0.8410587258081941,
    ("cartpole", 0.2): 0.8498335449321331,
    ("cartpole", 0.1): 0.8560595916292164,
    ("cartpole", 0.02): 0.8694423874652688,
    ("cartpole", None): 0.7609245883453514,
    ("sliding_box", 0.5): 25.093452841672928,
    ("sliding_box", 0.1): 25.253992717026676,
    ("sliding_box", 0.01): 25.447248453694694,
    ("sliding_box", 0.002): 25.565651270877076,
    ("sliding_box", None): 24.45798750499898,
    ("dual_manipulators", 0.5): 3755.1342795632027,
    ("dual_manipulators", 0.4): 6838.586868496548,
    ("dual_manipulators", 0.3): 12877.856184356053,
    ("dual_manipulators", 0.2): 12916.387771778933,
    ("dual_manipulators", None): 1455.966138673813,
}

#: Option sets checked against the reference (name -> compiler keyword arguments).
OPTION_SETS: dict[str, dict] = {
    "default": {},
    "paper": {"formulation": "paper"},
    "paper+tight(lp)": {"formulation": "paper", "big_m": "tight", "bounds": "lp", "bound_rounds": 2},
    "paper+tight(interval)": {"formulation": "paper", "big_m": "tight", "bounds": "interval"},
    "paper+fix": {"formulation": "paper", "fix_modes": True, "bounds": "lp", "bound_rounds": 2},
    "paper+hull": {"formulation": "paper", "cuts": "hull"},
    "paper+priorities": {"formulation": "paper", "priorities": True},
    "paper+indicators": {"formulation": "paper", "indicators": True},
    "default+indicators": {"indicators": True},
    "default+priorities": {"priorities": True},
}

ALL_CASES = [(name, d) for name in ("cartpole", "sliding_box", "dual_manipulators")
             for d in (*sdlcs.get_preset(name).table_deltas, None)]
FAST_CASES = [("cartpole", 0.1), ("sliding_box", 0.1), ("dual_manipulators", 0.3)]
#: option sets run on the dual manipulators in the fast suite (each solve takes seconds)
FAST_DUAL_OPTIONS = ("default", "paper+hull", "paper+tight(interval)")


def _task(name, delta):
    p = sdlcs.get_preset(name)
    return p, ("deterministic" if delta is None else "miqpcc"), (p.task if delta is None else p.task.with_delta(delta))


@functools.lru_cache(maxsize=None)
def _compiled(name, delta, opt_name):
    p, method, task = _task(name, delta)
    return compile_(p.system, task, method, **OPTION_SETS[opt_name])


def _solve(c, gap=5e-7, time_limit=None):
    """Solve on the default backend (SCIP)."""
    return get_backend("scip").solve(c.problem, SolverSettings(mip_gap=gap, time_limit=time_limit))


def _ids(cases):
    return [f"{n}-{'det' if d is None else d}" for n, d in cases]


# ------------------------------------------------------------------ the paper's formulation


def test_paper_preset_is_the_papers_model():
    p, method, task = _task("cartpole", 0.1)
    c = compile_(p.system, task, method, formulation="paper")
    prob, m = c.problem, c.margins
    N, nc = task.N, p.system.nc
    K = N * nc
    zs = prob.layout["z"].slice
    assert np.all(prob.lb[zs] == 0) and np.all(prob.ub[zs] == 1)        # nothing fixed
    assert prob.priority is None and prob.start is None and prob.indicators is None
    A = sp.csr_matrix(prob.A_in)
    zcols = prob.layout["z"].offset + np.arange(K)
    # 14g: λ - M z <= 0 ; 14i: ȳ + (M - hi_c) z <= M - h
    np.testing.assert_allclose(A[:K][:, zcols].diagonal(), -task.M)
    np.testing.assert_allclose(A[2 * K:3 * K][:, zcols].diagonal(), task.M - m.contact_hi.ravel())
    np.testing.assert_allclose(prob.b_in[2 * K:3 * K], task.M - np.tile(p.system.h, N))
    assert prob.A_in.shape[0] == 3 * K + len(m.ineq)
    assert c.options["formulation"] == "paper" and c.options["big_m"] == "paper"


def test_options_are_recorded_and_validated():
    p, method, task = _task("cartpole", 0.1)
    c = compile_(p.system, task, method)
    for k in DEFAULT_OPTIONS:
        assert k in c.options
    assert c.options["formulation"] == "default"
    assert resolve_options("paper") == PAPER_OPTIONS
    with pytest.raises(TaskError, match="unknown MIQPCC option"):
        compile_(p.system, task, method, bigm="tight")
    with pytest.raises(TaskError, match="big_m"):
        compile_(p.system, task, method, big_m="huge")
    with pytest.raises(TaskError, match="formulation"):
        compile_(p.system, task, method, formulation="gurobi")
    with pytest.raises(TaskError, match="fix_modes"):
        compile_(p.system, task, method, fix_modes="yes")


# ------------------------------------------------------------------ validity of bounds and cuts


@functools.lru_cache(maxsize=None)
def _paper_plans(name):
    """The paper's optimal points at every Δ of the table, smallest Δ first."""
    p = sdlcs.get_preset(name)
    out = []
    for d in sorted(p.table_deltas):
        c = _compiled(name, d, "paper")
        r = _solve(c, gap=1e-6)
        assert r.termination is Termination.OPTIMAL
        out.append((d, r.x))
    return out


@pytest.mark.parametrize("name", ["cartpole", "sliding_box"])
def test_strengthened_models_contain_the_papers_feasible_points(name):
    p = sdlcs.get_preset(name)
    plans = _paper_plans(name)
    for d in (*p.table_deltas, None):
        c = _compiled(name, d, "default")
        prob = c.problem
        for d0, x in plans:
            if d is not None and d0 > d:
                continue                        # only smaller Δ (or equal) are feasible at d
            res = prob.residuals(x)
            scale = 1e-6 * max(1.0, float(np.abs(x).max()))
            assert res["ineq"] <= scale and res["bounds"] <= scale and res["eq"] <= scale, (d0, d, res)


def _lp_max(R, row, fix_col, fix_val):
    """max row·v over the relaxation R with one column fixed (scipy's HiGHS): (status, value)."""
    from scipy.optimize import linprog

    A, lhs, rhs, lb, ub = R["A"], R["lhs"], R["rhs"], R["lb"].copy(), R["ub"].copy()
    eq = np.isfinite(lhs) & (lhs == rhs)
    Aub = sp.vstack([A[~eq & np.isfinite(rhs)], -A[~eq & np.isfinite(lhs)]])
    bub = np.concatenate([rhs[~eq & np.isfinite(rhs)], -lhs[~eq & np.isfinite(lhs)]])
    lb[fix_col] = ub[fix_col] = fix_val
    sol = linprog(-row, A_ub=Aub, b_ub=bub, A_eq=A[eq], b_eq=rhs[eq], bounds=list(zip(lb, ub)), method="highs")
    return sol.status, (-sol.fun if sol.status == 0 else np.nan)


@pytest.mark.parametrize("name,delta", [("cartpole", 0.1), ("sliding_box", 0.002), ("dual_manipulators", None)])
def test_lp_bounds_agree_with_an_independent_lp(name, delta):
    """One round of bound tightening lies between two independent LPs (scipy's HiGHS).

    Within a round the tightening applies every mode fixing it has proved to the LPs that
    follow (valid: a fixed mode is impossible for every feasible point), so its bound for a
    pair lies between the LP over the relaxation with the final fixings (smaller) and the LP
    over the relaxation it started from (larger).
    """
    p, method, task = _task(name, delta)
    m = cm.prepare(p.system, task, stochastic=delta is not None)
    pre = cm.precheck(p.system, task, m)
    b0 = st.reachability_bounds(p.system, task, m, pre)
    b1 = st.lp_bounds(p.system, task, m, b0, rounds=1)
    R0 = st._relaxation_rows(p.system, task, m, b0)
    fin = st.ModeBounds("test", b0.lam_hi, b0.y_hi_free, b1.contact_ok, b1.free_ok, b0.x_lo, b0.x_hi)
    R1 = st._relaxation_rows(p.system, task, m, fin)
    rng = np.random.default_rng(0)
    nc = p.system.nc
    zoff = R0["lay"]["z"].offset
    checked = 0
    for r in rng.permutation(task.N * nc):
        k, i = divmod(int(r), nc)
        if not (b0.contact_ok[k, i] and b0.free_ok[k, i] and b1.free_ok[k, i]):
            continue
        row = R0["Y"].getrow(r).toarray().ravel()
        st0, v0 = _lp_max(R0, row, zoff + r, 0.0)
        st1, v1 = _lp_max(R1, row, zoff + r, 0.0)
        assert st0 == 0 and st1 == 0
        hi, lo = v0 + R0["h"][r], v1 + R0["h"][r]
        tol = 1e-6 * max(1.0, abs(hi))
        assert lo - tol <= b1.y_hi_free[k, i] <= min(b0.y_hi_free[k, i], hi + 2 * tol), (k, i, lo, b1.y_hi_free[k, i], hi)
        checked += 1
        if checked == 5:
            break
    assert checked > 0


def test_lp_bounds_hold_for_the_mixed_integer_model():
    """Exact check on a few pairs: the largest gap without contact and the largest force in
    contact over the paper's MIQP itself (a MILP, solved by SCIP) are within the bounds."""
    import dataclasses

    p, method, task = _task("cartpole", 0.1)
    m = cm.prepare(p.system, task)
    b = st.lp_bounds(p.system, task, m, st.reachability_bounds(p.system, task, m, cm.precheck(p.system, task, m)))
    c = _compiled("cartpole", 0.1, "paper")
    prob = c.problem
    nc = p.system.nc
    Y = cm.linear_blocks(p.system, task.N, prob.layout)["Y"].tocsr()
    zoff, loff = prob.layout["z"].offset, prob.layout["lam"].offset
    free = [(k, i) for k in range(task.N) for i in range(nc) if b.free_ok[k, i] and b.contact_ok[k, i]]
    for k, i in free[:: max(1, len(free) // 3)][:3]:
        r = k * nc + i
        for mode in (0, 1):
            lb, ub = prob.lb.copy(), prob.ub.copy()
            lb[zoff + r] = ub[zoff + r] = mode
            q = np.zeros(prob.n)
            if mode == 0:
                q[Y[r].indices] = -Y[r].data                   # max ȳ
            else:
                q[loff + r] = -1.0                             # max λ
            milp = dataclasses.replace(prob, P=sp.csc_matrix((prob.n, prob.n)), q=q, lb=lb, ub=ub)
            res = get_backend("scip").solve(milp, SolverSettings(mip_gap=1e-9))
            if res.termination is Termination.INFEASIBLE:
                continue                                       # the mode is impossible: any bound holds
            assert res.termination is Termination.OPTIMAL
            if mode == 0:
                assert -res.objective + np.tile(p.system.h, task.N)[r] <= b.y_hi_free[k, i] + 1e-7
            else:
                assert -res.objective <= b.lam_hi[k, i] + 1e-7


@pytest.mark.parametrize("name,delta", [("sliding_box", 0.1), ("dual_manipulators", 0.3)])
def test_hull_cuts_hold_on_the_mode_polytopes(name, delta):
    p, method, task = _task(name, delta)
    s = p.system
    m = cm.prepare(s, task)
    b = st.lp_bounds(s, task, m, st.reachability_bounds(s, task, m, cm.precheck(s, task, m)))
    lev = st.mode_levels(task, m)
    rng = np.random.default_rng(1)
    for B in st.contact_blocks(s):
        G, _ = st.block_input(s, B)
        for k in (0, task.N // 2, task.N - 1):
            modes = list(itertools.product((0, 1), repeat=B.size))
            lo = {key: lev[key][k, B] for key in ("lo_c", "hi_c", "lo_f")}
            P = st._mode_vertices(G, s.F[np.ix_(B, B)], s.h[B], lo, b.lam_hi[k, B], b.y_hi_free[k, B], modes)
            A, bb = st._hull_inequalities(P)
            assert A.shape[0] > 0
            # every vertex and random convex combinations of each mode's vertices satisfy the cuts
            assert np.all(P @ A.T <= bb + 1e-9)
            for z in modes:
                Pz = P[np.all(P[:, -B.size:] == np.asarray(z), axis=1)]
                if Pz.shape[0] == 0:
                    continue
                w = rng.dirichlet(np.ones(Pz.shape[0]), size=50)
                assert np.all((w @ Pz) @ A.T <= bb + 1e-9)


def test_hull_cuts_only_for_coupled_blocks():
    assert st.contact_blocks(sdlcs.get_preset("cartpole").system) == []
    blocks = [list(b) for b in st.contact_blocks(sdlcs.get_preset("dual_manipulators").system)]
    assert blocks == [[2, 3, 4]]


# ------------------------------------------------------------------ the cross-check


#: Seconds per solve of the slow grid.  Some option sets are far slower than the default on
#: some cases (the paper's formulation with mode fixing on the dual manipulators' twin ran
#: over 25 minutes).  A solve stopped by this limit is checked for what it did establish (its
#: bound below the reference and, with a point, the point's cost above it: an option that cut
#: the optimum off lifts the bound over it) and is then reported as an expected failure, never
#: as a pass; a solve that ends for any other reason without a proof fails.
SLOW_GRID_TIME_LIMIT = 900.0


def _stopped_by_time(r, time_limit):
    return "timelimit" in r.message.replace(" ", "") or r.solve_time >= 0.95 * time_limit


def _check(name, delta, opt_name, time_limit=None):
    if (name, delta) not in REFERENCE:
        pytest.skip("no reference optimum stored")
    c = _compiled(name, delta, opt_name)
    r = _solve(c, time_limit=time_limit)
    ref = REFERENCE[(name, delta)]
    if (time_limit is not None and _stopped_by_time(r, time_limit)
            and r.termination in (Termination.FEASIBLE, Termination.TIME_LIMIT_NO_INCUMBENT)):
        assert r.bound <= ref + 1e-6 * abs(ref), (opt_name, r.bound, ref)
        if r.termination is Termination.FEASIBLE:
            assert r.objective >= ref - 1e-6 * abs(ref), (opt_name, r.objective, ref)
            plan_from_result(c, r)
        pytest.xfail(f"not proved within {time_limit:.0f} s ({r.message}): bound {r.bound:.8g}, "
                     f"point {r.objective:.8g}, reference {ref:.8g}")
    assert r.termination is Termination.OPTIMAL, r.message
    plan_from_result(c, r)                       # every plan is re-verified against the model
    assert abs(r.objective - ref) <= 1e-6 * abs(ref), (opt_name, r.objective, ref)


FAST = [(n, d, o) for n, d in FAST_CASES for o in OPTION_SETS
        if n != "dual_manipulators" or o in FAST_DUAL_OPTIONS]
SLOW = [(n, d, o) for n, d in ALL_CASES for o in OPTION_SETS if (n, d, o) not in FAST]


@pytest.mark.parametrize("name,delta,opt_name", FAST, ids=[f"{n}-{d}-{o}" for n, d, o in FAST])
def test_option_keeps_the_optimum(name, delta, opt_name):
    _check(name, delta, opt_name)


@pytest.mark.slow
@pytest.mark.parametrize("name,delta,opt_name", SLOW, ids=[f"{n}-{'det' if d is None else d}-{o}" for n, d, o in SLOW])
def test_option_keeps_the_optimum_full_grid(name, delta, opt_name):
    _check(name, delta, opt_name, time_limit=SLOW_GRID_TIME_LIMIT)


def test_warm_start_from_a_smaller_delta_is_used_and_keeps_the_optimum():
    name = "cartpole"
    p, _, task = _task(name, 0.02)
    c0 = compile_(p.system, task)
    r0 = get_backend("scip").solve(c0.problem, SolverSettings())
    plan0 = plan_from_result(c0, r0)
    c1 = compile_(p.system, p.task.with_delta(0.5), start=plan0)
    assert c1.options["start"].startswith("plan")            # feasible at the larger Δ: a full start
    assert np.all(np.isfinite(c1.problem.start))
    r1 = get_backend("scip").solve(c1.problem, SolverSettings())
    assert r1.termination is Termination.OPTIMAL
    if (name, 0.5) in REFERENCE:
        assert abs(r1.objective - REFERENCE[(name, 0.5)]) <= 1e-6 * REFERENCE[(name, 0.5)]
    # a plan from a larger Δ is infeasible at a smaller one: only its modes are passed
    c2 = compile_(p.system, p.task.with_delta(0.02), start=plan_from_result(c1, r1))
    assert c2.options["start"] == "plan (modes only: infeasible here)"
    assert np.isnan(c2.problem.start).sum() > 0 and np.isfinite(c2.problem.start).sum() > 0


# ------------------------------------------------------------------ MIP starts: polish and cutoff


def _optimal_plan(name, delta):
    p, method, task = _task(name, delta)
    c = compile_(p.system, task, method)
    r = _solve(c)
    assert r.termination is Termination.OPTIMAL, r.message
    return plan_from_result(c, r)


@pytest.mark.parametrize("name,src,dst", [("cartpole", 0.02, 0.5), ("sliding_box", 0.002, 0.1),
                                          ("dual_manipulators", 0.5, None)],
                         ids=["cartpole-0.02-to-0.5", "box-0.002-to-0.1", "dual-0.5-to-det"])
def test_polished_start_and_cutoff_keep_the_optimum(name, src, dst):
    """A feasible start from another Δ is polished, its cost becomes an objective cutoff of the
    LP bounds, and the optimum is the reference one (real SCIP solves end to end)."""
    start = _optimal_plan(name, src)
    p, method, task = _task(name, dst)
    c = compile_(p.system, task, method, start=start)
    info = c.info["start"]
    assert info["polished_cost"] <= info["start_cost"]
    assert info["cutoff"] >= info["polished_cost"]
    assert c.options["start"].startswith("plan")
    assert np.all(np.isfinite(c.problem.start))                      # the polished point is a full start
    assert c.problem.objective(c.problem.start) <= info["cutoff"]
    res = c.problem.residuals(c.problem.start)
    assert max(res.values()) <= 1e-6 * max(1.0, np.abs(c.problem.start).max())
    # the cutoff can only tighten: never fewer fixed modes than without it
    plain = compile_(p.system, task, method, start=start, cutoff=False, polish=False)
    fixed = c.info["bounds"]["fixed_contact"] + c.info["bounds"]["fixed_free"]
    assert fixed >= plain.info["bounds"]["fixed_contact"] + plain.info["bounds"]["fixed_free"]
    r = _solve(c)
    assert r.termination is Termination.OPTIMAL, r.message
    plan_from_result(c, r)
    ref = REFERENCE[(name, dst)]
    assert abs(r.objective - ref) <= 1e-6 * abs(ref), (r.objective, ref)


def test_polish_reaches_a_local_optimum_of_mode_moves():
    from sdlcs.solvers.modesearch import FixedModeQP, mode_neighbors, polish_modes

    start = _optimal_plan("dual_manipulators", 0.5)
    p, method, task = _task("dual_manipulators", None)
    c = compile_(p.system, task, method, formulation="paper")
    qp = FixedModeQP(c.problem)
    v, cost, n_qp = polish_modes(c.problem, start.z, qp=qp)
    assert v is not None and n_qp > 1
    v0, _ = qp.solve(task.x0, start.z)
    assert cost < c.problem.objective(v0)                             # the Δ = 0.5 modes are not optimal here
    z = v[c.problem.layout["z"].slice].reshape(task.N, p.system.nc)
    for zz in mode_neighbors(z, ends=True):                           # no single move improves
        vv, _ = qp.solve(task.x0, zz)
        if vv is not None:
            assert c.problem.objective(vv) >= cost - 1e-9 * cost


def test_cutoff_rows_relax_the_cost_level_set():
    """Every point of cost <= U, with t_j = ½ P_jj v_j², satisfies the appended rows; a point
    of larger cost violates the sum row."""
    p, method, task = _task("dual_manipulators", 0.3)
    c = compile_(p.system, task, method, formulation="paper")
    d = c.problem.P.diagonal()
    n = c.problem.n
    rng = np.random.default_rng(3)
    ref = rng.normal(size=n)
    U = 50.0
    A = sp.csr_matrix((1, n))
    cut = st.Cutoff(diag=d, value=U, ref=ref)
    A2, lhs, rhs, lb, ub = st.cutoff_rows(A, np.zeros(1), np.zeros(1), np.full(n, -np.inf), np.full(n, np.inf), cut)
    cols = np.nonzero(d > 0)[0]
    for scale in (0.2, 0.9, 1.5):
        v = np.zeros(n)
        w = rng.normal(size=len(cols))
        v[cols] = w * np.sqrt(scale * 2 * U / np.sum(d[cols] * w * w))   # cost = scale·U
        t = 0.5 * d[cols] * v[cols] ** 2
        act = A2 @ np.concatenate([v, t])
        ok = np.all(act[1:-1] <= rhs[1:-1] + 1e-9)                     # the tangents always hold
        assert ok
        assert (act[-1] <= rhs[-1] + 1e-9) == (scale <= 1.0)
        inside = np.all((v >= lb[:n] - 1e-12) & (v <= ub[:n] + 1e-12))
        assert inside or scale > 1.0


def test_infeasible_start_gets_no_cutoff():
    start = _optimal_plan("cartpole", 0.5)
    p, method, task = _task("cartpole", 0.02)                         # smaller Δ: the plan violates a margin
    c = compile_(p.system, task, method, start=start)
    assert c.info["start"].get("start") == "infeasible"
    assert "cutoff" not in c.info["start"]
    # its modes agree with the modes the bounds fix, so they are kept as a partial start
    assert c.options["start"] == "plan (modes only: infeasible here)"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cartpole", "sliding_box", "dual_manipulators"])
def test_warm_started_sweep_keeps_every_optimum(name):
    """The whole table as `sdlcs reproduce` solves it (smallest Δ first, each plan the start of
    the next, polished and used as a cutoff), then the deterministic twin: every optimum is
    the reference one."""
    p = sdlcs.get_preset(name)
    prev = None
    for d in (*sorted(p.table_deltas), None):
        _, method, task = _task(name, d)
        c = compile_(p.system, task, method, start=prev)
        r = _solve(c)
        assert r.termination is Termination.OPTIMAL, (d, r.message)
        prev = plan_from_result(c, r)
        ref = REFERENCE[(name, d)]
        assert abs(r.objective - ref) <= 1e-6 * abs(ref), (d, r.objective, ref)


def test_polish_moves_a_far_switch_at_about_one_qp_per_step():
    """A synthetic fixed-mode "QP" (isolates the search order): contact 1 switches off at step
    s and pays |s - 25|; contact 0 alternates, and any flip of it costs more.  The search must
    walk contact 1's switch from step 3 to 25.  Scanned in plain order, each of the 22 moves
    first re-solves contact 0's 30 flips; scanned near the last move first, about one QP per
    move, and both end at the same modes."""
    from types import SimpleNamespace

    from sdlcs.solvers.modesearch import mode_neighbors, polish_modes

    N = 30
    alt = np.arange(N) % 2

    def cost(z):
        if not np.array_equal(z[:, 0], alt):
            return 100.0 + np.abs(z[:, 0] - alt).sum()
        col = z[:, 1]
        s = int(col.sum())
        if not np.array_equal(col, (np.arange(N) < s).astype(float)):
            return None                                   # a second switch: infeasible here
        return float(abs(s - 25))

    class FakeQP:
        _x0idx = np.array([0])

        def solve(self, x0, z):
            c = cost(np.round(np.asarray(z, float)).reshape(N, 2))
            return (None if c is None else np.array([c])), 0.0

    prob = SimpleNamespace(lb=np.zeros(1), objective=lambda v: float(v[0]))
    z0 = np.stack([alt, (np.arange(N) < 3).astype(float)], axis=1)
    results = {}
    for near in (False, True):
        v, c, n_qp = polish_modes(prob, z0, qp=FakeQP(), near_first=near)
        results[near] = (c, n_qp)
        assert c == 0.0
    moves = 22
    assert results[False][1] >= moves * N                       # the plain order re-scans contact 0
    # a first scan, then one QP a step, then one last scan
    assert results[True][1] <= 1 + 2 * len(mode_neighbors(z0, ends=True)) + moves
