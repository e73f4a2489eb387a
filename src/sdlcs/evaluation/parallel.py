"""One parallel layer for the two kinds of work: chunks of Monte Carlo rollouts and sweep points.

:func:`run_units` runs ``fn(unit)`` for every unit and returns the results in unit order,
so a caller that combines them in that order gets the same numbers for any number of
workers and on either engine:

- ``jobs=1``: in this process;
- ``jobs>1``: local worker processes (:class:`concurrent.futures.ProcessPoolExecutor`).  A
  worker that dies takes the pool with it (``BrokenProcessPool``); the units without a
  result are then resubmitted to a fresh pool, up to ``retries`` times.  Each unit's result
  is stored once, by its index, so nothing is counted twice or lost;
- ``scheduler=ADDRESS`` (or a ``dask.distributed.Client``): a Dask cluster.  We use
  dask.distributed's own futures rather than joblib's Dask backend: they keep a result per
  unit (gathered by index), the scheduler reruns a task whose worker died (``retries``
  covers failures inside a task as well), and nothing else is needed on the cluster than
  this package.  Dask is the optional ``dask`` extra.

Every unit carries its own seed (the callers spawn one per unit from a ``SeedSequence``),
so where a unit runs never changes what it computes.

``jobs`` never makes a run slower (``benchmarks/scaling.py`` measures it):

- ``jobs`` processes compute: ``jobs - 1`` workers and this process, which takes units
  itself between collecting results instead of waiting.  A worker is handed its next unit
  when its last one ends (a callback on the pool's thread), not only when this process is
  between two units of its own;
- each local worker runs one thread: BLAS (OpenBLAS, MKL, BLIS through ``threadpoolctl``)
  and OpenMP are limited to one thread in it, and the ``*_NUM_THREADS`` variables are set
  for whatever it loads later.  Several BLAS threads per worker on a machine whose cores
  are already taken busy-wait against each other;
- the first unit runs in this process before the pool starts, so that the workers, forked
  after it, inherit what it loaded or compiled (the numba kernels: otherwise every worker
  loads them from the cache, or compiles them all on a first run, at the same time);
  when one unit is left, or the time it took says that the rest is shorter than starting
  the workers (:data:`POOL_START_SECONDS`), the rest runs here as well;
- no more workers than the cores this process may use (``os.sched_getaffinity``);
- Ctrl-C ends the workers at once (they ignore SIGINT themselves, so that a terminal's
  interrupt, sent to the whole process group, reaches only this process and no worker
  prints a traceback).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Sequence

from sdlcs.errors import SdlcsError, SolverNotAvailableError

__all__ = ["run_units", "ParallelError", "available_cores", "worker_init", "POOL_START_SECONDS", "THREAD_VARIABLES"]

log = logging.getLogger(__name__)

#: Roughly what starting the local workers costs (fork, the first task's pickling): the
#: rest of a run that the first unit says is shorter than this runs in this process.
POOL_START_SECONDS = 0.25

#: Environment variables that make the thread pools of BLAS and OpenMP one thread.
#: Not ``NUMBA_NUM_THREADS``: the kernels start no threads, and numba re-reads its
#: configuration when a ``NUMBA_*`` variable changes, which made every forked worker
#: compile the kernels again (minutes; ``benchmarks/scaling.py`` caught it).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def worker_init() -> None:
    """Set up a local worker process: one thread for BLAS/OpenMP, SIGINT ignored.

    The parent handles Ctrl-C (it ends the workers); a worker that took SIGINT itself would
    print a traceback and break the pool.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for var in THREAD_VARIABLES:
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a core dependency
        return
    threadpool_limits(limits=1)


class ParallelError(SdlcsError, RuntimeError):
    """Workers kept dying, or the cluster could not be reached."""

    exit_code = 1


def run_units(fn: Callable[[Any], Any], units: Sequence[Any], *, jobs: int = 1, scheduler: Any = None,
              retries: int = 3, on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
    """Run ``fn`` on every unit; return the results in unit order.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function of one unit.
    units : sequence
        Picklable inputs.
    jobs : int
        Local worker processes (ignored with ``scheduler``).
    scheduler : str or dask.distributed.Client, optional
        Address of a Dask scheduler (``tcp://host:8786``) or a client.
    retries : int
        How often lost units are resubmitted (local) or a task is retried (Dask).
    on_result : callable(index, result), optional
        Called once per unit as results arrive (in completion order).
    """
    if scheduler is not None:
        return _run_dask(fn, units, scheduler, retries, on_result)
    jobs = min(int(jobs), available_cores())
    results: dict[int, Any] = {}

    def run_here(i: int) -> None:
        results[i] = fn(units[i])
        if on_result:
            on_result(i, results[i])

    if jobs > 1 and len(units) > 1:  # warm this process first: the workers fork from it (module docstring)
        t0 = time.perf_counter()
        run_here(0)
        rest = len(units) - 1
        # one unit left gains nothing from a worker (this process would wait for it), nor does a rest
        # that is shorter than starting the pool
        if rest >= 2 and (time.perf_counter() - t0) * rest / jobs >= POOL_START_SECONDS:
            return _run_local(fn, units, jobs, retries, on_result, results)
    for i in range(len(units)):
        if i not in results:
            run_here(i)
    return [results[i] for i in range(len(units))]


def _stop(ex: ProcessPoolExecutor) -> None:
    """End a pool at once (Ctrl-C): cancel what has not started and terminate the workers."""
    procs = list(getattr(ex, "_processes", {}).values())  # the pool offers no public handle on them
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except (OSError, AttributeError):
            pass
    for p in procs:
        try:
            p.join(timeout=5)
        except (OSError, AttributeError, AssertionError):
            pass


class _Feeder:
    """One pool's submissions: keeps ``jobs - 1`` workers fed from the front of ``pending``.

    :meth:`top_up` is called by this process between its units and, through :meth:`fed`, by
    the pool's own thread as each unit ends (a future that is already done runs its callback
    at once, inside ``submit``: hence the re-entrant lock).  Each pool has its own feeder, so
    a late callback of a pool that broke acts on that pool only, whose feeding is off.
    """

    def __init__(self, ex: ProcessPoolExecutor, fn: Callable[[Any], Any], units: Sequence[Any],
                 pending: deque, jobs: int) -> None:
        self.ex, self.fn, self.units, self.pending, self.jobs = ex, fn, units, pending, jobs
        self.inflight: dict[Any, int] = {}
        self.lock = threading.RLock()
        self.feeding = True  # off once the pool is broken, interrupted or failed: submit nothing more

    def top_up(self, here: bool) -> None:
        """Submit from the front up to the cap: one unit in hand per worker, and one queued
        while enough are left for this process too.  ``here``: called by this process, which
        sees a broken pool's error (the pool's thread only stops feeding)."""
        with self.lock:
            cap = (self.jobs - 1) * (2 if len(self.pending) >= 2 * self.jobs else 1)
            while self.feeding and self.pending and sum(not f.done() for f in self.inflight) < cap:
                i = self.pending.popleft()
                try:
                    f = self.ex.submit(self.fn, self.units[i])
                except (BrokenProcessPool, RuntimeError):  # broken or shut down: the unit stays to be run
                    self.pending.appendleft(i)
                    self.feeding = False
                    if here:
                        raise
                    return
                except BaseException:  # Ctrl-C inside submit (it forks the workers): the unit stays
                    self.pending.appendleft(i)
                    raise
                self.inflight[f] = i
                f.add_done_callback(self.fed)

    def fed(self, f: Any) -> None:  # on the pool's thread, as a worker's unit ends
        if f.cancelled() or f.exception() is not None:  # an error: this process raises it, feed no more
            self.stop()
            return
        self.top_up(here=False)

    def stop(self) -> None:
        with self.lock:
            self.feeding = False


def _run_local(fn: Callable[[Any], Any], units: Sequence[Any], jobs: int, retries: int,
               on_result: Callable[[int, Any], None] | None, results: dict[int, Any] | None = None) -> list[Any]:
    """``jobs - 1`` worker processes and this process share the units.

    Workers take units from the front (each with one in hand, and one queued while many are
    left), this process takes them from the back between harvests, so ``jobs`` processes
    compute and none waits idle.  A worker is fed when its unit ends, by a callback on the
    pool's own thread (:class:`_Feeder`; the kernels release the GIL), not only when this
    process is between two of its units: fed from here alone, a worker idled up to a quarter
    of a second each time it finished while this process computed.  A worker that dies loses
    only the units it held without a result, which are run again.
    """
    results = {} if results is None else results
    pending = deque(i for i in range(len(units)) if i not in results)
    broken = 0

    def record(i: int, r: Any) -> None:
        if i not in results:
            results[i] = r
            if on_result:
                on_result(i, r)

    while pending:
        ex = ProcessPoolExecutor(max_workers=jobs - 1, initializer=worker_init)
        feed = _Feeder(ex, fn, units, pending, jobs)
        try:
            while True:
                feed.top_up(here=True)
                with feed.lock:
                    done = [f for f in feed.inflight if f.done()]
                for f in done:
                    r = f.result()  # raises BrokenProcessPool while f is still counted as in flight
                    with feed.lock:
                        i = feed.inflight.pop(f)
                    record(i, r)
                with feed.lock:
                    i = pending.pop() if pending else None
                    waiting = list(feed.inflight)
                if i is not None:
                    record(i, fn(units[i]))
                elif waiting:
                    wait(waiting, return_when=FIRST_COMPLETED)
                else:
                    break
            ex.shutdown(wait=True)
        except KeyboardInterrupt:
            feed.stop()
            _stop(ex)
            raise
        except BrokenProcessPool:
            feed.stop()
            with feed.lock:
                held = list(feed.inflight.items())
            for f, i in held:  # a unit that ended before the break keeps its result
                if f.done() and not f.cancelled() and f.exception() is None:
                    record(i, f.result())
            ex.shutdown(wait=False, cancel_futures=True)
            pending.extendleft(reversed([i for _, i in held if i not in results]))
            broken += 1
            lost = len(units) - len(results)
            log.warning("a worker process died; %d unit(s) without a result are resubmitted (attempt %d of %d)",
                        lost, broken, retries)
            if broken > retries:
                raise ParallelError(f"worker processes died {broken} times; {lost} unit(s) could not be run. "
                                    "Check memory (each worker holds one chunk) or lower --jobs") from None
        except BaseException:  # an error inside a unit: let the running units end, start no others
            feed.stop()
            ex.shutdown(wait=True, cancel_futures=True)
            raise
    return [results[i] for i in range(len(units))]


def _run_dask(fn: Callable[[Any], Any], units: Sequence[Any], scheduler: Any, retries: int,
              on_result: Callable[[int, Any], None] | None) -> list[Any]:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_as_completed
    except ImportError:
        raise SolverNotAvailableError("--scheduler needs Dask: pip install 'sdlcs[dask]'") from None
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler, timeout="20s") if own else scheduler
    except (OSError, TimeoutError) as exc:
        raise ParallelError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
    try:
        futs = client.map(fn, list(units), pure=False, retries=retries)
        index = {f.key: i for i, f in enumerate(futs)}
        results: dict[int, Any] = {}
        for fut, r in dask_as_completed(futs, with_results=True):
            i = index[fut.key]
            results[i] = r
            if on_result:
                on_result(i, r)
        return [results[i] for i in range(len(units))]
    finally:
        if own:
            client.close()
