"""`lfcc groundtruth`: run every scene's DFSPH simulation in its own worker process.

A finished scene (result.json matching its spec) is skipped on rerun; a crash, a
timeout or a non-finite value marks that scene failed with its log and the others
go on. Exit status 1 when any scene failed.
"""
from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from omegaconf import OmegaConf
from tqdm import tqdm

from pipeline import tracking
from pipeline.errors import StageFailed
from pipeline.groundtruth.splishsplash import solver_threads_env
from pipeline.paths import Paths, atomic_write_text, safe_name
from pipeline.scenes.spec import SceneSpec
from pipeline.scenes.stage import load_index

STATS = ("particles", "solver_s", "wall_s_per_sim_s", "max_mean_compression", "fraction_outside")


def job_dir(cfg, scene_id: str) -> Path:
    return Paths.from_config(cfg.paths).groundtruth / cfg.dataset.name / safe_name("scene id", scene_id)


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
    if code == 0 and (job / "result.json").exists():
        result = json.loads((job / "result.json").read_text())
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


def selected_specs(cfg) -> list[SceneSpec]:
    specs = load_index(cfg)
    return [s for k, s in enumerate(specs) if k % cfg.dataset.parts == cfg.dataset.part]


def run_groundtruth(cfg, tr) -> dict[str, dict]:
    solver = OmegaConf.to_container(cfg.solver, resolve=True)
    specs = selected_specs(cfg)
    results, todo = {}, []
    for spec in specs:
        job = job_dir(cfg, spec.scene_id)
        key = job_key(spec, solver)
        done = finished(job, key)
        if done:
            results[spec.scene_id] = done
        else:
            job.mkdir(parents=True, exist_ok=True)
            todo.append((spec, job, key))
    overall = tqdm(total=len(specs), initial=len(results), desc="scenes", unit="scene", position=0)
    slots = list(range(1, cfg.dataset.workers + 1))
    lock = threading.Lock()

    def one(item):
        spec, job, key = item
        with lock:
            slot = slots.pop(0)
        bar = tqdm(total=spec.num_frames, desc=spec.scene_id, unit="frame", position=slot, leave=False)
        try:
            return run_worker(job, spec, solver, key, cfg.solver.timeout_s, bar)
        finally:
            bar.close()
            with lock:
                slots.append(slot)
                overall.update(1)

    with ThreadPoolExecutor(max_workers=cfg.dataset.workers) as pool:
        for result in pool.map(one, todo):
            results[result["scene_id"]] = result
    overall.close()
    for k, spec in enumerate(specs):
        r = results[spec.scene_id]
        if r["status"] == "ok":
            tr.log_metrics({f"scene_{s}": r[s] for s in STATS}, step=k)
    failed = {sid: r for sid, r in results.items() if r["status"] != "ok"}
    tr.log_metrics({"scenes_ok": len(results) - len(failed), "scenes_failed": len(failed)})
    for sid, r in failed.items():
        print(f"lfcc groundtruth: scene {sid} FAILED: {r['error']} (log: {r['log']})", file=sys.stderr)
    return results


def execute(cfg) -> dict[str, dict]:
    with tracking.stage_run(cfg, "groundtruth") as tr:
        results = run_groundtruth(cfg, tr)
    failed = [s for s, r in results.items() if r["status"] != "ok"]
    print(f"lfcc groundtruth: {len(results) - len(failed)} scenes ok, {len(failed)} failed")
    return results


def run(cfg) -> dict[str, dict]:
    results = execute(cfg)
    failed = [s for s, r in results.items() if r["status"] != "ok"]
    if failed:
        raise StageFailed(f"{len(failed)} scene(s) failed: {', '.join(failed)} (logs named above)")
    return results
