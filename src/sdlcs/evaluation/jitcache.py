"""Where numba caches the compiled kernels, and the one notice of a first-run compile.

The kernels of :mod:`sdlcs.evaluation.kernels` are compiled once per machine (about a
minute on 2 cores) and then loaded from numba's cache in a fraction of a second.  This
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

Kept apart from the kernels on purpose: numba decides that a cached kernel is stale from
the content of the file the kernel is defined in, so editing this module does not make
anyone compile again.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

__all__ = ["ensure_cache_location", "cache_location", "announce_compiles", "compiles_seen"]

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
                            "20-60 s on 2 cores; later runs load them from numba's cache (%s)", name,
                            location or "none: see NUMBA_CACHE_DIR")

        def on_end(self, ev: event.Event) -> None:
            pass

    _state["listener"] = _Listener()
    event.register("numba:compile", _state["listener"])
