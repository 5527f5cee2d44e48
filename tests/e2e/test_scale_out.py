"""Data generation on a cluster engine, for real: `lfcc groundtruth -m` through Hydra's submitit launcher with
submitit's local executor (each job a dataset.part in its own process tree, as a Slurm job would be), a job
killed mid-scene and the multirun run again, then one `lfcc shard` that gathers every part into the store."""
import json
import os
import signal
import subprocess
import time
from pathlib import Path

from conftest import LFCC, TINY, run_lfcc
from pipeline.store.verify import verify_store
from pipeline.store.zarr_store import Store

PARTS = ["dataset.part=0,1", "dataset.parts=2", "hydra/launcher=submitit_local", "tracking=off"]


def process_tree(pid: int) -> list[int]:
    """pid and its descendants, parents first (what a batch system's job holds)."""
    try:
        children = [int(c) for f in Path(f"/proc/{pid}/task").glob("*/children") for c in f.read_text().split()]
    except FileNotFoundError:
        return []
    return [pid, *(d for c in children for d in process_tree(c))]


def local_jobs(root: Path) -> list[int]:
    """The submitit local jobs of the newest multirun, in submission order: a local job's id is its pid."""
    return sorted(int(p.name) for p in root.glob("runs/groundtruth-multirun/*/.submitit/*") if p.name.isdigit())


def multirun(root: Path, env: dict, log: Path) -> subprocess.Popen:
    """The multirun, its output to `log` (a pipe left unread while the test waits could fill and stall it)."""
    with log.open("w") as out:
        return subprocess.Popen([LFCC, "groundtruth", "-m", *TINY, *PARTS], env=env, stdout=out,
                                stderr=subprocess.STDOUT)


def test_submitit_jobs_build_the_parts_a_killed_one_resumes_and_shard_gathers_them(tmp_path):
    root = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"LFCC_ROOT": str(root)}
    assert run_lfcc("scenes", *TINY, root=root).returncode == 0
    order = [s["scene_id"] for s in json.loads((root / "scenes" / "demo" / "index.json").read_text())["scenes"]]
    scene_dirs = {sid: root / "groundtruth" / "demo" / sid for sid in order}
    part1 = order[1::2]  # stage.selected_specs: index % parts == part

    first_log, again_log = tmp_path / "first.log", tmp_path / "again.log"
    first = multirun(root, env, first_log)
    deadline = time.monotonic() + 600
    while not any((scene_dirs[s] / "solver.log").exists() for s in part1):  # part 1 is mid-scene
        assert first.poll() is None and time.monotonic() < deadline, first_log.read_text()[-3000:]
        time.sleep(0.2)
    jobs = local_jobs(root)
    assert len(jobs) == 2
    for pid in process_tree(jobs[1]):  # the whole job, its solver workers included, as a batch system kills it
        os.kill(pid, signal.SIGKILL)
    first.wait(timeout=600)
    log = first_log.read_text()
    assert first.returncode != 0, log[-3000:]
    finished = {s for s in order if (scene_dirs[s] / "result.json").exists()}
    assert set(order[0::2]) <= finished and not set(part1) <= finished, log[-3000:]
    kept = {s: (scene_dirs[s] / "result.json").stat().st_mtime_ns for s in finished}

    again = multirun(root, env, again_log)
    assert again.wait(timeout=600) == 0, again_log.read_text()[-3000:]
    assert all((scene_dirs[s] / "result.json").exists() for s in order)
    assert {s: (scene_dirs[s] / "result.json").stat().st_mtime_ns for s in finished} == kept  # not simulated again

    r = run_lfcc("shard", *TINY, root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    store = Store(root / "dataset" / "demo-v1.zarr")
    problems, checked = verify_store(store)
    assert problems == [] and checked == len(order) and sorted(store.scenes()) == sorted(order)
