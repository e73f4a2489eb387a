"""Where outputs go: the one overwrite rule, the check before any work, atomic writes.

The rule every command follows (docs/errors.md, "Outputs and runs"):

- an existing file is replaced only with ``--force`` (``force=True``);
- an output that is one of the command's inputs is refused, even with ``--force``;
- whether every output can be written is checked before the work starts (a read-only or
  missing-permission folder, a folder where a file should go, a parent that is a file,
  ``/proc``), by creating and removing a probe file beside it;
- files are written to a temporary beside their target and renamed over it, so an
  interrupted write never leaves a half-written file under the target's name.  A temporary
  is named ``NAME.sdlcs-tmp-PID`` (recognisable: :data:`TMP_MARK`), and the temporaries of
  processes that are no longer running are removed the next time anything is written into
  the same folder.
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path
from typing import IO, Iterator, Sequence

from sdlcs.errors import OutputError

__all__ = ["TMP_MARK", "check_outputs", "check_writable", "same_file", "atomic_open", "atomic_write_text",
           "clean_temporaries", "temporary_name"]

#: Every temporary file sdlcs writes has this in its name, followed by the writer's process id.
TMP_MARK = ".sdlcs-tmp-"


def temporary_name(path: str | Path) -> Path:
    """The temporary that :func:`atomic_open` writes before renaming it to ``path``."""
    path = Path(path)
    return path.with_name(f"{path.name}{TMP_MARK}{os.getpid()}")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # a process of another user, or no way to tell: keep its file
        return True
    return True


def clean_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporaries (``*.sdlcs-tmp-PID``) in ``folder`` whose writer is no longer running.

    Returns the removed paths.  Files that do not end in ``TMP_MARK`` and a process id are
    never touched.
    """
    removed: list[Path] = []
    folder = Path(folder)
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for p in entries:
        name = p.name
        i = name.rfind(TMP_MARK)
        if i <= 0:
            continue
        pid = name[i + len(TMP_MARK):]
        if not pid.isdigit() or _pid_alive(int(pid)):
            continue
        try:
            if p.is_file() and not p.is_symlink():
                p.unlink()
                removed.append(p)
        except OSError:
            pass
    return removed


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name the same file (after symlinks; hard links included)."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_writable(folder: str | Path, what: str) -> None:
    """Prove that a file can be written in ``folder`` (or, where it does not exist yet,
    that it can be created), without leaving anything behind.

    A probe file is created and removed in ``folder``, or in its nearest existing
    ancestor: creating a missing folder needs the same right as creating a file there.
    Missing folders are created only when an output is written (:func:`atomic_open`).

    Raises
    ------
    OutputError
        With what is in the way: a file where a folder should be, no permission, a
        read-only file system, a folder that does not accept files (``/proc``).
    """
    folder = Path(folder)
    base = None
    for p in (folder, *folder.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                raise OutputError(f"{what}: {str(p)!r} is a file, not a folder; choose another path")
            base = p
            break
    base = base if base is not None else Path(".")
    probe = base / f".write-probe{TMP_MARK}{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, b"x")
        finally:
            os.close(fd)
    except OSError as exc:
        if exc.errno != errno.EEXIST:  # EEXIST: a probe of this process already there, so files can be made
            where = str(base) if base == folder else f"{str(base)} (to create {str(folder)})"
            raise OutputError(f"{what}: cannot write into {where!r}: {_reason(exc)}") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def check_outputs(outputs: Sequence[str | Path], *, force: bool = False, inputs: Sequence[str | Path] = (),
                  what: str = "--out") -> None:
    """Check, before any work, that every path of ``outputs`` may and can be written.

    Parameters
    ----------
    outputs : sequence of path
        The files a command will write (all of them: a plan is a ``.npz`` and a ``.json``).
    force : bool
        Allow replacing existing files (``--force``).
    inputs : sequence of path
        Files the command reads; none of them may be an output, even with ``force``.
    what : str
        The option that named the outputs, for the message.

    Raises
    ------
    OutputError
        The first problem found, naming the file and the fix.
    """
    for out in outputs:
        out = Path(out)
        for src in inputs:
            if same_file(out, src):
                raise OutputError(f"{what} {str(out)!r} is an input of this command ({str(src)!r}); writing there "
                                  "would destroy it: choose another output name")
    for out in outputs:
        out = Path(out)
        if out.is_dir():
            raise OutputError(f"{what} {str(out)!r} is a folder; give the name of a file")
        if out.exists() and not force:
            raise OutputError(f"{what} {str(out)!r} exists; pass --force to replace it, or choose another name")
        if out.is_symlink() and not out.exists():
            raise OutputError(f"{what} {str(out)!r} is a broken symbolic link; remove it or choose another name")
    firsts: dict[Path, Path] = {}
    for o in outputs:
        firsts.setdefault(Path(o).parent, Path(o))
    for folder, first in firsts.items():
        check_writable(folder, f"{what} {str(first)!r}")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", encoding: str | None = None,
                newline: str | None = None) -> Iterator[IO]:
    """Open a temporary beside ``path`` for writing; rename it over ``path`` when the block ends.

    On an error the temporary is removed and ``path`` is left as it was.  Stale temporaries
    of the folder are cleaned first (:func:`clean_temporaries`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_temporaries(path.parent)
    tmp = temporary_name(path)
    try:
        with open(tmp, mode, encoding=encoding, newline=newline) as f:
            yield f
            f.flush()
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_open`; returns ``path``."""
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)
    return Path(path)
