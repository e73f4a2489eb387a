"""The parallel layer: same numbers on any number of workers and on Dask; lost work is rerun."""

import os
import time
from pathlib import Path

import numpy as np
import pytest

import sdlcs
from sdlcs.evaluation.montecarlo import BLOCK, evaluate
from sdlcs.evaluation.parallel import ParallelError, run_units


def _die_once(arg):
    """Kill the worker process the first time a unit runs; succeed on the rerun."""
    i, marker_dir = arg
    if i == 0:  # run_units runs the first unit in the parent: long enough that the rest goes to workers
        time.sleep(0.5)
    marker = Path(marker_dir) / f"unit-{i}"
    if i == 1 and not marker.exists():
        marker.write_text("died")
        os._exit(17)
    (Path(marker_dir) / f"done-{i}-{os.getpid()}").write_text("x")
    return i * i


def _always_die(parent_pid):
    """Kill every worker process that runs it (run_units also runs units in the parent, where it returns)."""
    if os.getpid() != parent_pid:
        os._exit(3)
    time.sleep(0.5)  # long enough that run_units gives the other units to workers
    return 0


def test_local_worker_death_reruns_the_lost_unit(tmp_path):
    seen = []
    res = run_units(_die_once, [(i, str(tmp_path)) for i in range(6)], jobs=2, on_result=lambda i, r: seen.append(i))
    assert res == [i * i for i in range(6)]
    assert sorted(seen) == list(range(6))  # every unit reported exactly once
    assert (tmp_path / "unit-1").exists()  # the worker really died once


def test_local_gives_up_after_retries(tmp_path):
    with pytest.raises(ParallelError, match="died"):
        run_units(_always_die, [os.getpid()] * 3, jobs=2, retries=1)


@pytest.fixture(scope="module")
def plan():
    p = sdlcs.get_preset("sliding_box")
    return sdlcs.solve(p.system, p.task, delta=0.1)


def test_evaluation_identical_for_1_and_2_workers(plan):
    n = 3 * BLOCK + 11
    a = evaluate(plan, n, seed=5, jobs=1, chunk_blocks=1)
    b = evaluate(plan, n, seed=5, jobs=2, chunk_blocks=1)
    assert a.violations == b.violations
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)


def test_dask_local_cluster_identical_and_survives_a_killed_worker(plan, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        n = 2 * BLOCK + 5
        a = evaluate(plan, n, seed=9, jobs=1, chunk_blocks=1)
        b = evaluate(plan, n, seed=9, scheduler=client, chunk_blocks=1)
        assert a.violations == b.violations
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.cov, b.cov)
        res = run_units(_die_once, [(i, str(tmp_path)) for i in range(4)], scheduler=client)
        assert res == [0, 1, 4, 9]
        assert (tmp_path / "unit-1").exists()


def test_sweep_resumes_and_is_independent_of_workers(tmp_path):
    from sdlcs.control.sweep import SweepPoint, read_table, sweep

    pts = [SweepPoint("cartpole", "miqpcc", d, (), 300, 0, "eps-consistent") for d in (0.5, 0.1)]
    first = sweep(pts[:1], tmp_path / "s.parquet")                       # "interrupted" after one point
    assert len(first) == 1
    calls = []
    rows = sweep(pts, tmp_path / "s.parquet", jobs=2, progress=calls.append)
    assert "1 already in" in calls[0] and "1 to run" in calls[0]
    assert [r["delta"] for r in rows] == [0.5, 0.1]
    assert rows[0]["violation"] == first[0]["violation"] and rows[0]["elapsed"] == first[0]["elapsed"]
    again = sweep(pts, tmp_path / "s.csv", jobs=1)                        # fresh table, other engine
    for a, b in zip(rows, again):
        for k in ("objective", "violation", "ci_low", "ci_high", "violations", "key", "system_hash", "task"):
            assert str(a[k]) == str(b[k]), k
    stored = read_table(tmp_path / "s.parquet")
    assert {"sdlcs", "solver_version", "system_hash", "task", "machine", "seed", "samples"} <= set(stored[0])


@pytest.mark.parametrize("preset", ["sliding_box", "cartpole", "dual_manipulators"])
@pytest.mark.parametrize("replay", ["exact", "eps-consistent"])
def test_a_worker_gets_the_kernel_types_of_this_process(preset, replay, solved):
    """A --jobs worker receives the model pickled; the rollout kernel must see the same numba types there.

    numba types a read-only array apart from a writeable one, and a pickled array is
    writeable: a model whose kernel arrays were read-only here made every worker load (or,
    on a first run, compile) a second specialisation of every kernel.
    """
    import pickle

    from numba import typeof

    from sdlcs.evaluation import montecarlo as mc

    from sdlcs.api import plan_from_result

    plan = plan_from_result(*solved(preset, sdlcs.get_preset(preset).table_deltas[0]))
    here = mc.RolloutModel.from_plan(plan, replay)
    there = pickle.loads(pickle.dumps(here))
    types_here = [typeof(a) for a in mc._rollout_args(here, here.draw(0, 0, 10), False, False)[0]]
    types_there = [typeof(a) for a in mc._rollout_args(there, there.draw(0, 0, 10), False, False)[0]]
    assert types_here == types_there


def _starve_probe(arg):
    """A unit of the feeder test: workers log each unit they end; this process waits for three.

    Run in this process (from the back of the queue), a unit blocks until the workers have
    ended three units, or 30 s pass (a guard against a hang; the result says which).  Fed
    only between this process's own units, the worker ends its two queued units and then
    idles, so the wait runs out: the unit returns "starved".
    """
    i, parent_pid, log_path = arg
    if os.getpid() != parent_pid:
        with open(log_path, "a") as f:
            f.write(f"{i}\n")
        return "worker"
    if i == 0:  # the first unit, before the pool: long enough that the rest goes to workers
        time.sleep(0.3)
        return "first"
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        if Path(log_path).exists() and len(Path(log_path).read_text().split()) >= 3:
            return "fed"
        time.sleep(0.01)
    return "starved"


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores for a worker")
def test_workers_are_fed_while_this_process_computes(tmp_path):
    log_path = str(tmp_path / "worker-units")
    res = run_units(_starve_probe, [(i, os.getpid(), log_path) for i in range(12)], jobs=2)
    here = [r for r in res if r in ("fed", "starved")]
    assert here, "this process took no unit of its own"
    assert "starved" not in here, res
    assert len(Path(log_path).read_text().split()) == res.count("worker")


def _nap(i):
    time.sleep(0.05)
    return i


def test_ctrl_c_inside_a_submit_is_not_swallowed(monkeypatch):
    """A Ctrl-C that lands while this process submits a unit (the first submit forks the
    workers, the widest window) ends the run; it must not turn into "run the rest here"."""
    import sdlcs.evaluation.parallel as par

    class Interrupted(par.ProcessPoolExecutor):
        calls = 0

        def submit(self, *a, **k):
            Interrupted.calls += 1
            if Interrupted.calls == 2:
                raise KeyboardInterrupt
            return super().submit(*a, **k)

    monkeypatch.setattr(par, "ProcessPoolExecutor", Interrupted)
    with pytest.raises(KeyboardInterrupt):
        par._run_local(_nap, list(range(40)), 2, 3, None)
    assert Interrupted.calls == 2
