"""`lfcc data` end to end with the real solver on tiny scenes, and the store built from it."""
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import LFCC, TINY, SilentBar, read_array, run_lfcc
from pipeline.groundtruth import jobs
from pipeline.scenes.spec import SceneSpec
from pipeline.store.dataset import ClipDataset
from pipeline.store.verify import verify_store
from pipeline.store.zarr_store import Store
from pipeline.train.batches import Batches



def test_data_builds_a_verified_store_with_exact_frames(tiny_data):
    root, store = tiny_data
    problems, checked = verify_store(store)
    assert problems == [] and checked == 4
    m = store.manifest()["scenes"]
    assert {e["split"] for e in m.values()} == {"train", "valid", "test"}
    for sid in store.scenes():
        g = store.open_scene(sid)
        assert g["positions"].shape[0] == 11  # 0.2 s at 50 Hz, frame 0 included
        assert g.attrs["solver_threads"] == 1 and g.attrs["stats"]["solver_methods"]["viscosity"] == 6
        assert g.attrs["spec"]["scene_id"] == sid and "checksums" in g.attrs


def test_frames_are_at_exact_times(tiny_data):
    """Bodies start on the floor; sideways their centre of mass moves at its initial velocity at first,
    so its x, z at frame k give the frame's time k / 50 (a frame a solver step late would be ~1 ms off)."""
    root, store = tiny_data
    for sid in store.scenes():
        spec = SceneSpec.from_dict(store.open_scene(sid).attrs["spec"])
        if len(spec.bodies) != 1:
            continue
        pos = read_array(store, sid, "positions")
        t = np.arange(3) / 50.0
        body = spec.bodies[0]
        moved = pos[:3].mean(1) - spec.initial_state()[0].mean(0)
        np.testing.assert_allclose(moved[:, [0, 2]], np.outer(t, body.velocity)[:, [0, 2]], atol=2e-5)
        return
    pytest.fail("no single-body scene in the tiny set")


def test_rerun_skips_finished_scenes(tiny_data):
    root, store = tiny_data
    before = store.manifest()
    r = run_lfcc("data", *TINY, root=root, timeout=600)
    assert r.returncode == 0 and "0 scenes written" in r.stdout
    assert store.manifest() == before


def test_kill_mid_write_resumes_without_loss(tiny_data, tmp_path):
    root, store = tiny_data
    target = tmp_path / "resumed.zarr"
    cmd = [LFCC, "shard", *TINY, f"dataset.store={target}", "tracking=off"]
    env = {**os.environ, "LFCC_ROOT": str(root)}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 120
    while not (target / ".staging").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    resumed = Store(target)
    assert verify_store(resumed) == ([], 4)
    assert not (target / ".staging").exists()
    for sid in store.scenes():
        assert resumed.open_scene(sid).attrs["checksums"] == store.open_scene(sid).attrs["checksums"]


def test_verify_names_a_corrupted_chunk(tiny_data, tmp_path):
    root, store = tiny_data
    copy = tmp_path / "copy.zarr"
    shutil.copytree(store.path, copy)
    sid = store.scenes()[0]
    shard = next((copy / "scenes" / sid / "positions" / "c").rglob("*"))
    while shard.is_dir():
        shard = next(shard.iterdir())
    data = bytearray(shard.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    shard.write_bytes(bytes(data))
    problems, _ = verify_store(Store(copy))
    assert len(problems) == 1 and sid in problems[0] and "positions" in problems[0]
    r = run_lfcc("data", "verify", *TINY, f"dataset.store={copy}", "tracking=off", root=root)
    assert r.returncode == 1 and "positions" in r.stderr


def test_clips_are_consecutive_frames_rotated_about_y(tiny_data):
    root, store = tiny_data
    ds = ClipDataset(store.path, "train", rotate=True, shuffle_buffer=4, seed=3)
    assert len(ds) == 2 * 9
    seen = set()
    for item in ds:
        pos = read_array(store, item["scene_id"], "positions")[item["frame"]:item["frame"] + 3]
        box = read_array(store, item["scene_id"], "boundary_points")
        # a rotation about y keeps heights and pairwise distances, and is the same for all parts
        assert torch.allclose(item["pos0"][:, 1], torch.from_numpy(pos[0][:, 1]), atol=1e-5)
        assert torch.allclose(item["box"][:, 1], torch.from_numpy(box[:, 1]), atol=1e-5)
        r0 = torch.linalg.norm(item["pos2"] - item["pos0"], dim=1)
        assert torch.allclose(r0, torch.from_numpy(np.linalg.norm(pos[2] - pos[0], axis=1)), atol=1e-5)
        assert torch.allclose(torch.linalg.norm(item["box_normals"], dim=1), torch.ones(len(box)), atol=1e-5)
        seen.add((item["scene_id"], item["frame"]))
    assert len(seen) == len(ds)
    with Batches(ds, 3, num_workers=2) as batches:  # an epoch through two workers, each opening the store
        assert sorted((i["scene_id"], i["frame"]) for _ in range(6) for i in batches.next()) == sorted(seen)


def test_hdf5_round_trip_is_lossless(tiny_data, tmp_path):
    root, store = tiny_data
    from pipeline.store import interchange

    files = interchange.export_h5(store, tmp_path / "h5", pad=False, walls="all")  # every wall: lossless
    assert {f.name for f in files} == {"train.h5", "valid.h5", "test.h5"}
    back = Store(tmp_path / "back.zarr").create("back", 1)
    assert len(interchange.import_h5(interchange.inspect(tmp_path / "h5"), back, 16)) == 4
    assert verify_store(back)[0] == []
    for sid in store.scenes():
        for name in ("positions", "velocities", "density", "boundary_points", "boundary_normals"):
            np.testing.assert_array_equal(read_array(back, sid, name), read_array(store, sid, name))


def test_a_failing_scene_is_recorded_and_others_go_on(tiny_data, tmp_path):
    root, store = tiny_data
    spec = SceneSpec.load(root / "scenes" / "demo" / f"{store.scenes()[0]}.json")
    bad = json.loads(spec.to_json())
    bad["bodies"][0]["shape"] = str(tmp_path / "missing.obj")
    bad_spec = SceneSpec.from_dict(bad)
    job = tmp_path / "job"
    job.mkdir()
    solver = json.loads((root / "groundtruth" / "demo" / spec.scene_id / "solver.json").read_text())

    result = jobs.run_worker(job, bad_spec, solver, "k", 120, SilentBar())
    assert result["status"] == "failed" and "missing.obj" in result["error"]
    assert not (job / "scene.json").exists()  # rejected before the solver started


def test_effects_on_and_off_reach_the_solver_and_run(tiny_data, tmp_path):
    """Viscosity off, surface tension on: the solver's material block and its running methods say so."""
    root, store = tiny_data
    spec = SceneSpec.load(root / "scenes" / "demo" / f"{store.scenes()[0]}.json")
    spec.effects = {"viscosity": None, "surface_tension": {"method": "akinci_2013", "coefficient": 0.05},
                    "vorticity": None, "drag": {"method": "macklin_2014", "coefficient": 0.01}}
    solver = json.loads((root / "groundtruth" / "demo" / spec.scene_id / "solver.json").read_text())

    result = jobs.run_worker(tmp_path, spec, solver, "k", 300, SilentBar())
    assert result["status"] == "ok", result.get("error")
    assert result["solver_methods"] == {"viscosity": 0, "surface_tension": 2, "vorticity": 0, "drag": 1}
    material = json.loads((tmp_path / "scene.json").read_text())["Materials"][0]
    assert material["viscosityMethod"] == 0 and material["surfaceTensionMethod"] == 2
    assert material["Akinci et al. 2013"] == {"surfaceTension": 0.05} and "viscosity" not in material
    assert result["solver_parameters"] == {"surface_tension": {"surfaceTension": pytest.approx(0.05)},
                                           "drag": {"drag": pytest.approx(0.01)}}


def test_a_job_folder_relative_to_the_working_directory_runs(tiny_data, tmp_path, monkeypatch):
    """The solver resolves a relative scene file against its executable's folder: `lfcc bench` passes
    lfcc-out/... relative to the cwd, which once made every scene a 'Cannot open file' crash."""
    root, store = tiny_data
    spec = SceneSpec.load(root / "scenes" / "demo" / f"{store.scenes()[0]}.json")
    solver = json.loads((root / "groundtruth" / "demo" / spec.scene_id / "solver.json").read_text())
    monkeypatch.chdir(tmp_path)
    (tmp_path / "jobs" / "relative").mkdir(parents=True)
    result = jobs.run_worker(Path("jobs") / "relative", spec, solver, "k", 300, SilentBar())
    assert result["status"] == "ok", result.get("error")
    assert np.load(tmp_path / "jobs" / "relative" / "positions.npy").shape[0] == spec.num_frames


def test_the_dlf2020_preset_runs_what_it_asks_for_at_the_old_rest_density(tmp_path):
    """Akinci walls, fixed 1 ms, DFSPH and Bender-Koschier limits read back from the solver; our 2r lattice reads
    0.8 of the rest density (a particle's volume is 0.8 (2r)^3, as in the 2019 solver), so the fluid packs to
    1/0.8 more particles per volume (measured on 16-s scenes in docs/ground-truth.md)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from pipeline import config
    from pipeline.paths import CONF_DIR
    from pipeline.scenes.sampling import sample_scene
    from pipeline.scenes.spec import Body

    config.register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="data", overrides=["dataset=paper"])
    effects = sample_scene(cfg.scene, "x", "test", 0, 1.0, 10).effects
    spec = SceneSpec("rest", "test", 0, "box_small", [Body("cube", 0.55, np.eye(3).tolist(), [0.0, 0.3, 0.0],
                                                           [0.0, 0.0, 0.0])], 0.025, 1000.0, 0.01, 100, effects)
    solver = OmegaConf.to_container(cfg.solver, resolve=True)
    result = jobs.run_worker(tmp_path, spec, solver, "k", 600, SilentBar())
    assert result["status"] == "ok", result.get("error")
    setup = result["solver_setup"]
    assert setup["boundary_method"] == 0 and setup["maxError"] == pytest.approx(0.01)
    assert setup["maxErrorV"] == pytest.approx(0.1) and setup["particle_volume"] == pytest.approx(0.8 * 0.05 ** 3)
    assert result["solver_parameters"]["viscosity"] == {"viscosity": pytest.approx(0.01),
                                                        "viscoMaxIter": 200, "viscoMaxError": pytest.approx(0.05)}
    pos, density = np.load(tmp_path / "positions.npy"), np.load(tmp_path / "density.npy")
    middle = np.linalg.norm(pos[1] - np.median(pos[1], 0), axis=1) < 0.1
    assert density[1][middle].mean() == pytest.approx(800, rel=0.02)


def test_a_worker_killed_from_outside_is_not_called_a_solver_crash():
    assert jobs.exit_reason(-int(signal.SIGSEGV)) == "solver process ended by SIGSEGV (a solver crash)"
    assert "killed from outside" in jobs.exit_reason(-int(signal.SIGKILL))
    assert jobs.exit_reason(1) == "solver process exited with 1"
