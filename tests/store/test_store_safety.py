"""The zarr store (pipeline/store/): ids and labels that climb out, one writer at a time, a rewrite never hides a
scene, checksums checked on read, too few frames for a clip."""
import threading
import time

import numpy as np
import pytest

from conftest import ESCAPE, TINY, assert_intact, hold_lock, kill, read_array, run_lfcc, store_copy, tiny_arrays
from pipeline.errors import UserInputError
from pipeline.store.dataset import ClipDataset
from pipeline.store.scene import load_scene
from pipeline.store.zarr_store import Store, StoreError


def test_store_refuses_a_scene_id_that_climbs_out(tmp_path, victim):
    store = Store(tmp_path / "out" / "dataset" / "x.zarr").create("x", 1)
    with pytest.raises(StoreError, match="scene id '../../../../victim' is not a safe name"):
        store.write_scene(ESCAPE, "train", tiny_arrays(3), {}, 16)
    assert_intact(victim)
    assert store.scenes(status="complete") == []


def test_a_store_label_that_climbs_out_is_refused(tmp_path):
    store = Store(tmp_path / "x.zarr").create("../../victim", 1)
    with pytest.raises(StoreError, match="dataset label .* not a safe name"):
        store.label


def test_scenes_too_short_for_a_clip_say_so_instead_of_hanging(tmp_path):
    store = Store(tmp_path / "short.zarr").create("short", 1)
    store.write_scene("short-train-00000", "train", tiny_arrays(2), {"spec": {}}, 16)
    with pytest.raises(UserInputError, match="no train clips: a clip spans 3 frames .* at most 2; .*"
                                             "longer dataset.duration"):
        ClipDataset(store.path, "train")
    with pytest.raises(UserInputError, match="a clip spans 5 frames"):  # at a stride of 2
        ClipDataset(store.path, "train", strides=(2,))


@pytest.mark.slow
def test_a_second_store_writer_is_refused_and_a_killed_one_does_not_block(tiny_data, tmp_path):
    root, store = tiny_data
    copy = store_copy(store, tmp_path / "copy.zarr")
    shard = ["shard", *TINY, f"dataset.store={copy.path}", "tracking=off"]
    holder = hold_lock(copy.path)
    try:
        r = run_lfcc(*shard, root=root)
    finally:
        kill(holder)
    assert r.returncode == 4, r.stderr[-2000:]
    assert f"in use by pid {holder.pid}" in r.stderr and str(copy.path) in r.stderr and "Traceback" not in r.stderr
    after = run_lfcc(*shard, root=root)  # the kernel released the killed holder's lock
    assert after.returncode == 0, after.stderr[-2000:]
    assert "0 scenes written" in after.stdout


def test_rewriting_a_complete_scene_never_hides_it(tiny_data, tmp_path):
    root, store = tiny_data
    copy = store_copy(store, tmp_path / "copy.zarr")
    sid = copy.scenes("train")[0]
    g = copy.open_scene(sid)
    arrays = {name: g[name][...] for name in ("positions", "velocities", "density", "boundary_points",
                                               "boundary_normals")}
    attrs = {k: v for k, v in g.attrs.items() if k != "checksums"}
    marker = copy.scene_dir(sid) / "zarr.json"
    missing, stop = [], threading.Event()

    def reader():
        while not stop.is_set():
            if not marker.exists():
                missing.append(time.monotonic())

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for _ in range(5):
            copy.write_scene(sid, "train", arrays, attrs, 4)
    finally:
        stop.set()
        thread.join()
    assert missing == []
    assert copy.is_complete(sid) and not any((copy.path / ".staging").glob("*"))
    np.testing.assert_array_equal(read_array(copy, sid, "positions"), arrays["positions"])


def test_train_and_eval_refuse_a_scene_that_changed_after_writing(tiny_data, tmp_path):
    import zarr

    root, store = tiny_data
    copy = store_copy(store, tmp_path / "copy.zarr")
    for split in ("train", "test"):
        sid = copy.scenes(split)[0]
        arr = zarr.open_group(copy.scene_dir(sid), mode="r+")["velocities"]
        arr[0] = arr[0] + 1.0
    with pytest.raises(StoreError, match=r"scene .*-train-.*'velocities' does not match its checksum.*lfcc data"):
        list(ClipDataset(copy.path, "train", shuffle_buffer=1))
    with pytest.raises(StoreError, match=r"'velocities' does not match its checksum"):
        load_scene(copy, copy.scenes("test")[0], "cpu")
    good = copy.scenes("valid")[0]
    assert load_scene(copy, good, "cpu").num_frames == 11


def test_a_truncated_job_file_is_named_with_how_to_rebuild_it(tmp_path):
    from pipeline.scenes.spec import SceneSpec
    from pipeline.store.zarr_store import write_job
    from conftest import preset

    job = tmp_path / "job"
    job.mkdir()
    (job / "solver.json").write_text('{"threads": 1, "cfl')  # a worker killed while writing it
    (job / "scene.json").write_text("{}")
    with pytest.raises(UserInputError, match=rf"{job}/solver.json cannot be read as JSON .*: delete {job} and rerun "
                                             r"`lfcc data`"):
        write_job(Store(tmp_path / "s.zarr"), SceneSpec.from_dict(preset("drop_box")), job, {}, 10)


@pytest.mark.parametrize("radius", [-0.05, float("nan"), "0.025"])
def test_verify_names_a_stored_particle_radius_that_is_not_positive_and_finite(radius):
    from pipeline.store.verify import unreadable_for_training

    spec = {"container": "box", "particle_radius": radius, "duration": 1.0, "fps": 50}
    problems = unreadable_for_training({"spec": spec, "fps": 50, "gravity": [0, -9.81, 0]}, "s-0", 51)
    assert problems == [f"scene s-0: its spec's particle_radius is {radius!r}, not a positive finite number: "
                        "rebuild or re-import it"]
