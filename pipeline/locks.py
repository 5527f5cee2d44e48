"""Exclusive locks on what one lfcc process writes at a time: a store, a training run's folder.

A lock is an flock on `<folder>/.lfcc.lock`, which records the holder's pid, command and start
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
def exclusive(folder: Path, what: str, wait: bool = False, name: str = LOCK_NAME) -> Iterator[None]:
    """Hold folder's lock (the file `name` in it) while the block runs; InUseError naming the holder if
    another process has it. wait=True blocks until the holder is done instead (short critical sections).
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
            raise InUseError(f"{what} {folder} is in use by {_holder(path)}; wait for it to finish, or stop it "
                             f"if it hangs (a killed process releases the lock)") from None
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


def _command() -> str:
    """'lfcc shard', 'lfcc data verify', ... from argv (Hydra sees lfcc-<stage>)."""
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] not in ("", "-c") else "python"
    return name.replace("-", " ") if name.startswith("lfcc-") else name
