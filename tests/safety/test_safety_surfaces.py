"""Bad input on the newer surfaces (issue #31): scene specs, emitters and obstacles, rollout options and model
files, estimate, HDF5 import and export, reports and bench, a full disk.

Each case calls the validation or the stage function in-process: the error (its type and the words that name
the field, the limit and the fix), that it comes before any work or allocation, and that nothing was written.
"""
import copy
import errno
import json
import math
import os
import re
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from pipeline import cli, config
from pipeline.errors import ConfigError, SpecError, UserInputError
from pipeline.model import checkpoint
from pipeline.model.cconv_net import CConvNet
from pipeline.model.dlf_weights import WeightsError, to_dlf
from pipeline.paths import CONF_DIR
from pipeline.rollout import emitters
from pipeline.rollout.run import PRESETS
from pipeline.scenes.spec import SceneSpec, validate
from pipeline.store import interchange
from pipeline.store.zarr_store import Store, StoreError

config.register()
NAN, INF = math.nan, math.inf


def composed(name, *overrides):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def preset(name: str) -> dict:
    """A rollout preset as a dict, its mesh paths made absolute (as SceneSpec.load does)."""
    d = json.loads((PRESETS / f"{name}.json").read_text())
    for o in d.get("obstacles", []):
        o["mesh"] = str(PRESETS / o["mesh"])
    return d


def with_body(d: dict) -> dict:
    """The emitter-and-obstacle preset with a small fluid body beside the obstacle."""
    body = {"shape": "cube", "scale": 0.2, "rotation": np.eye(3).tolist(), "position": [-0.6, 1.2, -0.6],
            "velocity": [0.0, 0.0, 0.0]}
    return {**copy.deepcopy(d), "bodies": [body]}


def changed(d: dict, path: str, value) -> dict:
    """d with the value at a dotted path (list indices as numbers) replaced."""
    d = copy.deepcopy(d)
    *parents, last = [int(k) if k.isdigit() else k for k in path.split(".")]
    node = d
    for k in parents:
        node = node[k]
    node[last] = value
    return d


BASE = with_body(preset("emitter_obstacle"))


def test_the_base_scene_is_valid_and_its_emitted_count_is_what_the_nozzles_emit():
    spec = SceneSpec.from_dict(BASE)
    validate(spec)
    e, r = spec.emitters[0], spec.particle_radius
    end = (spec.num_frames - 1) / spec.fps
    pos, _ = emitters.Nozzles(spec.emitters, r, spec.offset).due(end)
    assert len(pos) == e.layers_until(r, end) * e.layer_size(r) == 1500  # 60 layers of 5 x 5: every 25 ms to 1.5 s


@pytest.mark.parametrize("shape", ["disc", "square"])
def test_the_layer_size_matches_the_lattice_it_counts(shape):
    r, spacing = 0.025, 0.05
    for size in np.linspace(0.025, 0.6, 40):
        e = SceneSpec.from_dict(changed(BASE, "emitters.0.shape", shape)).emitters[0]
        e.size = float(size)
        k = math.floor(size / spacing + 1e-9)
        i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1))  # the lattice as it was built before
        inside = (i * i + j * j) * spacing ** 2 <= size ** 2 * (1 + 1e-9) if shape == "disc" else np.ones_like(i)
        assert e.layer_size(r) == int(inside.sum()) == len(emitters.layer_offsets(e, r))


SPEC_CASES = {
    "body position NaN": ("bodies.0.position", [NAN, 1.0, 0.0], r"body 0 position must be \[x, y, z\] of finite"),
    "body velocity inf": ("bodies.0.velocity", [0.0, INF, 0.0], "body 0 velocity must be"),
    "body rotation scaled": ("bodies.0.rotation", [[3, 0, 0], [0, 1, 0], [0, 0, 1]], "body 0 rotation must be a 3x3"),
    "obstacle scale NaN": ("obstacles.0.scale", NAN, "obstacle 0 scale must be positive and finite"),
    "obstacle rotation NaN": ("obstacles.0.rotation", [[NAN, 0, 0], [0, 1, 0], [0, 0, 1]], "obstacle 0 rotation"),
    "obstacle position string": ("obstacles.0.position", "middle", "obstacle 0 position must be"),
    "emitter direction NaN": ("emitters.0.direction", [0.0, NAN, 0.0], "emitter 0 direction must be a non-zero"),
    "emitter start NaN": ("emitters.0.start", NAN, "emitter 0 start must be a finite number, got nan"),
    "emitter rate inf": ("emitters.0.rate", INF, "emitter 0 rate must be a finite number or null, got inf"),
    "emitter size string": ("emitters.0.size", "big", "emitter 0 size must be a finite number"),
    "emitter speed NaN": ("emitters.0.speed", NAN, "emitter 0 speed must be a finite number"),
    "emitter position NaN": ("emitters.0.position", [NAN, 1.6, 0.0], "emitter 0 position must be"),
    "emitter of 1 km": ("emitters.0.size", 1000.0, r"emitter 0 needs particle_radius <= size <= the container's"),
    "emitter after the end": ("emitters.0.start", 5.0, "emitter 0 starts at 5.0 s, outside the scene's 0-3 s"),
    "emitter before the start": ("emitters.0.start", -1.0, "emitter 0 starts at -1.0 s, outside"),
    "offset NaN": ("offset", [0.0, NAN, 0.0], "offset must be"),
}


@pytest.mark.parametrize("case", SPEC_CASES)
def test_bad_scene_values_are_refused_naming_the_field_before_any_allocation(case):
    path, value, words = SPEC_CASES[case]
    spec = SceneSpec.from_dict(changed(BASE, path, value))
    refused_before_allocating(lambda: validate(spec), f"scene emitter_obstacle: {words}")


def refused_before_allocating(call, match: str) -> None:
    """call() raises SpecError matching match, having allocated under 50 MiB on the way."""
    tracemalloc.start()
    try:
        with pytest.raises(SpecError, match=match):
            call()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50 * 2 ** 20


def test_emitted_particles_count_against_max_particles_before_any_is_made():
    spec = SceneSpec.from_dict(changed(BASE, "emitters.0.rate", 1e9))
    refused_before_allocating(lambda: validate(spec, max_particles=60000),
                              r"emitter 0 would bring the emitted particles to about 3.75e\+10 over the scene's 3 s, "
                              r"over the limit of 60000 \(scene.max_particles\): lower its rate, size or stop, or "
                              r"raise scene.max_particles")
    with pytest.raises(SpecError, match="over the limit of 1000 .scene.max_particles"):
        validate(SceneSpec.from_dict(BASE), max_particles=1000)  # 1500 emitted


def test_bodies_and_emitted_particles_are_counted_together():
    spec = SceneSpec.from_dict(BASE)
    bodies = sum(len(p) for p in spec.body_particles())
    validate(spec, max_particles=bodies + 1500)
    with pytest.raises(SpecError, match=f"{bodies} particles in its bodies and 1500 emitted exceed the limit of "
                                        f"{bodies + 1499} .scene.max_particles.: lower the bodies' scale or the "
                                        f"emitters' rate, or raise scene.max_particles"):
        validate(spec, max_particles=bodies + 1499)


def cube_obj(path: Path, half: float) -> Path:
    """A closed, outward-oriented cube mesh of side 2 * half, standing on y = 0."""
    v = [(x, y, z) for x in (-half, half) for y in (0, 2 * half) for z in (-half, half)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(f"f {a + 1} {b + 1} {c + 1}\n"
                                                                           for a, b, c in faces))
    return path


def test_boundary_samples_of_a_huge_container_are_refused_before_sampling(tmp_path):
    spec = SceneSpec.from_dict({**BASE, "container": str(cube_obj(tmp_path / "km.obj", 500.0)), "obstacles": []})
    refused_before_allocating(lambda: validate(spec),
                              r"about 5\.81e\+09 boundary particles \(surface area / particle spacing\^2\), over "
                              r"the limit of 10000000 \(scene.max_boundary_particles\).*raise "
                              r"scene.max_boundary_particles")


def test_the_boundary_estimate_is_what_sampling_returns():
    spec = SceneSpec.from_dict(BASE)
    scene_domain = spec.domain()
    estimate = scene_domain.boundary_count(spec.particle_radius)
    points, _ = scene_domain.boundary_particles(spec.particle_radius, spec.seed)
    assert 0.95 * estimate <= len(points) <= estimate
    with pytest.raises(SpecError, match=re.escape(f"about {estimate:.3g} boundary particles")):
        validate(spec, max_boundary_particles=estimate - 1)


def test_an_empty_frame_exports_to_vtk_beside_full_ones(tmp_path):
    from xml.etree import ElementTree as ET

    from pipeline.rollout.export import Exporter
    from pipeline.rollout.simulate import Frame

    def frame(k: int, n: int) -> Frame:  # an emitter that has not started yet, then one particle
        return Frame(k, k / 50, np.ones((n, 3), np.float32), np.zeros((n, 3), np.float32), np.arange(n), n,
                     np.zeros(0, np.int64), 0.0)

    exporter = Exporter(tmp_path, ["vtk"])
    for k, n in enumerate([0, 0, 1]):
        exporter.add(frame(k, n))
    exporter.close()
    piece = ET.parse(tmp_path / "vtk" / "frame_00000.vtu").getroot().find("UnstructuredGrid/Piece")
    assert piece.get("NumberOfPoints") == "0"
    assert [a.get("Name") for a in piece.find("PointData")] == ["velocity", "speed", "id"]
    listed = [d.get("file") for d in ET.parse(tmp_path / "rollout.pvd").getroot().find("Collection")]
    assert listed == [f"vtk/frame_0000{k}.vtu" for k in range(3)]


# -- rollout options, suites and model files ----------------------------------------------------------------

@pytest.mark.parametrize("value", ["[nan]", "[inf]", "[0.01,-inf]", "[-0.1]"])
def test_rollout_viscosity_must_be_finite_and_non_negative(value):
    with pytest.raises(ConfigError, match="rollout.viscosity=.* must be a finite number >= 0"):
        config.validate(composed("rollout", f"rollout.viscosity={value}"))


def test_a_suite_name_that_climbs_out_is_refused():
    with pytest.raises(ConfigError, match="rollout.suite.name '../../../escaped' is not a safe name"):
        config.validate(composed("rollout", "+suite=smoke", "rollout.suite.name=../../../escaped"))


def test_every_suite_scene_and_the_device_are_checked_before_the_model_or_any_rollout(monkeypatch):
    from pipeline.rollout import stage

    monkeypatch.setattr(stage, "load_model", lambda *a: pytest.fail("the model was loaded"))
    monkeypatch.setattr(stage.stability, "run_suite", lambda *a: pytest.fail("the suite ran"))
    suite = ["+suite=smoke", "rollout.suite.scenes=[particle_pair,no_such_scene]", "rollout.suite.at_rest=[]",
             "rollout.suite.twins=[]"]
    with pytest.raises(UserInputError, match="rollout.scene=no_such_scene: neither a file nor a preset"):
        stage.run(composed("rollout", *suite))
    with pytest.raises(ConfigError, match="rollout.device='cuda:7'"):
        stage.run(composed("rollout", *suite, "rollout.device=cuda:7"))


def test_a_suite_scene_over_the_particle_limit_is_refused_before_the_first_rolls_out(monkeypatch):
    from pipeline.rollout import stability

    cfg = composed("rollout", "+suite=smoke", "rollout.suite.scenes=[particle_pair,emitter_obstacle]",
                   "rollout.suite.at_rest=[]", "rollout.suite.twins=[]", "scene.max_particles=1000")
    with pytest.raises(SpecError, match="emitter_obstacle: emitter 0 .* limit of 1000 .scene.max_particles"):
        stability.suite_specs(cfg)


@pytest.fixture(scope="module")
def dlf_weights():
    return to_dlf(CConvNet().state_dict())


def test_reference_weights_with_a_nan_are_refused_as_checkpoints_are(tmp_path, dlf_weights):
    bad = dict(dlf_weights)
    bad["conv1.kernel"] = bad["conv1.kernel"].clone()
    bad["conv1.kernel"].view(-1)[7] = math.nan
    torch.save(bad, tmp_path / "nan.pt")
    with pytest.raises(checkpoint.CheckpointError, match=r"nan.pt: non-finite weights in conv1.kernel \(the file "
                                                         r"is damaged: fetch the reference's weights again\)"):
        checkpoint.published_model(tmp_path / "nan.pt")


def test_reference_weights_holding_a_string_are_refused(tmp_path, dlf_weights):
    torch.save({**dlf_weights, "conv1.bias": "zeros"}, tmp_path / "text.pt")
    with pytest.raises(WeightsError, match=r"text.pt: not a DLF weights file: conv1.bias \(str\) is not a tensor"):
        checkpoint.published_model(tmp_path / "text.pt")


# -- estimate -----------------------------------------------------------------------------------------------

def tiny_store(path: Path, frames: int, scene_ids=("viscous-0",), split="test") -> Store:
    rng = np.random.default_rng(0)
    store = Store(path).create("tiny", 1)
    for sid in scene_ids:
        pos = rng.uniform(-0.5, 0.5, (frames, 4, 3)).astype(np.float32) + np.float32([0, 1, 0])
        arrays = {"positions": pos, "velocities": np.zeros_like(pos), "density": np.full((frames, 4), 1000, np.float32),
                  "boundary_points": np.zeros((3, 3), np.float32), "boundary_normals": np.ones((3, 3), np.float32)}
        store.write_scene(sid, split, arrays, {"fps": 50, "gravity": [0, -9.81, 0], "spec": {"particle_radius": 0.025}},
                          16)
    return store


@pytest.mark.parametrize("starts, past", [("[0,100000]", r"\[100000\]"), ("[0,10,20]", r"\[20\]")])
def test_estimate_start_frames_past_the_scene_are_refused_before_work(tmp_path, starts, past):
    from pipeline.estimate import stage

    store = tiny_store(tmp_path / "s.zarr", 16)
    cfg = composed("estimate", f"dataset.store={store.path}", f"estimate.start_frames={starts}", "estimate.steps=3")
    with pytest.raises(UserInputError, match=rf"estimate.start_frames=.*: scene viscous-0 has 16 frames, so 3 steps "
                                             rf"\(estimate.steps\) do not fit from frame\(s\) {past}; choose "
                                             rf"start frames below 13"):
        stage.observed_scenes(cfg)


def test_estimate_device_is_checked_first_naming_its_key(tmp_path, monkeypatch):
    from pipeline.estimate import stage

    monkeypatch.setattr(stage, "observed_scenes", lambda *a: pytest.fail("the store was read"))
    with pytest.raises(ConfigError, match="estimate.device='cuda:7'"):
        stage.run(composed("estimate", "estimate.device=cuda:7"))


# -- HDF5 import and export ---------------------------------------------------------------------------------

def foreign_h5(folder: Path, trajectories: list[np.ndarray], **meta) -> Path:
    """A LagrangeBench-style data set (train.h5, metadata.json) of fluid trajectories [T, N, 3] in a 3-particle
    wall."""
    folder.mkdir()
    with h5py.File(folder / "train.h5", "w") as f:
        for k, fluid in enumerate(trajectories):
            walls = np.broadcast_to(np.float32([[0, 0, 0], [1, 0, 0], [0, 0, 1]]), (len(fluid), 3, 3))
            grp = f.create_group(f"{k:05d}")
            grp.create_dataset("position", data=np.concatenate([fluid, walls], axis=1))
            grp.create_dataset("particle_type", data=np.r_[np.zeros(fluid.shape[1]), np.ones(3)].astype(np.int64))
    (folder / "metadata.json").write_text(json.dumps({"dim": 3, "dt": 0.02, "dx": 0.05, "g_ext_magnitude": 9.81,
                                                      **meta}))
    return folder


def good_trajectory(frames: int = 5, n: int = 4) -> np.ndarray:
    return np.random.default_rng(frames).uniform(0.1, 0.9, (frames, n, 3)).astype(np.float32)


@pytest.mark.parametrize("key, value, words", [
    ("dx", NAN, "dx=nan must be the particle spacing in metres, a finite number > 0"),
    ("dx", "0.05", "dx='0.05' must be"),
    ("dx", -0.05, "dx=-0.05 must be"),
    ("g_ext_magnitude", NAN, "g_ext_magnitude=nan must be a finite number"),
    ("lfcc_offset", "abc", r"lfcc_offset='abc' must be \[x, y, z\] of finite numbers"),
    ("lfcc_offset", [0, NAN, 0], "lfcc_offset=.* must be"),
])
def test_import_metadata_is_checked_before_anything_is_written(tmp_path, key, value, words):
    src = foreign_h5(tmp_path / "h5", [good_trajectory()], **{key: value})
    with pytest.raises(interchange.InterchangeError, match=f"metadata.json: {words}"):
        interchange.inspect(src)


def with_nan(position: np.ndarray, value: float = math.nan) -> np.ndarray:
    position = position.copy()
    position[2, 1, 0] = value
    return position


BAD_TRAJECTORIES = {  # edits of a trajectory's whole position [T, N fluid + 3 wall, 3]
    "one particle short": lambda pos: pos[:, 1:],
    "NaN": with_nan,
    "inf": lambda pos: with_nan(pos, math.inf),
    "empty": lambda pos: pos[:0],
    "[T, N] positions": lambda pos: pos[..., 0],
}


@pytest.mark.parametrize("case", BAD_TRAJECTORIES)
def test_a_bad_trajectory_after_the_first_leaves_the_store_as_it_was(tmp_path, case):
    from pipeline.store import stage

    store = tiny_store(tmp_path / "s.zarr", 5, ["kept-0"], split="train")
    before = store.manifest()
    src = foreign_h5(tmp_path / "h5", [good_trajectory(), good_trajectory()])
    with h5py.File(src / "train.h5", "a") as f:
        position = f["00001/position"][...]
        del f["00001/position"]
        f["00001"].create_dataset("position", data=BAD_TRAJECTORIES[case](position))
    cfg = composed("data", f"dataset.interchange={src}", f"dataset.store={store.path}")
    with pytest.raises(UserInputError, match="train.h5, trajectory 00001"):
        stage.import_(cfg)
    assert store.manifest() == before
    assert [p.name for p in (store.path / "scenes").iterdir() if p.is_dir()] == ["kept-0"]


def test_export_to_a_regular_file_is_refused_naming_it(tmp_path):
    store = tiny_store(tmp_path / "s.zarr", 5, split="train")
    target = tmp_path / "dataset.interchange"
    target.write_text("not a folder")
    with pytest.raises(interchange.InterchangeError, match=f"{target} is a file, not a folder: set "
                                                           f"dataset.interchange"):
        interchange.export_h5(store, target)
    assert target.read_text() == "not a folder"


def test_export_of_a_corrupted_chunk_names_the_scene_and_array(tmp_path):
    store = tiny_store(tmp_path / "s.zarr", 5, split="train")
    shard = next(p for p in (store.scene_dir("viscous-0") / "positions" / "c").rglob("*") if p.is_file())
    shard.write_bytes(b"\0" * len(shard.read_bytes()))
    with pytest.raises(StoreError, match="scene viscous-0: array 'positions' cannot be read"):
        interchange.export_h5(store, tmp_path / "out")
    assert not (tmp_path / "out" / "train.h5").exists()


def test_an_export_never_leaves_the_last_exports_files_looking_like_its_own(tmp_path):
    store = tiny_store(tmp_path / "s.zarr", 5, split="train")
    out = tmp_path / "out"
    out.mkdir()
    for name in ("valid.h5", "metadata.json", "notes.txt"):  # a last export with a valid split; the user's notes
        (out / name).write_text("last export")
    assert interchange.export_h5(store, out) == [out / "train.h5"]
    assert sorted(p.name for p in out.iterdir()) == ["metadata.json", "notes.txt", "train.h5"]
    assert json.loads((out / "metadata.json").read_text())["num_trajs_train"] == 1
    shard = next(p for p in (store.scene_dir("viscous-0") / "density" / "c").rglob("*") if p.is_file())
    shard.write_bytes(b"\0" * len(shard.read_bytes()))  # found only while the trajectory is written
    with pytest.raises(StoreError, match="scene viscous-0: array 'density' cannot be read"):
        interchange.export_h5(store, out)
    assert not (out / "metadata.json").exists()  # visibly incomplete: LagrangeBench cannot load it


# -- reports, bench, a full disk ----------------------------------------------------------------------------

def test_a_misspelt_sweep_override_is_refused_before_the_first_simulation(tmp_path, monkeypatch):
    from pipeline.report import sweep

    store = tiny_store(tmp_path / "s.zarr", 5)
    spec = SceneSpec.from_dict(preset("drop_box"))
    monkeypatch.setattr(sweep, "sweep_scenes", lambda cfg, store: ([spec], {}))
    monkeypatch.setattr(sweep, "simulate", lambda *a: pytest.fail("a simulation ran"))
    cfg = composed("report", "+sweep=smoke", '+report.sweep.learned.bad=["train.iteratons=5"]',
                   f"dataset.store={store.path}", f"paths.root={tmp_path / 'out'}")
    with pytest.raises(ConfigError, match=r"report.sweep.learned.bad=\['train.iteratons=5'\]: `lfcc train` refuses "
                                          r"it: .*iteratons"):
        sweep.run_sweep(cfg, None)


def test_a_truncated_points_file_is_named_with_how_to_rebuild_it(tmp_path):
    from pipeline.report import sweep

    (tmp_path / "smoke").mkdir()
    (tmp_path / "smoke" / "points.json").write_text('{"sweep": "smoke", "points": [{"kind"')
    with pytest.raises(UserInputError, match=r"smoke/points.json cannot be read as JSON .*: rerun `lfcc report "
                                             r"\+sweep=...` with this sweep \(smoke\)"):
        sweep.render(tmp_path / "smoke")


def test_bench_sizes_are_bounded():
    with pytest.raises(ConfigError, match=r"bench.sizes=\[2000000000\]: \[2000000000\] above the limit of 1000000 "
                                          r"particles \(bench.max_particles\)"):
        config.validate(composed("bench", "bench.sizes=[2000000000]"))
    config.validate(composed("bench", "bench.sizes=[2000000000]", "bench.max_particles=2000000000"))


def write_a_summary(cfg):
    """A stage that writes one file (cli._run_task runs it as it runs a real one)."""
    from pipeline.paths import atomic_write_text

    atomic_write_text(Path(cfg.paths.root) / "summary.json", "{}")


def test_a_full_disk_is_the_users_error_naming_the_path_and_free_space(tmp_path, monkeypatch, capsys):
    def no_space(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", no_space)
    cfg = composed("bench", f"paths.root={tmp_path}")
    with pytest.raises(SystemExit) as exit_:
        cli._run_task("bench", cli.Stage("bench", f"{__name__}:write_a_summary", ""), cfg)
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 1 and len(err.splitlines()) == 1
    assert err.startswith(f"lfcc bench: no space left on the device writing {tmp_path}/.summary.")
    assert " GiB free there): free some space, or set paths.root" in err and "internal" not in err


# -- outputs that look complete and are not; one run per output folder --------------------------------------

def test_a_failed_run_leaves_the_last_output_as_it_was_and_a_killed_ones_is_cleared(tmp_path):
    from pipeline.paths import fresh_folder

    final = tmp_path / "out" / "scene"
    final.mkdir(parents=True)
    (final / "summary.json").write_text("last run")
    (final.with_name(".scene.new") / "ply").mkdir(parents=True)  # a killed run's frames
    with pytest.raises(RuntimeError), fresh_folder(final, tmp_path / "out") as new:
        assert list(new.iterdir()) == []  # the killed run's frames are gone
        (new / "frame_00000.ply").write_text("partial")
        raise RuntimeError("the run failed")
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["scene"]
    assert [p.name for p in final.iterdir()] == ["summary.json"] and (final / "summary.json").read_text() == "last run"
    with fresh_folder(final, tmp_path / "out") as new:
        (new / "summary.json").write_text("this run")
    assert [p.name for p in final.iterdir()] == ["summary.json"] and (final / "summary.json").read_text() == "this run"


def rollout_args(weights: Path, frames: int) -> list[str]:
    return ["rollout", f"rollout.checkpoint=dlf:{weights}", "rollout.scene=drop_box", f"rollout.frames={frames}",
            "rollout.export=[ply]", "rollout.boundary_guard=true", "tracking=off"]


@pytest.mark.slow
def test_a_killed_or_shorter_rerun_never_leaves_old_frames_beside_a_new_summary_and_one_run_at_a_time(tmp_path):
    import signal
    import subprocess
    import time

    from conftest import LFCC, run_lfcc

    weights = tmp_path / "zero.pt"  # the network adds nothing: gravity, the guard keeps the fluid in the box
    torch.save(to_dlf({k: torch.zeros_like(v) for k, v in CConvNet().state_dict().items()}), weights)
    root = tmp_path / "out"
    out = root / "rollouts" / checkpoint.PUBLISHED_LABEL / "drop_box"

    def steps_and_frames() -> tuple[int, int]:
        return (json.loads((out / "summary.json").read_text())["meta"]["steps"],
                len(list((out / "ply").glob("*.ply"))))

    r = run_lfcc(*rollout_args(weights, 10), root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    assert steps_and_frames() == (10, 11)
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"LFCC_ROOT": str(root)}
    long_run = subprocess.Popen([LFCC, *rollout_args(weights, 5000)], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    try:
        started = time.monotonic()
        while len(list(out.with_name(".drop_box.new").glob("ply/*.ply"))) < 5:
            assert long_run.poll() is None and time.monotonic() - started < 300, "the long run did not get going"
            time.sleep(0.5)
        second = run_lfcc(*rollout_args(weights, 3), root=root)
        assert second.returncode == 4 and f"in use by pid {long_run.pid}" in second.stderr, second.stderr[-3000:]
        assert f"rollout folder {out} is in use" in second.stderr and len(second.stderr.strip().splitlines()) == 1
    finally:
        long_run.send_signal(signal.SIGTERM)
        long_run.wait()
    assert steps_and_frames() == (10, 11)  # the killed run's frames stayed out of the finished run's folder
    r = run_lfcc(*rollout_args(weights, 3), root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    assert steps_and_frames() == (3, 4)  # a shorter rerun: its own frames only
    assert sorted(p.name for p in out.parent.iterdir()) == [".drop_box.lock", "drop_box"]


HOLD = """import sys, time
from pathlib import Path
from pipeline import locks
with locks.exclusive(Path(sys.argv[1]), "test", name=sys.argv[2]):
    print("held", flush=True)
    time.sleep(300)
"""


@pytest.fixture
def holder():
    """Another process holding a lock (folder, lock file name), as a running stage would."""
    import subprocess
    import sys

    procs = []

    def hold(folder: Path, name: str) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), name], stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == "held"
        return proc

    yield hold
    for proc in procs:
        proc.kill()
        proc.wait()


def test_estimate_report_and_export_refuse_a_folder_another_run_writes(tmp_path, monkeypatch, holder):
    from types import SimpleNamespace

    from pipeline.errors import InUseError
    from pipeline.estimate import stage as estimate_stage
    from pipeline.report import stage as report_stage
    from pipeline.store import stage as store_stage

    root = tmp_path / "out"
    proc = holder(root / "interchange", ".tiny.lock")
    cfg = composed("data", f"paths.root={root}", f"dataset.interchange={root / 'interchange' / 'tiny'}", "tracking=off")
    with pytest.raises(InUseError, match=f"export folder .*interchange/tiny is in use by pid {proc.pid}"):
        store_stage.export(cfg)
    proc = holder(root / "reports", ".lfcc.lock")
    with pytest.raises(InUseError, match=f"reports folder .*reports is in use by pid {proc.pid}"):
        report_stage.run(composed("report", f"paths.root={root}", "tracking=off"))
    proc = holder(root / "estimates" / "m", ".tiny-v1.lock")
    model = SimpleNamespace(net=torch.nn.Linear(1, 1), label="m", iteration=0, run_id=None, title="m")
    monkeypatch.setattr(estimate_stage, "observed_scenes", lambda cfg: (SimpleNamespace(label="tiny-v1"), ["s"]))
    monkeypatch.setattr(estimate_stage, "load_model", lambda cfg, ref: (model, "m.pt"))
    monkeypatch.setattr(estimate_stage, "check_model", lambda tm: None)
    monkeypatch.setattr(estimate_stage, "estimate_scene", lambda *a: pytest.fail("an estimate ran"))
    with pytest.raises(InUseError, match=f"estimate folder .*estimates/m/tiny-v1 is in use by pid {proc.pid}"):
        estimate_stage.run(composed("estimate", f"paths.root={root}", "tracking=off"))
