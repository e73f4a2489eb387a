"""Where a file named inside a system file may be: the containment rule of every path a file names.

A system file names other files: matrix files (``D = "D.npy"``, ``{ file = "m.npz" }``) and
other system files (``[system] file = "base.toml"``).  Each such path is resolved relative
to the folder of the file that names it, **after symlinks**, and must lie inside that
folder (or inside a folder the user allowed explicitly).  So ``"../secret.txt"``,
``"/etc/passwd"``, and a symlink in the folder that points out of it are all refused before
anything is opened, and a chain of ``file =`` includes can only go deeper, never out.

A wider root is allowed only on request: ``--allow-path DIR`` on the command line, the
keyword ``allow_paths=[...]`` of :func:`~sdlcs.io.files.load` and its siblings, or the
environment variable :data:`ALLOW_PATH_ENV` (``os.pathsep``-separated folders; the command
line sets it for the worker processes it starts, and it serves Dask workers too).

:func:`contained_path` is the one function that applies the rule; any table of the format
that names a file calls it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator, Sequence

from sdlcs.io.files.messages import FileFormatError

__all__ = ["ALLOW_PATH_ENV", "PathOutsideError", "allowed_roots", "allowing", "contained_path"]

#: Environment variable with extra allowed folders (``os.pathsep``-separated), read at every load.
ALLOW_PATH_ENV = "SDLCS_ALLOW_PATH"


class PathOutsideError(FileFormatError):
    """A file named in a system file resolves (after symlinks) outside the folders it may be in."""


def _as_roots(dirs: Iterable[str | os.PathLike[str]] | str | os.PathLike[str] | None) -> list[Path]:
    if dirs is None:
        return []
    if isinstance(dirs, (str, os.PathLike)):
        dirs = [dirs]
    return [Path(d).expanduser().resolve() for d in dirs if str(d)]


def allowed_roots(extra: Iterable[str | os.PathLike[str]] | str | os.PathLike[str] | None = None) -> tuple[Path, ...]:
    """The folders allowed besides the folder of each file: ``extra`` and those of :data:`ALLOW_PATH_ENV`.

    Every folder is returned resolved (symlinks followed), without duplicates, in order.
    """
    env = os.environ.get(ALLOW_PATH_ENV, "")
    out: list[Path] = []
    for p in [*_as_roots(extra), *_as_roots([s for s in env.split(os.pathsep) if s.strip()])]:
        if p not in out:
            out.append(p)
    return tuple(out)


@contextmanager
def allowing(dirs: Sequence[str | os.PathLike[str]]) -> Iterator[tuple[Path, ...]]:
    """Allow the folders ``dirs`` for every load inside the block, in this process and in the workers it starts.

    The folders are added to :data:`ALLOW_PATH_ENV` (so worker processes started inside the
    block inherit them) and the variable is restored afterwards.  Used by the command line
    for ``--allow-path``.
    """
    roots = _as_roots(dirs)
    old = os.environ.get(ALLOW_PATH_ENV)
    if roots:
        parts = [str(r) for r in roots] + ([old] if old else [])
        os.environ[ALLOW_PATH_ENV] = os.pathsep.join(parts)
    try:
        yield tuple(roots)
    finally:
        if roots:
            if old is None:
                os.environ.pop(ALLOW_PATH_ENV, None)
            else:
                os.environ[ALLOW_PATH_ENV] = old


def contained_path(name: str, folder: str | os.PathLike[str], *, what: str, where: str = "",
                   allow: Iterable[str | os.PathLike[str]] | None = None, path: str | None = None,
                   field: str | None = None) -> Path:
    """The path ``name`` (relative to ``folder``) resolved after symlinks, if inside ``folder`` or an allowed root.

    Parameters
    ----------
    name : str
        The path as the file writes it; relative paths are relative to ``folder``.
    folder : path
        The folder of the file that names ``name``.
    what : str
        What the file is, for the message (``"matrix file"``, ``"system file"``).
    where : str
        Prefix of the message, e.g. ``"robot.toml: system.D: "``.
    allow : iterable of paths, optional
        Extra allowed folders (``--allow-path``, ``allow_paths=``); those of
        :data:`ALLOW_PATH_ENV` are added.
    path, field : str, optional
        The ``path`` and ``field`` attributes of the error.

    Returns
    -------
    Path
        The resolved path (it need not exist; the caller says so if it does not).

    Raises
    ------
    PathOutsideError
        If the resolved path is outside every allowed folder.  The message names the path as
        written and the folder, never anything read from the file.
    """
    base = Path(folder)
    p = Path(str(name)).expanduser()
    joined = p if p.is_absolute() else base / p
    try:
        resolved = joined.resolve()
        root = base.resolve()
    except (OSError, RuntimeError):  # a symlink loop
        raise PathOutsideError(f"{where}the {what} {str(name)!r} cannot be resolved (a symlink loop?)",
                               path=path, field=field) from None
    roots = (root, *allowed_roots(allow))
    if any(resolved == r or resolved.is_relative_to(r) for r in roots):
        return resolved
    how = "is a symlink that points" if _through_symlink(joined, base) else "is"
    raise PathOutsideError(
        f"{where}the {what} {str(name)!r} {how} outside the folder of the file ({root}); files that a system file "
        "names must be inside its folder: move or copy the file there, or allow its folder with --allow-path DIR "
        "(in Python: allow_paths=[DIR])", path=path, field=field)


def _through_symlink(p: Path, folder: Path) -> bool:
    """Whether ``p`` lies inside ``folder`` as written (``..`` taken literally), so that only a symlink takes it out."""
    return Path(os.path.abspath(p)).is_relative_to(Path(os.path.abspath(folder)))
