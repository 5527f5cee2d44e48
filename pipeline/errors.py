"""The errors a user can cause or meet: one small hierarchy, mapped to exit codes in cli.py alone.

Library code raises these with the message a user needs (what is wrong, how to fix it);
`pipeline/cli.py` prints `lfcc <stage>: <message>` and exits with `exit_code`. Anything
else is a bug: cli.py says so, and prints the traceback only with LFCC_DEBUG=1.
"""
from __future__ import annotations

import errno
import shutil
from pathlib import Path


class LfccError(Exception):
    """Base of every error meant for the user; exit status 1 unless a subclass says otherwise."""

    exit_code = 1


class UserInputError(LfccError, ValueError):
    """Bad input: a config value, a file, a scene, a checkpoint, a store (exit 2)."""

    exit_code = 2


class ConfigError(UserInputError):
    """A config value out of its allowed range; the message names the key."""


class SpecError(UserInputError):
    """A scene spec (or a shape it names) that must not reach the solver; the message says what is wrong."""


class InUseError(LfccError):
    """Another lfcc process holds what this one needs (a store, a training run): exit 4."""

    exit_code = 4


class StageFailed(LfccError):
    """The stage ran, but some of its work failed (named in the message): exit 1."""


class NonFiniteState(StageFailed):
    """A simulation produced a non-finite position or velocity; names the frame and the particles."""

    def __init__(self, message: str, frame: int, particles: list[int]):
        super().__init__(message)
        self.frame, self.particles = frame, particles


class DiskFull(LfccError):
    """A write found no room (a full disk or quota): the user's to fix, so exit 1 naming where lfcc was writing
    and the free space there."""

    ERRNOS = (errno.ENOSPC, errno.EDQUOT)

    def __init__(self, where: Path | str):
        where = Path(where).absolute()
        existing = next(p for p in (where, *where.parents) if p.exists())
        free = shutil.disk_usage(existing).free
        super().__init__(f"no space left on the device writing {where} ({free / 2 ** 30:.2f} GiB free there): free "
                         f"some space, or set paths.root (LFCC_ROOT) to a larger disk, and rerun (finished work is "
                         f"kept)")

    @classmethod
    def behind(cls, err: BaseException, root: Path | str) -> DiskFull | None:
        """The full disk err is, or was raised from or while handling (its file, else the output root), or None."""
        while err is not None:
            if isinstance(err, OSError) and err.errno in cls.ERRNOS:
                return cls(err.filename or root)
            err = err.__cause__ or err.__context__
        return None
