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
"""

from __future__ import annotations

import logging
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Sequence

from sdlcs.errors import SdlcsError, SolverNotAvailableError

__all__ = ["run_units", "ParallelError"]

log = logging.getLogger(__name__)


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
    if int(jobs) <= 1 or len(units) <= 1:
        out = []
        for i, u in enumerate(units):
            r = fn(u)
            out.append(r)
            if on_result:
                on_result(i, r)
        return out
    return _run_local(fn, units, int(jobs), retries, on_result)


def _run_local(fn: Callable[[Any], Any], units: Sequence[Any], jobs: int, retries: int,
               on_result: Callable[[int, Any], None] | None) -> list[Any]:
    results: dict[int, Any] = {}
    broken = 0
    while len(results) < len(units):
        pending = [i for i in range(len(units)) if i not in results]
        try:
            with ProcessPoolExecutor(max_workers=min(jobs, len(pending))) as ex:
                futs = {ex.submit(fn, units[i]): i for i in pending}
                for f in as_completed(futs):
                    i = futs[f]
                    r = f.result()
                    if i not in results:
                        results[i] = r
                        if on_result:
                            on_result(i, r)
        except BrokenProcessPool:
            broken += 1
            lost = len(units) - len(results)
            log.warning("a worker process died; %d unit(s) without a result are resubmitted (attempt %d of %d)",
                        lost, broken, retries)
            if broken > retries:
                raise ParallelError(f"worker processes died {broken} times; {lost} unit(s) could not be run. "
                                    "Check memory (each worker holds one chunk) or lower --jobs") from None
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
