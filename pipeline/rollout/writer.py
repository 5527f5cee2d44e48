"""A writer beside the simulation: a rollout's exports and pictures done on one thread, fed by a bounded queue.

A thread, not a process: the learned step runs in torch and the writers in numpy, zlib and Pillow, which
release the GIL for their heavy parts, and a thread takes the frames without pickling them. The queue's
bound keeps memory bounded when writing falls behind: the simulation then waits for it. Jobs run in the
order given; the first failure is raised in the simulation's thread at its next `submit` or at `close`,
and the jobs after it are dropped.
"""
from __future__ import annotations

import queue
import threading
from typing import Callable

DEPTH = 16  # frames waiting at most


class Writer:
    def __init__(self, depth: int = DEPTH):
        self._jobs: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._cancelled = False
        self._thread = threading.Thread(target=self._run, name="rollout-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            if self._error is None and not self._cancelled:
                try:
                    job()
                except BaseException as err:  # handed to the simulation's thread, which raises it
                    self._error = err

    def submit(self, fn: Callable, *args) -> None:
        self._raise()
        self._jobs.put(lambda: fn(*args))

    def close(self) -> None:
        """Waits for every job; raises the first failure."""
        self._jobs.put(None)
        self._thread.join()
        self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def __enter__(self) -> Writer:
        return self

    def __exit__(self, kind, err, tb) -> None:
        if kind is not None:  # the simulation failed (or was interrupted): what waits is not worth writing
            self._cancelled = True
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join()
