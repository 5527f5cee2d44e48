"""Ground-truth jobs: one scene under one solver setting (and an optional task, worker.py) in its own
folder, run by one worker process; its identity, its result, and reuse of a finished run. Shared by
`lfcc groundtruth`, the accuracy-cost and scaling sweeps, the effect benchmark and the stability suite.
"""
from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from tqdm import tqdm

from pipeline.groundtruth.splishsplash import solver_threads_env
from pipeline.paths import atomic_write_text
from pipeline.scenes.spec import SceneSpec


def job_key(spec: SceneSpec, solver: dict, task: dict | None = None) -> str:
    """A run's identity: its spec, its solver settings and, when it has one, its task (worker.py)."""
    text = spec.to_json() + json.dumps(solver, sort_keys=True) + (json.dumps(task, sort_keys=True) if task else "")
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read_result(job: Path) -> dict | None:
    """A scene's result.json (written last by the worker or by run_worker), or None."""
    try:
        return json.loads((job / "result.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


def finished(job: Path, key: str) -> dict | None:
    result = read_result(job)
    return result if result and result.get("status") == "ok" and result.get("job_key") == key else None


def run_worker(job: Path, spec: SceneSpec, solver: dict, key: str, timeout: float, bar: tqdm,
               task: dict | None = None) -> dict:
    """Run one scene's worker (with an optional task: worker.py); returns its result (status ok or failed,
    with the log's tail)."""
    (job / "result.json").unlink(missing_ok=True)
    spec.save(job / "spec.json")
    atomic_write_text(job / "solver.json", json.dumps(solver, indent=1))
    if task:
        atomic_write_text(job / "task.json", json.dumps(task, indent=1))
    else:
        (job / "task.json").unlink(missing_ok=True)
    log_path = job / "solver.log"
    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.groundtruth.worker", str(job)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=solver_threads_env(solver["threads"]))
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    error = ""
    with open(log_path, "w") as log:
        for line in proc.stdout:
            if line.startswith("LFCC_PROGRESS"):
                done, total = map(int, line.split()[1:3])
                bar.total = total
                bar.n = done
                bar.refresh()
                continue
            if line.startswith("LFCC_ERROR"):
                error = line[len("LFCC_ERROR "):].strip()
            log.write(line)
    code = proc.wait()
    timer.cancel()
    elapsed = time.monotonic() - start
    result = read_result(job) if code == 0 else None
    if result is not None:
        result["job_key"] = key
        atomic_write_text(job / "result.json", json.dumps(result, indent=1))
        return result
    if not error:
        error = f"timed out after {timeout:.0f} s" if elapsed >= timeout else exit_reason(code)
    tail = log_path.read_text().splitlines()[-15:]
    result = {"status": "failed", "scene_id": spec.scene_id, "error": error, "log": str(log_path), "log_tail": tail,
              "job_key": key}
    atomic_write_text(job / "result.json", json.dumps(result, indent=1))
    return result


CRASH_SIGNALS = {signal.SIGSEGV, signal.SIGABRT, signal.SIGBUS, signal.SIGFPE, signal.SIGILL}


def exit_reason(code: int) -> str:
    """Why a worker ended with `code`: a solver crash (SIGSEGV, ...) or a kill from outside (SIGKILL, SIGTERM)."""
    if code >= 0:
        return f"solver process exited with {code}"
    sig = signal.Signals(-code)
    why = "a solver crash" if sig in CRASH_SIGNALS else "killed from outside: out of memory, or by a user"
    return f"solver process ended by {sig.name} ({why})"


def simulate(job: Path, spec: SceneSpec, solver: dict, task: dict | None = None) -> dict:
    """One scene under one solver setting (and task), reusing a finished run with the same identity."""
    key = job_key(spec, solver, task)
    done = finished(job, key)
    if done:
        return done
    job.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=spec.num_frames, desc=f"{job.parent.name}/{job.name}", unit="frame", leave=False)
    try:
        return run_worker(job, spec, solver, key, solver["timeout_s"], bar, task)
    finally:
        bar.close()
