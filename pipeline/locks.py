"""Exclusive locks on what one lfcc process writes at a time: a store, a training run's folder, an output folder.

A lock is an flock on `<folder>/.lfcc.lock` (an output folder that is swapped in whole, a rollout's or an
export's, has `.<name>.lock` beside it), which records the holder's pid, command and start
time for the message a second process gets. The kernel drops an flock when its process dies,
so a killed run never leaves a stale lock. Locks are re-entrant within a process (`lfcc data`
holds the store while its shard step takes it again). A forked child (a DataLoader worker) closes
its copies of the lock descriptors: an flock lasts while any copy is open, so otherwise a killed
run's workers would hold its locks until they noticed and exited.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import time
from pathlib import Path
from typing import Iterator

from pipeline.errors import InUseError
from pipeline.paths import fresh_folder

LOCK_NAME = ".lfcc.lock"
_held: dict[Path, int] = {}  # lock file -> how many times this process holds it
_fds: dict[Path, int] = {}  # lock file -> this process's descriptor holding its flock


def _drop_inherited() -> None:
    """After a fork, in the child: the parent's locks are the parent's (its own descriptors keep them)."""
    for fd in _fds.values():
        os.close(fd)
    _fds.clear()
    _held.clear()


os.register_at_fork(after_in_child=_drop_inherited)


def _holder(path: Path) -> str:
    """'pid N (lfcc shard started at T)' as the holder wrote it, or what can be said without it."""
    try:
        h = json.loads(path.read_text())
        return f"pid {h['pid']} ({h['command']} started at {h['started']})"
    except (OSError, ValueError, KeyError):
        return "another process (it has not recorded itself yet)"


@contextlib.contextmanager
def exclusive(folder: Path, what: str, wait: bool = False, name: str = LOCK_NAME,
              guards: Path | None = None) -> Iterator[None]:
    """Hold folder's lock (the file `name` in it) while the block runs; InUseError naming what it guards (the
    folder, or `guards`) and the holder if another process has it. wait=True blocks until the holder is done
    instead (short critical sections).
    """
    folder = Path(folder).absolute()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    if path in _held:
        _held[path] += 1
        try:
            yield
        finally:
            _held[path] -= 1
        return
    fd = _fds[path] = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InUseError(f"{what} {guards or folder} is in use by {_holder(path)}; wait for it to finish, or "
                             f"stop it if it hangs (a killed process releases the lock)") from None
        me = {"pid": os.getpid(), "command": _command(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode(), 0)
        _held[path] = 1
        try:
            yield
        finally:
            _held.pop(path, None)
    finally:
        if _fds.get(path) == fd:  # else a fork into this process has closed it already
            del _fds[path]
            os.close(fd)  # releases the flock


def beside(folder: Path, what: str) -> contextlib.AbstractContextManager[None]:
    """The lock of an output folder that is replaced whole, so cannot hold it: `.<name>.lock` beside it."""
    folder = Path(folder).absolute()
    return exclusive(folder.parent, what, name=f".{folder.name}.lock", guards=folder)


@contextlib.contextmanager
def output_folder(folder: Path, root: Path, what: str) -> Iterator[Path]:
    """A run's output folder rebuilt whole: held (InUseError, exit 4, for a second run on it), written fresh and
    swapped in when the block ends (paths.fresh_folder, its deletions kept inside `root`); yields the folder to
    write into."""
    with beside(folder, what), fresh_folder(folder, root) as new:
        yield new


def _command() -> str:
    """'lfcc shard', 'lfcc data verify', ... from argv (Hydra sees lfcc-<stage>)."""
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] not in ("", "-c") else "python"
    return name.replace("-", " ") if name.startswith("lfcc-") else name
