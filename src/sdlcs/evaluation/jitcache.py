"""Where numba caches the compiled kernels, and the one notice of a first-run compile.

The kernels of :mod:`sdlcs.evaluation.kernels` are compiled once per machine (some 10-30 s
on 2 cores) and then loaded from numba's cache in a fraction of a second.  This
module, which :mod:`~sdlcs.evaluation.kernels` imports before it defines any kernel,
makes sure that

- there is a cache folder that takes files.  numba caches next to the source
  (``__pycache__``), else in the user's cache folder (``~/.cache/numba``); where neither
  can be written (a read-only installation run by a user without a writable home) numba
  would refuse to import the kernels at all, so :func:`ensure_cache_location` then points
  ``NUMBA_CACHE_DIR`` at a folder of the system's temporary directory
  (``sdlcs-numba-cache-UID``).  A ``NUMBA_CACHE_DIR`` that the user set is kept as it is;
- a compile is announced once per process, as a WARNING of the logger
  ``sdlcs.evaluation.kernels`` (on stderr in the ``sdlcs`` command, and by Python's
  last-resort handler in a program that configures no logging): "compiling sdlcs's numba
  kernels for this machine (... first): first run only ...", so that a first run does not
  sit silent.

A cold compile also uses a second core: :func:`compile_split` compiles the kernels that a
big kernel calls in two processes at once (this one and a forked child that writes them to
the cache), before the big kernel itself is compiled and picks them up; see
:func:`sdlcs.evaluation.kernels.prepare_rollout`.

Kept apart from the kernels on purpose: numba decides that a cached kernel is stale from
the content of the file the kernel is defined in, so editing this module does not make
anyone compile again.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["ensure_cache_location", "cache_location", "announce_compiles", "compiles_seen", "is_cached",
           "cache_entries", "compile_split"]

log = logging.getLogger("sdlcs.evaluation.kernels")

_state = {"announced": False, "compiles": 0, "listener": None}


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _user_cache_dir() -> Path:
    from numba.misc.appdirs import AppDirs

    return Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)


def ensure_cache_location(source: str | Path) -> str:
    """Make sure numba can cache the kernels defined in ``source``; return where it will.

    Parameters
    ----------
    source : path
        The module file that defines the kernels.

    Returns
    -------
    str
        The folder numba caches in: ``NUMBA_CACHE_DIR`` (the user's, or the temporary
        fallback), the ``__pycache__`` beside ``source``, or the user's cache folder.
    """
    import numba

    if numba.config.CACHE_DIR:
        return str(numba.config.CACHE_DIR)
    in_tree = Path(source).resolve().parent / "__pycache__"
    if _writable(in_tree):
        return str(in_tree)
    user = _user_cache_dir()
    if _writable(user):
        return str(user)
    fallback = Path(tempfile.gettempdir()) / f"sdlcs-numba-cache-{os.getuid() if hasattr(os, 'getuid') else 0}"
    if not _writable(fallback):
        log.warning("no folder takes numba's cache (%s, %s, %s are read-only): the kernels are compiled again in "
                    "every process; set NUMBA_CACHE_DIR to a writable folder", in_tree, user, fallback)
        return ""
    numba.config.CACHE_DIR = str(fallback)
    log.info("the package folder and %s are read-only: numba caches the kernels in %s", user, fallback)
    return str(fallback)


def cache_location() -> str:
    """Where numba caches the kernels of this process (after :func:`ensure_cache_location`)."""
    return _state.get("location", "")


def compiles_seen() -> int:
    """How many kernel compiles this process has run (a cache load is not a compile)."""
    return int(_state["compiles"])


def announce_compiles(module: str, location: str) -> None:
    """Log one WARNING when numba first compiles a kernel of ``module`` in this process.

    numba's ``numba:compile`` event fires for a real compile only, never for a load from
    the cache, so a warm run says nothing.
    """
    _state["location"] = location
    if _state["listener"] is not None:
        return
    from numba.core import event

    class _Listener(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            disp = ev.data.get("dispatcher")
            if getattr(getattr(disp, "py_func", None), "__module__", None) != module:
                return
            _state["compiles"] += 1
            if not _state["announced"]:
                _state["announced"] = True
                name = getattr(disp.py_func, "__name__", "a kernel")
                log.warning("compiling sdlcs's numba kernels for this machine (%s first): first run only, some "
                            "10-30 s on 2 cores; later runs load them from numba's cache (%s)", name,
                            location or "none: see NUMBA_CACHE_DIR")

        def on_end(self, ev: event.Event) -> None:
            pass

    _state["listener"] = _Listener()
    event.register("numba:compile", _state["listener"])


def is_cached(dispatcher: Any, argtypes: tuple) -> bool:
    """Whether ``dispatcher`` has a compiled or cached overload for ``argtypes`` (numba types).

    Reads numba's cache index only (nothing is loaded).  Where numba's cache cannot be
    asked (another numba version, no cache), the answer is True: nothing is compiled ahead.
    """
    if tuple(argtypes) in dispatcher.overloads:
        return True
    try:
        cache = dispatcher._cache  # numba's caching API has no public query
        key = cache._index_key(tuple(argtypes), dispatcher.targetctx.codegen())
        name = cache._cache_file._load_index().get(key)
        # numba writes the index before the data (each file atomically): both must be there
        return name is not None and os.path.exists(cache._cache_file._data_path(name))
    except Exception:  # noqa: BLE001 - only a speed-up: never in the way of the run
        return True


def cache_entries(dispatcher: Any) -> int:
    """How many specialisations of ``dispatcher`` numba's cache holds (0 where it cannot be asked)."""
    try:
        return len(dispatcher._cache._cache_file._load_index())  # no public query, as in is_cached
    except Exception:  # noqa: BLE001
        return 0


def _can_fork() -> bool:
    # Linux only (a forked child that does not exec is unsafe with macOS' system libraries), and
    # never beside another thread: a fork copies none of them, nor what they hold
    if not sys.platform.startswith("linux") or threading.active_count() > 1:
        return False
    try:
        from sdlcs.evaluation.parallel import available_cores

        return available_cores() >= 2
    except Exception:  # noqa: BLE001
        return False


Kernels = Sequence[tuple[Any, tuple]]


def compile_split(groups: Sequence[tuple[float, Kernels] | tuple[float, Kernels, Kernels]]) -> int:
    """Compile groups of kernels that are not cached yet on two cores, before their caller.

    ``groups`` are ``(cost, [(dispatcher, argtypes), ...])``: the kernels a big kernel calls,
    in groups that are compiled in order in one process (a kernel and the kernels it calls),
    with a measured estimate of their seconds.  The groups are split so that both halves
    take about as long: a forked child compiles one half and writes it to numba's cache,
    this process compiles the other, then waits for the child.  When the big kernel is
    compiled next, numba loads the child's half from the cache.  Nothing changes in what is
    computed: each kernel is compiled from the same source for the same types.  Without a
    second core, Linux's ``fork``, a cache, or where another thread runs (a fork would copy
    none of them), nothing is done here and the big kernel compiles them itself, one after
    another.

    A group may name a third item, kernels it calls that another group compiles (two
    kernels that share a callee): it then goes to this process, after its other groups,
    and waits until the child has cached those (or has ended), so that the shared callee is
    compiled once and loaded here.

    Returns
    -------
    int
        How many kernels were compiled ahead (0 on a warm cache).
    """
    todo = []
    for grp in groups:
        left = [(d, tuple(t)) for d, t in grp[1] if not is_cached(d, t)]
        if left:
            todo.append((grp[0], left, [(d, tuple(t)) for d, t in (grp[2] if len(grp) > 2 else ())]))
    if len(todo) < 2 or not cache_location() or not _can_fork():
        return 0
    todo.sort(key=lambda x: -x[0])
    halves: list[list[tuple[Any, tuple]]] = [[], []]  # [the child's, this process's]
    load = [0.0, 0.0]
    late = [(c, g, n) for c, g, n in todo if n]
    for c, g, _ in (x for x in todo if not x[2]):  # longest first, to the half with less so far
        side = 0 if load[0] <= load[1] + sum(x[0] for x in late) else 1
        halves[side].extend(g)
        load[side] += c
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child; coverage does not follow a fork
        code = 1
        try:
            _state["announced"] = True  # the parent says it, once
            for d, t in halves[0]:
                d.compile(t)
            code = 0
        except BaseException:  # noqa: BLE001 - the parent compiles whatever is missing
            pass
        finally:
            os._exit(code)
    status = None
    try:
        for d, t in halves[1]:
            d.compile(t)
        for _, g, needs in late:
            while status is None and not all(is_cached(d, t) for d, t in needs):
                done, st = os.waitpid(pid, os.WNOHANG)
                status = st if done else None
                if status is None:
                    time.sleep(0.02)
            for d, t in g:
                d.compile(t)
    except BaseException:  # Ctrl-C or an error here: the child's half is only a cache warm-up, stop it now
        if status is None:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        raise
    finally:
        if status is None:
            _, status = os.waitpid(pid, 0)
    if status:
        log.debug("the compile helper exited with status %s: its kernels are compiled here", status)
    return sum(len(g) for _, g, _ in todo)
