"""`lfcc groundtruth`: run every scene's DFSPH simulation in its own worker process.

A finished scene (result.json matching its spec) is skipped on rerun; a crash, a
timeout or a non-finite value marks that scene failed with its log and the others
go on. Exit status 1 when any scene failed.
"""
from __future__ import annotations

import sys
import threading
from concurrent.futures import ThreadPoolExecutor

from omegaconf import OmegaConf
from tqdm import tqdm

from pipeline import tracking
from pipeline.errors import StageFailed
from pipeline.groundtruth.jobs import finished, job_key, run_worker
from pipeline.paths import job_dir
from pipeline.scenes.index import load_index
from pipeline.scenes.spec import SceneSpec

STATS = ("particles", "solver_s", "wall_s_per_sim_s", "max_mean_compression", "fraction_outside")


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
