"""The fused rollout kernel (:mod:`sdlcs.evaluation.kernels`) against the general path, number for number.

The general path (``rollout_block(..., engine="reference")``) steps with
:func:`sdlcs.evaluation.step.lcs_step` (one :func:`sdlcs.evaluation.lcp.solve_lcp_batch` per
step); the kernel must give the same trajectories, forces and diagnostics on the same
random numbers, on the three presets (both replays, parameters per trajectory or per
step), on random small systems (non-P matrices, sampled C, F, h, contact noise V), on
samples that need the LP fallback and on diverging ones.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import sdlcs
from sdlcs import SDLCS, ChanceConstraint, Task
from sdlcs.evaluation.kernels import LANES, basis_tables, factor_all, factor_lanes, fill_structure, standard_normals
from sdlcs.evaluation.montecarlo import BLOCK, REPLAYS, RolloutModel, _block_stats, evaluate, rollout_block

PRESETS = {"cartpole": 0.1, "sliding_box": 0.01, "dual_manipulators": 0.3}
PER_SAMPLE = ("x", "lam", "unsolved", "choices", "ambiguous", "lam_min", "w_min", "comp_max")


@pytest.fixture(scope="module")
def preset_plans():
    out = {}
    for name, delta in PRESETS.items():
        p = sdlcs.get_preset(name)
        out[name] = sdlcs.solve(p.system, p.task, delta=delta)
    return out


def assert_same(ref: dict, got: dict) -> None:
    """Bit-identical per-sample results (``==``, so only the sign of a zero may differ)."""
    for key in PER_SAMPLE:
        a, b = np.asarray(ref[key]), np.asarray(got[key])
        assert a.shape == b.shape, key
        np.testing.assert_array_equal(a, b, err_msg=key)


@pytest.mark.parametrize("name", list(PRESETS))
@pytest.mark.parametrize("replay", REPLAYS)
@pytest.mark.parametrize("per_step", [False, True])
def test_fused_equals_reference_on_presets(preset_plans, name, replay, per_step):
    m = RolloutModel.from_plan(preset_plans[name], replay, per_step)
    S = LANES + 37  # two lane groups, the second partial
    rnd = m.draw(11, 3, S)
    ref = rollout_block(m, rnd, engine="reference")
    got = rollout_block(m, rnd)
    assert not got["fallback"].any()
    assert_same(ref, got)
    assert np.isfinite(got["x"]).all() and not got["unsolved"].any()
    if name == "sliding_box" and replay == "exact":
        assert got["choices"].sum() > 0  # several vertex solutions: the choice rule is exercised


@pytest.mark.parametrize("name", list(PRESETS))
def test_block_statistics_match_reference(preset_plans, name):
    m = RolloutModel.from_plan(preset_plans[name], "exact")
    a = _block_stats(m, 5, 1, 700, True, engine="reference")
    b = _block_stats(m, 5, 1, 700, True)
    for key in ("n", "violations", "unsolved", "choices", "choice_samples", "ambiguous", "ambiguous_samples",
                "lam_min", "w_min", "comp_max"):
        assert a[key] == b[key], key
    for key in ("per_ineq", "first_counts", "step_counts", "x", "first_k", "first_l"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # partial sums: the same numbers added in another (fixed) order
    np.testing.assert_allclose(b["sum_x"], a["sum_x"], rtol=1e-12, atol=1e-12)
    # the products of the deviations from the plan's x̄, likewise
    np.testing.assert_allclose(b["sum_d"], a["sum_d"], rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(b["sum_dd"], a["sum_dd"], rtol=1e-12, atol=1e-30)
    np.testing.assert_array_equal(b["sum_dd"], np.swapaxes(b["sum_dd"], 1, 2))


def test_evaluate_is_chunking_invariant_with_the_kernel(preset_plans):
    plan = preset_plans["sliding_box"]
    n = BLOCK + LANES + 5
    a = evaluate(plan, n, seed=2, chunk_blocks=1)
    b = evaluate(plan, n, seed=2, chunk_blocks=3)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert a.summary() | {"elapsed": 0, "samples_per_second": 0} == b.summary() | {"elapsed": 0,
                                                                                   "samples_per_second": 0}


# ----------------------------------------------------------------------------- synthetic models

def fake_plan(system: SDLCS, N: int, u: np.ndarray, x0: np.ndarray, lam: np.ndarray | None = None,
              y: np.ndarray | None = None) -> SimpleNamespace:
    """What RolloutModel.from_plan reads of a Plan."""
    nx, nc = system.nx, system.nc
    cons = [ChanceConstraint(np.eye(nx)[i], lo=-1.0, hi=1.0, steps=range(N + 1), share=0.01, name=f"x{i}")
            for i in range(nx)]
    task = Task(N=N, x0=x0, Q=np.zeros((nx, nx)), R=np.eye(system.nu), delta=0.1, eps=0.01, M=10.0,
                lambda_u=1.0, constraints=cons, psi_model="state")
    lam = np.zeros((N, nc)) if lam is None else lam
    y = np.zeros((N, nc)) if y is None else y
    return SimpleNamespace(system=system, N=N, u=u, z=(lam > 0).astype(float), y=y, lam=lam, task=task)


def random_system(rng: np.random.Generator, nx: int, nc: int, nu: int = 1) -> SDLCS:
    A = np.eye(nx) + 0.1 * rng.normal(size=(nx, nx))
    B = 0.1 * rng.normal(size=(nx, nu))
    C = 0.1 * rng.normal(size=(nx, nc)) * (rng.random((nx, nc)) < 0.6)
    D = rng.normal(size=(nc, nx)) * (rng.random((nc, nx)) < 0.6)
    E = rng.normal(size=(nc, nu))
    kind = rng.integers(3)
    if kind == 0:  # P-matrix
        L = rng.normal(size=(nc, nc))
        F = L @ L.T + 0.5 * np.eye(nc)
    elif kind == 1:  # not P, with zeros
        F = rng.integers(-1, 2, size=(nc, nc)).astype(float)
    else:
        F = rng.normal(size=(nc, nc))
    h = rng.normal(size=nc) * 0.5
    std_F = np.where(rng.random((nc, nc)) < 0.3, 1e-3, 0.0)
    std_C = np.where(C != 0, 1e-3, 0.0) if rng.random() < 0.5 else None
    V = np.diag(rng.random(nc) * 1e-3) if rng.random() < 0.5 else None
    return SDLCS(A=A, B=B, C=C, g=0.01 * rng.normal(size=nx), D=D, E=E, F=F, h=h, W=1e-4 * np.eye(nx), V=V,
                 std_F=std_F, std_C=std_C, std_h=np.full(nc, 1e-3), name="random")


def test_fused_equals_reference_on_random_systems():
    rng = np.random.default_rng(7)
    kinds = set()
    for trial in range(24):
        nx, nc = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        s = random_system(rng, nx, nc)
        N = 6
        plan = fake_plan(s, N, 0.3 * rng.normal(size=(N, 1)), 0.2 * rng.normal(size=nx),
                         lam=np.abs(rng.normal(size=(N, nc))) * (rng.random((N, nc)) < 0.5),
                         y=0.01 * rng.random((N, nc)))
        for replay in REPLAYS:
            m = RolloutModel.from_plan(plan, replay, per_step_params=bool(trial % 2))
            rnd = m.draw(trial, 0, 150)
            ref = rollout_block(m, rnd, engine="reference")
            got = rollout_block(m, rnd)
            assert_same(ref, got)
            kinds.add((bool(ref["unsolved"].any()), bool(got["fallback"].any()), bool(ref["choices"].any())))
    assert (True, False, False) in kinds or (True, False, True) in kinds  # some unsolved LCPs
    assert any(k[2] for k in kinds)  # several solutions somewhere


def lp_system() -> SDLCS:
    """Contacts whose LCP enumeration ends undecided on a degenerate block when x < 1e-4.

    q = [x - 1e-4, x - 1, 1 - x]: q_1 = -q_2 exactly makes the block {1, 2} singular and
    consistent; with q_0 < 0 no basis gives a solution and lcp.py decides by LP (no
    solution), with q_0 > 0 enumeration finds one.
    """
    F = np.array([[0.0, -1.0, -1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    return SDLCS(A=[[1.0]], B=[[0.0]], C=[[0.1, 0.0, 0.0]], g=[0.0], D=[[1.0], [1.0], [-1.0]],
                 E=[[0.0], [0.0], [0.0]], F=F, h=[-1e-4, -1.0, 1.0], W=[[0.25]], name="lp")


def test_undecided_samples_fall_back_to_the_general_path():
    plan = fake_plan(lp_system(), 4, np.zeros((4, 1)), np.array([1.0]))
    m = RolloutModel.from_plan(plan)
    rnd = m.draw(0, 0, 300)
    ref = rollout_block(m, rnd, engine="reference")
    got = rollout_block(m, rnd)
    assert got["fallback"].any() and not got["fallback"].all()  # a mix, spliced back in
    assert_same(ref, got)
    a = _block_stats(m, 0, 0, 300, True, engine="reference")
    b = _block_stats(m, 0, 0, 300, True)
    assert a["violations"] == b["violations"] and a["unsolved"] == b["unsolved"] > 0
    np.testing.assert_array_equal(a["per_ineq"], b["per_ineq"])
    np.testing.assert_array_equal(a["first_k"], b["first_k"])
    np.testing.assert_allclose(b["sum_x"], a["sum_x"], rtol=1e-12)


def test_diverging_samples_are_unsolved_not_an_error(preset_plans):
    plan = preset_plans["cartpole"]
    bad = plan.system.replace(A=plan.system.A * 1e20)
    m = RolloutModel.from_plan(plan, system=bad)
    rnd = m.draw(0, 0, 50)
    ref = rollout_block(m, rnd, engine="reference")  # used to raise ModelError (non-finite q)
    got = rollout_block(m, rnd)
    assert_same(ref, got)
    assert got["unsolved"].all() and np.isnan(got["x"][:, -1]).all()
    with np.errstate(invalid="ignore"):  # the moments of diverged states are NaN
        ev = evaluate(plan, 200, seed=0, system=bad)
    assert ev.lcp_unsolved == 200 and ev.violations == 200


def test_factorization_port_is_bit_identical():
    rng = np.random.default_rng(3)
    for trial in range(3000):
        n = int(rng.integers(1, 6))
        kind = trial % 4
        F = rng.normal(size=(n, n))
        if kind == 1:
            F = rng.integers(-2, 3, size=(n, n)).astype(float)  # zeros, ties, singular blocks
        elif kind == 2:
            F[rng.random((n, n)) < 0.5] = 0.0
        elif kind == 3:
            F = np.outer(rng.normal(size=n), rng.normal(size=n))
        kk, members, off = basis_tables(n)
        nb = 1 << n
        ref = [np.full(off[nb], 7.0), np.zeros(nb, bool), np.zeros(nb, np.int64), np.zeros(nb)]
        got = [np.full(off[nb], 7.0), np.zeros(nb, bool), np.zeros(nb, np.int64), np.zeros(nb)]
        p_ref = fill_structure(F, kk, members, off, 1e-12, *ref, np.empty((n, n)), np.empty((n, n)),
                                np.empty(n, np.int64))
        p_got = factor_all(F, kk, members, off, 1e-12, *got, np.zeros(nb, bool))
        assert p_ref == p_got
        for a, b in zip(ref, got):
            if a.dtype == float:
                a, b = a.view(np.int64), b.view(np.int64)
            np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- random numbers

@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_compiled_normals_are_numpys_sfc64_stream(seed):
    ss = np.random.SeedSequence(seed, spawn_key=(4,))
    n = 1_500_000  # enough for the wedge and the tail of the ziggurat
    fast = standard_normals(ss, n, fast=True)
    ref = np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(4,)))).standard_normal(n)
    np.testing.assert_array_equal(fast, ref)
    assert np.abs(fast).max() > 3.66  # beyond the ziggurat's base strip: the tail was drawn
    np.testing.assert_array_equal(standard_normals(ss, 1000, fast=False), fast[:1000])


def test_draw_order_params_then_w_then_v(preset_plans):
    m = RolloutModel.from_plan(preset_plans["dual_manipulators"], per_step_params=True)
    rnd = m.draw(9, 2, 33)
    z = np.random.Generator(np.random.SFC64(np.random.SeedSequence(9, spawn_key=(2,)))).standard_normal(
        rnd["xi"].size + rnd["w"].size + rnd["v"].size)
    np.testing.assert_array_equal(np.concatenate([rnd["xi"].ravel(), rnd["w"].ravel(), rnd["v"].ravel()]), z)
    assert rnd["xi"].shape == (33, m.N, m.n_draws) and rnd["w"].shape == (m.N, 33, m.Lw.shape[1])
    assert not np.array_equal(m.draw(9, 3, 33)["w"], rnd["w"])


def test_engine_is_validated(preset_plans):
    m = RolloutModel.from_plan(preset_plans["cartpole"])
    with pytest.raises(sdlcs.errors.TaskError, match="engine"):
        rollout_block(m, m.draw(0, 0, 2), engine="gpu")


def test_many_contacts_take_the_general_path():
    """Above lcp.AUTO_ENUM_N contacts the LCPs are solved by Lemke, so the kernel is not used."""
    nc = 9
    s = SDLCS(A=[[1.0]], B=[[0.0]], C=np.full((1, nc), 0.01), g=[0.0], D=np.ones((nc, 1)), E=np.zeros((nc, 1)),
              F=np.eye(nc), h=np.linspace(-0.1, 0.1, nc), W=[[1e-4]], name="many")
    m = RolloutModel.from_plan(fake_plan(s, 3, np.zeros((3, 1)), np.array([0.0])))
    rnd = m.draw(0, 0, 20)
    got = rollout_block(m, rnd)
    assert "fallback" not in got
    assert_same(rollout_block(m, rnd, engine="reference"), got)
    with pytest.raises(sdlcs.errors.TaskError, match="nc <= 8"):
        rollout_block(m, rnd, engine="fused")


def test_lane_factorization_equals_one_lane_at_a_time():
    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(1, 6))
        V = 16
        kind = trial % 4
        base = rng.normal(size=(n, n))
        if kind == 0:  # one structure, small perturbations: the shared pivot path
            Fl = base + 1e-6 * rng.normal(size=(V, n, n))
        elif kind == 1:  # unrelated matrices: lanes disagree on pivots
            Fl = rng.normal(size=(V, n, n))
        elif kind == 2:  # ties, zeros and singular blocks, some lanes equal
            Fl = rng.integers(-1, 2, size=(V, n, n)).astype(float)
        else:  # singular structure, perturbed in one entry
            Fl = np.repeat(np.outer(rng.normal(size=n), rng.normal(size=n))[None], V, axis=0)
            Fl[:, 0, 0] += np.where(rng.random(V) < 0.5, 0.0, rng.normal(size=V))
        kk, members, off = basis_tables(n)
        nb = 1 << n
        FS = np.ascontiguousarray(Fl.reshape(V, n * n).T)
        invS, condS = np.full((off[nb], V), 7.0), np.zeros((nb, V))
        regS, nnullS, posS = np.zeros((nb, V), bool), np.zeros((nb, V), np.int64), np.zeros((nb, V), bool)
        ispS, fmaxS = np.zeros(V, bool), np.zeros(V)
        factor_lanes(FS, V, kk, members, off, 1e-12, np.arange(1, nb), invS, condS, regS, nnullS, posS, ispS,
                      fmaxS, np.empty((n * n, V)), np.empty((n * n, V)), np.empty((8, V)),
                      np.empty((2, V), np.int64), np.empty(n, np.int64), np.empty((n, n)), np.empty(off[nb]),
                      np.empty(nb, bool), np.empty(nb, np.int64), np.empty(nb), np.empty(nb, bool),
                      np.empty((n, n)), np.empty((n, n)), np.empty(n, np.int64), np.empty(1, np.int64))
        for v in range(V):
            inv, cond = np.full(off[nb], 7.0), np.zeros(nb)
            reg, nnull, pos = np.zeros(nb, bool), np.zeros(nb, np.int64), np.zeros(nb, bool)
            isp = factor_all(Fl[v], kk, members, off, 1e-12, inv, reg, nnull, cond, pos)
            assert isp == ispS[v] and fmaxS[v] == np.abs(Fl[v]).max()
            np.testing.assert_array_equal(reg[1:], regS[1:, v])
            np.testing.assert_array_equal(nnull[1:], nnullS[1:, v])
            np.testing.assert_array_equal(pos[1:], posS[1:, v])
            np.testing.assert_array_equal(cond[1:].view(np.int64), condS[1:, v].view(np.int64))
            for b in range(1, nb):  # the entries a block defines: its inverse, or its null vectors
                used = slice(off[b], off[b] + kk[b] * (nnull[b] or kk[b]))
                np.testing.assert_array_equal(inv[used].view(np.int64), invS[used, v].view(np.int64))


_COMPILE_PROBE = """
import json, sys
from numba.core import event
names = []
class Seen(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        if f.__module__.startswith("sdlcs."):  # our kernels, not numba's own overloads
            names.append(f.__module__ + "." + f.__name__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Seen())
import sdlcs
from numba.core.registry import CPUDispatcher
from sdlcs.evaluation import jitcache, kernels
ahead = []
split = jitcache.compile_split
def counted(groups):
    ahead.append(split(groups))
    return ahead[-1]
jitcache.compile_split = counted
p = sdlcs.get_preset(sys.argv[1])
plan = sdlcs.solve(p.system, p.task, delta=p.table_deltas[0])
sdlcs.evaluate(plan, 300, seed=0)
entries = {n: jitcache.cache_entries(d) for n, d in vars(kernels).items()
           if isinstance(d, CPUDispatcher)}
print(json.dumps({"names": names, "ahead": ahead, "entries": {n: c for n, c in entries.items() if c}}))
"""


@pytest.mark.parametrize("preset, sampled_f", [("sliding_box", False), ("cartpole", True)])
def test_a_cold_first_evaluation_compiles_each_kernel_once_on_two_cores(tmp_path, preset, sampled_f):
    """With an empty numba cache an evaluation compiles every kernel it needs once, in one specialisation.

    - The kernels the rollout calls are compiled ahead on two processes (``prepare_rollout``):
      the types :func:`~sdlcs.evaluation.kernels.rollout_callees` gives them must be the
      types of the calls, or the rollout's own compile would add a second specialisation
      (a second entry in a kernel's cache index, or a second compile in this process).
    - A switch that is off is pruned: the box (F not sampled) never compiles ``factor_lanes``.
    - The block factorization ``_factor_blocks`` is a function of its own (a compile event
      of its own), not numba-IR inlined and re-typed inside every caller.
    """
    import json
    import os
    import subprocess
    import sys

    from sdlcs.evaluation.parallel import available_cores

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-c", _COMPILE_PROBE, preset], capture_output=True, text=True, env=env,
                       timeout=1200)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    names, entries = out["names"], out["entries"]
    assert len(names) == len(set(names)), f"compiled more than once: {sorted(names)}"
    assert all(c == 1 for c in entries.values()), f"a kernel cached in two specialisations: {entries}"
    for k in ("rollout_kernel", "_vec_basis", "_step_lanes", "_block_results", "factor_all",
              "_factor", "_factor_blocks", "_fmax", "finish_sums"):
        assert k in entries, (k, entries)
    assert ("factor_lanes" in entries) == sampled_f, entries
    kern = "sdlcs.evaluation.kernels."
    assert kern + "rollout_kernel" in names, names
    if available_cores() >= 2:  # the second process compiled its half: loaded here, never compiled here
        assert out["ahead"] and out["ahead"][0] >= 4, out["ahead"]
        assert set(entries) - {n.removeprefix(kern) for n in names}, (entries, names)


_SPLIT_PROBE = """
import json, os, sys, time
from pathlib import Path
from sdlcs.evaluation import jitcache

out = Path(sys.argv[1])
case = sys.argv[2]


class Fake:  # stands in for a numba dispatcher: compile() runs an action
    def __init__(self, action):
        self.action = action

    def compile(self, argtypes):
        self.action()


def mark(name):
    def run():
        (out / f"{name}-{os.getpid()}").write_text("")
    return run


def helper_half():
    time.sleep(1.0)
    (out / "helper-finished").write_text("done")


def interrupted():
    raise KeyboardInterrupt


if not jitcache._can_fork():
    print(json.dumps({"skip": True}))
    sys.exit(0)
jitcache.is_cached = lambda d, t: False
jitcache._state["location"] = str(out)
if case == "halves":
    n = jitcache.compile_split([(3.0, [(Fake(mark("a")), ())]), (2.0, [(Fake(mark("b")), ())]),
                                (1.5, [(Fake(mark("c")), ())])])
    print(json.dumps({"n": n, "made": sorted(p.name for p in out.iterdir()), "pid": os.getpid()}))
else:
    try:
        jitcache.compile_split([(5.0, [(Fake(helper_half), ())]), (1.0, [(Fake(interrupted), ())])])
        raised = False
    except KeyboardInterrupt:
        raised = True
    time.sleep(1.5)  # longer than the helper's pause: had it lived, its marker would be there
    print(json.dumps({"raised": raised, "helper_finished": (out / "helper-finished").exists()}))
"""


def _split_probe(tmp_path, case):
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _SPLIT_PROBE, str(tmp_path), case], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if out.get("skip"):
        pytest.skip("no second core or not Linux: compile_split forks nothing")
    return out


def test_compile_split_stops_its_helper_when_this_process_is_interrupted(tmp_path):
    """Ctrl-C while this process compiles its half: the forked helper is killed, not waited for.

    Run in a fresh process (compile_split forks only where no other thread runs).  The
    helper's half writes a marker after a pause; the marker must never appear, and the
    interrupt must reach the caller.  (No timing is asserted: only that the helper did not
    finish its half.)
    """
    out = _split_probe(tmp_path, "interrupt")
    assert out == {"raised": True, "helper_finished": False}


def test_compile_split_compiles_both_halves(tmp_path):
    """Each group is compiled exactly once: the longest in the forked helper, the other two here."""
    out = _split_probe(tmp_path, "halves")
    assert out["n"] == 3
    made = {name.split("-")[0]: int(name.split("-")[1]) for name in out["made"]}
    assert sorted(made) == ["a", "b", "c"]  # each once
    assert made["b"] == made["c"] == out["pid"] != made["a"]
