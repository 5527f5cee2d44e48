"""One process per folder (pipeline/locks.py)."""
import subprocess
import sys
import time

from conftest import HOLD


def test_a_forked_child_does_not_keep_its_parents_lock(tmp_path):
    """A DataLoader worker forked by `lfcc train`: were its copy of the lock open, a killed run's lock would
    stay taken until its workers exited. The parent keeps its lock meanwhile."""
    import multiprocessing

    from pipeline import locks

    fork = multiprocessing.get_context("fork")
    started = fork.Event()
    with locks.exclusive(tmp_path, "test"):
        child = fork.Process(target=_sleep_after_start, args=(started,), daemon=True)
        child.start()
        assert started.wait(60)
        other = subprocess.run([sys.executable, "-c", HOLD, str(tmp_path), ".lfcc.lock"], capture_output=True,
                               text=True)
        assert other.returncode != 0 and "in use by" in other.stderr
    try:
        with locks.exclusive(tmp_path, "test"):  # InUseError if the child still held it
            pass
    finally:
        child.kill()
        child.join()


def _sleep_after_start(started) -> None:
    started.set()  # the fork handlers have run by now
    time.sleep(60)
