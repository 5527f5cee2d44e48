"""Bad names, broken meshes, blow-ups and impossible settings (issue #10, items 1, 3, 4, 10, 11).

Each case: the call or command, its error (exit code and key words), and that nothing
outside the output root changed (a sibling `victim` folder survives).
"""
import json
import math
import os
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from conftest import run_lfcc
from pipeline import config
from pipeline.errors import SpecError, UserInputError
from pipeline.groundtruth import jobs
from pipeline.groundtruth import worker
from pipeline.model import checkpoint
from pipeline.model.factory import build_model
from pipeline.paths import CONF_DIR, atomic_write_text, job_dir, rmtree_inside, safe_name
from pipeline.scenes import containers, sampling, shapes
from pipeline.scenes.spec import SceneSpec, validate
from pipeline.store import interchange
from pipeline.store.dataset import ClipDataset
from pipeline.store.zarr_store import Store, StoreError

config.register()
ESCAPE = "../../../../victim"  # from <tmp>/out/dataset/x.zarr/scenes/ up to <tmp>/victim


def composed(name, *overrides):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def demo_spec(**changes) -> dict:
    cfg = composed("data", "dataset=demo", "scene=demo", "scene.containers=[box]", "scene.bodies=[1,1]",
                   "scene.scale=[0.3,0.3]")
    sid, split, seed, visc = sampling.dataset_plan(cfg.dataset)[0]
    d = json.loads(sampling.sample_scene(cfg.scene, sid, split, seed, 0.1, 50, visc).to_json())
    return d | changes


@pytest.fixture
def victim(tmp_path):
    v = tmp_path / "victim"
    v.mkdir()
    (v / "keep.txt").write_text("precious")
    return v


def assert_intact(victim: Path) -> None:
    assert sorted(p.name for p in victim.iterdir()) == ["keep.txt"]
    assert (victim / "keep.txt").read_text() == "precious"


def tiny_arrays(frames: int, n: int = 4) -> dict:
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.5, 0.5, (frames, n, 3)).astype(np.float32) + np.float32([0, 1, 0])
    return {"positions": pos, "velocities": np.zeros_like(pos), "density": np.full((frames, n), 1000, np.float32),
            "boundary_points": np.zeros((3, 3), np.float32), "boundary_normals": np.ones((3, 3), np.float32)}


# -- 1. names that become paths --------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["../x", "a/b", "..", ".hidden", "", "a..b", "x" * 129, "-rf", "a b", None, 7])
def test_unsafe_names_are_refused_naming_the_field(name):
    with pytest.raises(UserInputError, match="scene id .* not a safe name.*pattern"):
        safe_name("scene id", name)


def test_safe_names_pass_unchanged():
    for name in ("demo-train-00000", "ablation_no_window", "default-v1", "run.2", "x" * 128):
        assert safe_name("run name", name) == name


def test_store_refuses_a_scene_id_that_climbs_out(tmp_path, victim):
    store = Store(tmp_path / "out" / "dataset" / "x.zarr").create("x", 1)
    with pytest.raises(StoreError, match="scene id '../../../../victim' is not a safe name"):
        store.write_scene(ESCAPE, "train", tiny_arrays(3), {}, 16)
    assert_intact(victim)
    assert store.scenes(status="complete") == []


def test_rmtree_only_inside_the_root(tmp_path, victim):
    root = tmp_path / "out"
    (root / "inner").mkdir(parents=True)
    (root / "link").symlink_to(victim)
    for outside in (victim, root / "inner" / ".." / ".." / "victim", root / "link", root):
        with pytest.raises(UserInputError, match="refusing to delete"):
            rmtree_inside(outside, root)
    assert_intact(victim)
    rmtree_inside(root / "inner", root)
    assert not (root / "inner").exists()


def test_hdf5_import_refuses_an_lfcc_scene_id_that_climbs_out(tmp_path, victim):
    import h5py

    h5 = tmp_path / "h5"
    h5.mkdir()
    arrays = tiny_arrays(3)
    with h5py.File(h5 / "train.h5", "w") as f:
        grp = f.create_group("00000")
        grp.create_dataset("position", data=np.concatenate(
            [arrays["positions"], np.broadcast_to(arrays["boundary_points"], (3, 3, 3))], axis=1))
        grp.create_dataset("particle_type", data=np.r_[np.full(4, interchange.FLUID), np.full(3, interchange.WALL)])
        grp.attrs["lfcc_scene_id"] = ESCAPE
    (h5 / "metadata.json").write_text(json.dumps({"dim": 3, "dt": 0.02, "dx": 0.05, "g_ext_magnitude": 9.81}))
    store = Store(tmp_path / "out" / "dataset" / "x.zarr").create("x", 1)
    with pytest.raises(StoreError, match="train.h5, trajectory 00000: scene id .*lfcc_scene_id.* not a safe name"):
        interchange.import_h5(interchange.inspect(h5), store, 16)
    assert_intact(victim)


def test_specs_with_a_climbing_scene_id_are_refused_on_load_and_validation():
    with pytest.raises(SpecError, match="scene_id '../../victim' is not a safe name"):
        SceneSpec.from_dict(demo_spec(scene_id="../../victim"))
    spec = SceneSpec.from_dict(demo_spec())
    spec.scene_id = "../../victim"
    with pytest.raises(SpecError, match="scene_id"):
        validate(spec)
    with pytest.raises(UserInputError, match="scene id"):
        job_dir(composed("data"), "../../victim")


def test_groundtruth_refuses_a_spec_whose_id_climbs_out(tmp_path, victim):
    """The real command on a spec edited by hand: exit 2, no job folder anywhere, victim intact."""
    root = tmp_path / "out"
    scenes = root / "scenes" / "demo"
    scenes.mkdir(parents=True)
    (scenes / "bad.json").write_text(json.dumps(demo_spec(scene_id="../../../victim")))
    (scenes / "index.json").write_text(json.dumps({"dataset": "demo", "seed": 0, "scenes": [
        {"scene_id": "bad", "split": "train", "file": "bad.json"}]}))
    r = run_lfcc("groundtruth", "dataset=demo", "scene=demo", "tracking=off", root=root)
    assert r.returncode == 2, r.stderr
    assert "not a safe name" in r.stderr and "Traceback" not in r.stderr
    assert_intact(victim)
    assert not (root / "groundtruth").exists()


def test_spec_missing_a_field_is_named(tmp_path):
    d = demo_spec()
    del d["duration"]
    with pytest.raises(SpecError, match="lacks duration"):
        SceneSpec.from_dict(d)


@pytest.mark.parametrize("override", ["dataset.name=../../x", "tracking.run_name=../x", "dataset.name=a/b"])
def test_config_names_that_climb_out_are_config_errors(override):
    with pytest.raises(config.ConfigError, match=r"(dataset\.name|tracking\.run_name) .* not a safe name"):
        config.validate(composed("train", override))


def test_data_with_a_climbing_dataset_name_writes_nothing(tmp_path, victim):
    root = tmp_path / "out"
    r = run_lfcc("scenes", "dataset=demo", "scene=demo", "dataset.name=../../victim", "tracking=off", root=root)
    assert r.returncode == 2 and "dataset.name '../../victim' is not a safe name" in r.stderr
    assert_intact(victim)
    assert not root.exists()


def _checkpoint_with_run_name(path: Path, run_name: str) -> None:
    cfg = OmegaConf.structured(config.TrainStageConfig)
    cfg.tracking.run_name = run_name  # as a hand-edited or foreign checkpoint would carry it
    net = build_model(cfg.model)
    torch.save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "model": net.state_dict(),
                "optimizer": {}, "scheduler": {}, "iteration": 1, "epoch": 0, "taken": 0, "run_id": None,
                "config": OmegaConf.to_container(cfg)}, path)


def test_a_run_name_stored_in_a_checkpoint_cannot_climb_out(tmp_path):
    """eval names its output folder after the checkpoint's run name: refused before anything is written."""
    path = tmp_path / "last.pt"
    _checkpoint_with_run_name(path, "../../../victim")
    with pytest.raises(checkpoint.CheckpointError, match="last.pt: stored tracking.run_name .* not a safe name"):
        checkpoint.trained_model(path)
    _checkpoint_with_run_name(path, "fine")
    assert checkpoint.trained_model(path).label == "fine"


def test_a_store_label_that_climbs_out_is_refused(tmp_path):
    store = Store(tmp_path / "x.zarr").create("../../victim", 1)
    with pytest.raises(StoreError, match="dataset label .* not a safe name"):
        store.label


# -- 3. blow-ups and broken meshes -----------------------------------------------------------------------

class _Solver:
    max_outside_fraction = 0.01
    max_energy_gain = 1.0


def _state(pos, vel):
    return {"position": pos, "velocity": vel, "density": np.full(len(pos), 1000.0)}


def test_a_frame_that_leaks_or_gains_energy_is_a_blow_up():
    box = containers.get("box")
    rng = np.random.default_rng(0)
    pos = rng.uniform([-0.5, 0.5, -0.5], [0.5, 1.5, 0.5], (1000, 3))
    vel = np.zeros_like(pos)
    e0 = worker.energy_per_mass(pos, vel, 0.0)
    assert worker.check_frame(3, 0.06, _state(pos, vel), box, 0.025, _Solver, e0) == pytest.approx(0.0)
    leaked = pos.copy()
    leaked[:20, 1] = 9.0  # 2 % above the lid
    with pytest.raises(worker.BlowUp, match=r"2\.0 % of the particles left the container at frame 3.*"
                                            r"solver\.max_outside_fraction=0\.01"):
        worker.check_frame(3, 0.06, _state(leaked, vel), box, 0.025, _Solver, e0)
    fast = np.full_like(pos, 5.0)  # 37.5 J/kg of kinetic energy on top of ~10 J/kg potential
    with pytest.raises(worker.BlowUp, match=r"energy rose \d+ % above its initial value at frame 3.*"
                                            r"solver\.max_energy_gain=1\.0"):
        worker.check_frame(3, 0.06, _state(pos, fast), box, 0.025, _Solver, e0)
    with pytest.raises(FloatingPointError, match="non-finite velocity at frame 3"):
        worker.check_frame(3, 0.06, _state(pos, np.where(pos > 1.4, np.nan, vel)), box, 0.025, _Solver, e0)


@pytest.mark.slow
def test_groundtruth_fails_a_blown_up_scene_and_the_others_go_on(tmp_path):
    """The real solver, made coarse (particle walls, one 20 ms step a frame): a body thrown at the floor
    at 20 m/s goes through it and that scene fails with a clear error; the body at rest is ok."""
    root = tmp_path / "out"
    args = ["dataset=demo", "scene=demo", "dataset.num_train=2", "dataset.num_valid=0", "dataset.num_test=0",
            "dataset.duration=0.06", "scene.scale=[0.3,0.3]", "scene.bodies=[1,1]", "scene.containers=[box]",
            "tracking=off", "solver.boundary=akinci_2012", "solver.time_step=fixed", "solver.dt=0.02",
            "solver.max_iterations=1"]
    assert run_lfcc("scenes", *args, root=root).returncode == 0
    bad = root / "scenes" / "demo" / "demo-train-00001.json"
    d = json.loads(bad.read_text())
    d["bodies"][0]["velocity"] = [0.0, -20.0, 0.0]
    bad.write_text(json.dumps(d))
    r = run_lfcc("groundtruth", *args, root=root)
    assert r.returncode == 1, r.stderr
    assert "demo-train-00001 FAILED: BlowUp:" in r.stderr and "left the container" in r.stderr
    good = jobs.read_result(root / "groundtruth" / "demo" / "demo-train-00000")
    failed = jobs.read_result(root / "groundtruth" / "demo" / "demo-train-00001")
    assert good["status"] == "ok" and 0 <= good["max_energy_gain"] <= 1.0
    assert failed["status"] == "failed" and "solver.max_outside_fraction" in failed["error"]


CUBE_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
CUBE_FACES = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6),
              (0, 6, 4), (1, 5, 7), (1, 7, 3)]


@pytest.mark.parametrize("faces, message", [
    (CUBE_FACES[:-1], "not closed: 3 edges belong to one face only"),
    (CUBE_FACES[:-1] + [CUBE_FACES[-1][::-1]], "not consistently oriented: 3 edges run the same way"),
    (CUBE_FACES + [(0, 1, 7)], "shared by more than two faces"),
])
def test_open_or_flipped_obj_bodies_are_refused(tmp_path, faces, message):
    obj = tmp_path / "cube.obj"
    containers.write_obj(obj, CUBE_CORNERS, np.array(faces))
    with pytest.raises(SpecError, match=f"OBJ file .*cube.obj: .*{message}"):
        shapes.sample_body(str(obj), 0.3, np.eye(3), 0.05)


def test_closed_obj_cube_holds_the_cubes_particles(tmp_path):
    obj = tmp_path / "cube.obj"
    containers.write_obj(obj, CUBE_CORNERS, np.array(CUBE_FACES))
    assert len(shapes.sample_body(str(obj), 0.3, np.eye(3), 0.05)) == len(shapes.sample_body("cube", 0.3,
                                                                                              np.eye(3), 0.05)) == 216


@pytest.mark.parametrize("text, message", [
    (None, "cannot be read"),
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "line 3: a face needs 3 or more vertices defined before it"),
    ("v 0 0 nan\n", "line 1: a vertex needs 3 finite coordinates"),
    ("# nothing\n", "no vertices or faces"),
])
def test_unreadable_obj_files_are_named(tmp_path, text, message):
    obj = tmp_path / "body.obj"
    if text is not None:
        obj.write_text(text)
    with pytest.raises(SpecError, match=f"OBJ file .*body.obj.*{message}"):
        shapes.read_obj(obj)


def test_scenes_with_an_open_obj_body_exit_2(tmp_path):
    obj = tmp_path / "open.obj"
    containers.write_obj(obj, CUBE_CORNERS, np.array(CUBE_FACES[:-1]))
    r = run_lfcc("scenes", "dataset=demo", "scene=demo", f"scene.obj_files=[{obj}]", "scene.shapes=[]",
                 "tracking=off", root=tmp_path / "out")
    assert r.returncode == 2 and "open.obj: not closed" in r.stderr and "Traceback" not in r.stderr


# -- 4. no training clips --------------------------------------------------------------------------------

def test_scenes_too_short_for_a_clip_say_so_instead_of_hanging(tmp_path):
    store = Store(tmp_path / "short.zarr").create("short", 1)
    store.write_scene("short-train-00000", "train", tiny_arrays(2), {"spec": {}}, 16)
    with pytest.raises(UserInputError, match="no train clips: a clip takes 3 frames .* at most 2; .*"
                                             "longer dataset.duration"):
        ClipDataset(store.path, "train")


def test_data_refuses_a_duration_too_short_for_training(tmp_path):
    r = run_lfcc("data", "dataset=demo", "dataset.duration=0.02", "tracking=off", root=tmp_path / "out")
    assert r.returncode == 2 and "dataset.duration=0.02" in r.stderr and "3 a training clip needs" in r.stderr
    assert not (tmp_path / "out").exists()


# -- 10. scene-side mistakes: non-finite values, huge bodies, output roots ------------------------------

@pytest.mark.parametrize("primary, override, key", [
    ("data", "dataset.duration=inf", "dataset.duration"),
    ("data", "dataset.duration=nan", "dataset.duration"),
    ("train", "train.lr=nan", "train.lr"),
    ("data", "scene.scale=[0.5,inf]", "scene.scale"),
    ("data", "solver.dt=inf", "solver.dt"),
    ("data", "solver.max_energy_gain=nan", "solver.max_energy_gain"),
    ("data", "solver.max_outside_fraction=2", "solver.max_outside_fraction"),
    ("eval", "eval.horizons=[0,5]", "eval.horizons"),
    ("eval", "eval.horizons=[-1]", "eval.horizons"),
])
def test_non_finite_and_out_of_range_values_name_the_key(primary, override, key):
    with pytest.raises(config.ConfigError, match=key.replace(".", r"\.")):
        config.validate(composed(primary, override))


@pytest.mark.parametrize("change, message", [
    ({"duration": math.inf}, "duration must be positive and finite"),
    ({"fps": math.nan}, "fps must be positive and finite"),
])
def test_spec_with_non_finite_timing_is_refused(change, message):
    with pytest.raises(SpecError, match=message):
        validate(SceneSpec.from_dict(demo_spec(**change)))


def test_huge_bodies_are_refused_before_their_lattice_is_allocated():
    d = demo_spec()
    d["bodies"][0]["scale"] = 30.0  # its lattice alone would be ~30 GB
    tracemalloc.start()
    try:
        with pytest.raises(SpecError, match=r"body 0 does not fit: its volume, about .* m\^3, exceeds the "
                                            r"container's 16 m\^3"):
            validate(SceneSpec.from_dict(d), max_particles=60000)
        d["bodies"][0]["scale"] = 1.5  # fits the box, but holds thousands of particles
        with pytest.raises(SpecError, match=r"about [0-9.e+]+ particles, over the limit of 1000"):
            validate(SceneSpec.from_dict(d), max_particles=1000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2 ** 20


def test_scenes_with_huge_scales_exit_2_quickly(tmp_path):
    r = run_lfcc("scenes", "dataset=demo", "scene.scale=[20,30]", "tracking=off", root=tmp_path / "out", timeout=120)
    assert r.returncode == 2 and "lower scene.scale" in r.stderr and "Traceback" not in r.stderr


def test_an_output_root_that_is_a_file_is_one_clear_error(tmp_path):
    root = tmp_path / "out"
    root.write_text("not a folder")
    for where in (root, root / "sub"):
        r = run_lfcc("scenes", "dataset=demo", "tracking=off", root=where)
        assert r.returncode == 2, r.stderr
        assert f"output root {where} is not a folder" in r.stderr and "Traceback" not in r.stderr
    assert root.read_text() == "not a folder"


def test_an_output_root_that_cannot_be_created_is_one_clear_error():
    """/sys refuses new folders to every user, root included (a chmod'ed folder would not stop root)."""
    r = run_lfcc("scenes", "dataset=demo", "tracking=off", root=Path("/sys/lfcc-out"))
    assert r.returncode == 2, r.stderr
    assert "output root /sys/lfcc-out cannot be created or written" in r.stderr and "Traceback" not in r.stderr


# -- 11. file modes --------------------------------------------------------------------------------------

def test_atomic_writes_get_the_mode_any_new_file_gets(tmp_path):
    """0666 less the umask (0644 under the usual 022), as zarr's files; mkstemp alone gives 0600."""
    mask = os.umask(0)
    os.umask(mask)
    path = tmp_path / "manifest.json"
    atomic_write_text(path, "{}")
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask != 0o600
