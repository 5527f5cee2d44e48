"""LagrangeBench interchange: what its loader and case setup read, and data sets written as its generator does."""
import json
import stat

import h5py
import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from conftest import read_array, run_lfcc
from pipeline.evaluate import protocol
from pipeline.store.scene import load_scene
from pipeline.store import interchange
from pipeline.store.dataset import Clip, ClipDataset
from pipeline.store.verify import verify_store
from pipeline.store.zarr_store import Store

# every metadata.json key LagrangeBench 0.0.1 / 0.2.0 reads: data/data.py (H5Dataset), data/utils.py
# (get_dataset_stats), case_setup/case.py, evaluate/metrics.py, the runner / experiments/utils.py
LAGRANGEBENCH_KEYS = {"vel_mean", "vel_std", "acc_mean", "acc_std", "default_connectivity_radius",
                      "num_particles_max", "periodic_boundary_conditions", "bounds", "dim", "dt", "write_every", "dx",
                      "sequence_length_train", "sequence_length_test"}


def generator_statistics(folder):
    """vel/acc mean and std as LagrangeBench's gen_dataset.py compute_statistics_h5 defines them (no PBC)."""
    def fluid_trajectories():
        for split in ("train", "valid", "test"):
            with h5py.File(folder / f"{split}.h5", "r") as f:
                for grp in f.values():
                    yield grp["position"][...][:, grp["particle_type"][...] == 0]

    vels = [np.diff(r.astype(np.float64), axis=0) for r in fluid_trajectories()]
    vel_mean = np.stack([v.mean((0, 1)) for v in vels]).mean(0)
    acc_mean = np.stack([np.diff(v, axis=0).mean((0, 1)) for v in vels]).mean(0)
    vel_std = np.stack([np.square(v - vel_mean).mean((0, 1)) for v in vels]).mean(0) ** 0.5
    acc_std = np.stack([np.square(np.diff(v, axis=0) - acc_mean).mean((0, 1)) for v in vels]).mean(0) ** 0.5
    return {"vel_mean": vel_mean, "vel_std": np.where(vel_std < 1e-7, 1, vel_std), "acc_mean": acc_mean,
            "acc_std": np.where(acc_std < 1e-7, 1, acc_std)}


def h5_contents(folder) -> dict:
    """Every dataset and attribute of an export, and its metadata.json text."""
    out = {"metadata.json": (folder / "metadata.json").read_text()}
    for path in sorted(folder.glob("*.h5")):
        with h5py.File(path, "r") as f:
            for name, grp in f.items():
                out |= {f"{path.name}/{name}/{k}": v[...].tobytes() + str(v.dtype).encode() for k, v in grp.items()}
                out |= {f"{path.name}/{name}@{k}": str(v) for k, v in grp.attrs.items()}
    return out


@pytest.fixture(scope="module")
def exported(tiny_data, tmp_path_factory):
    """The tiny store exported as it is, and padded with the walls thinned: {(pad, walls): folder}."""
    _, store = tiny_data
    base = tmp_path_factory.mktemp("export")
    out = {}
    for pad, walls in ((False, "all"), (True, "reachable")):
        out[pad, walls] = base / f"{pad}-{walls}"
        interchange.export_h5(store, out[pad, walls], pad=pad, walls=walls)
    return out


def test_export_metadata_is_what_lagrangebench_reads(tiny_data, exported):
    _, store = tiny_data
    folder = exported[False, "all"]
    meta = json.loads((folder / "metadata.json").read_text())
    assert LAGRANGEBENCH_KEYS <= set(meta)
    expected = generator_statistics(folder)
    for key, value in expected.items():
        np.testing.assert_allclose(meta[key], value, rtol=1e-7, atol=1e-12, err_msg=key)
    dx = 2 * store.open_scene(store.scenes()[0]).attrs["spec"]["particle_radius"]
    assert meta["dx"] == dx and meta["dim"] == 3 and meta["periodic_boundary_conditions"] == [False] * 3
    assert meta["default_connectivity_radius"] == float(np.format_float_positional(
        1.45 * dx, precision=2, unique=False, fractional=False, trim="k"))  # the generator's rounding
    assert meta["dt"] * meta["write_every"] == pytest.approx(1 / 50)
    assert meta["sequence_length_train"] == meta["sequence_length_test"] == 10  # 11 frames, GNS convention
    for path in [folder / "metadata.json", *folder.glob("*.h5")]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path


@pytest.mark.parametrize("layout", [(False, "all"), (True, "reachable")])
def test_bounds_hold_every_particle_and_counts_fit(exported, layout):
    folder = exported[layout]
    meta = json.loads((folder / "metadata.json").read_text())
    bounds = np.array(meta["bounds"])
    assert (bounds[:, 0] == 0).all()
    for split in ("train", "valid", "test"):
        with h5py.File(folder / f"{split}.h5", "r") as f:
            counts = {grp["position"].shape[1] for grp in f.values()}
            assert max(counts) <= meta["num_particles_max"]
            if layout[0]:
                assert counts == {meta["num_particles_max"]}  # one particle count in every split
            for grp in f.values():
                pos, types = grp["position"][...], grp["particle_type"][...]
                assert (pos >= bounds[:, 0]).all() and (pos < bounds[:, 1]).all()
                assert (np.diff(types[types != -1]) >= 0).all()  # fluid, then walls
                if (types == -1).any():  # padding: last, static, and nobody's neighbour (pads included)
                    assert (types[np.argmax(types == -1):] == -1).all()
                    pads = pos[:, types == -1]
                    assert (pads == pads[0]).all()
                    nearest, _ = cKDTree(pos[-1]).query(pads[-1], k=2)
                    assert nearest[:, 1].min() > meta["default_connectivity_radius"]


def test_thinned_walls_are_the_band_the_fluid_reaches(tiny_data, exported):
    _, store = tiny_data
    radius = json.loads((exported[True, "reachable"] / "metadata.json").read_text())["default_connectivity_radius"]
    with h5py.File(exported[True, "reachable"] / "train.h5", "r") as f:
        grp = f["00000"]
        sid = grp.attrs["lfcc_scene_id"]
        kept = grp["lfcc_boundary_points"][...]
    fluid = read_array(store, sid, "positions").reshape(-1, 3)
    walls = read_array(store, sid, "boundary_points")
    near = np.linalg.norm(walls[:, None] - fluid[None], axis=-1).min(1) <= radius
    assert 0 < len(kept) < len(walls) / 10
    np.testing.assert_array_equal(kept, walls[near])


@pytest.mark.parametrize("layout", [(False, "all"), (True, "reachable")])
def test_export_import_export_is_identical(tmp_path, exported, layout):
    back = Store(tmp_path / "back.zarr").create("back", 1)
    assert len(interchange.import_h5(interchange.inspect(exported[layout]), back, 16)) == 4
    assert verify_store(back)[0] == []
    interchange.export_h5(back, tmp_path / "again", pad=layout[0], walls=layout[1])
    first, second = h5_contents(exported[layout]), h5_contents(tmp_path / "again")
    assert first.keys() == second.keys()
    assert [k for k in first if first[k] != second[k]] == []


def test_import_without_lfcc_extras_undoes_the_offset(tiny_data, exported, tmp_path):
    """A LagrangeBench user's copy (positions only): lfcc's offset is undone, velocities are differences."""
    _, store = tiny_data
    folder = tmp_path / "plain"
    folder.mkdir()
    (folder / "metadata.json").write_text((exported[False, "all"] / "metadata.json").read_text())
    for split in ("train", "valid", "test"):
        with h5py.File(exported[False, "all"] / f"{split}.h5", "r") as src, h5py.File(folder / f"{split}.h5",
                                                                                       "w") as dst:
            for name, grp in src.items():
                for key in ("position", "particle_type"):
                    dst.create_dataset(f"{name}/{key}", data=grp[key][...])
    back = Store(tmp_path / "back.zarr").create("back", 1)
    interchange.import_h5(interchange.inspect(folder), back, 16)
    train = back.scenes("train")
    original = store.scenes("train")
    assert len(train) == len(original)
    for mine, theirs in zip(train, original):
        pos = read_array(back, mine, "positions")
        np.testing.assert_allclose(pos, read_array(store, theirs, "positions"), atol=1e-6)
        np.testing.assert_allclose(read_array(back, mine, "boundary_points"), read_array(store, theirs, "boundary_points"),
                                   atol=1e-6)
        np.testing.assert_allclose(read_array(back, mine, "velocities")[1:], np.diff(pos, axis=0) * 50, rtol=1e-5, atol=1e-4)
        assert back.open_scene(mine).attrs["missing"] == ["density", "boundary_normals"]


# a LagrangeBench-style 3D data set, as its generator writes one: fluid in a box of static walls moving
# at a constant velocity, dt 1 ms, a frame every 50 solver steps (20 Hz), no gravity
DX, DT_SOLVER, WRITE_EVERY, FRAMES = 0.05, 0.001, 50, 8
VELOCITY = np.array([0.1, 0.0, 0.05])


def lagrangebench_trajectory(seed: int, lid: bool) -> tuple[np.ndarray, np.ndarray]:
    g = np.arange(0.0, 0.6 + 1e-9, DX)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    grid = np.stack([X, Y, Z], -1).reshape(-1, 3)
    shell = ((grid == 0) | (grid > 0.6 - 1e-9)).any(1)
    walls, lid_mask = grid[shell], grid[shell][:, 1] > 0.6 - 1e-9
    fluid = np.random.default_rng(seed).uniform(0.15, 0.3, (60, 3))
    t = np.arange(FRAMES)[:, None, None] * DT_SOLVER * WRITE_EVERY
    fluid_t = fluid[None] + t * VELOCITY
    types = np.r_[np.zeros(len(fluid)), np.where(lid_mask & lid, 2, 1)].astype(np.int64)
    pos = np.concatenate([fluid_t, np.broadcast_to(walls, (FRAMES,) + walls.shape)], axis=1)
    return pos.astype(np.float32), types


def write_lagrangebench(folder, lid: bool = False, periodic: bool = False):
    folder.mkdir(parents=True)
    for k, split in enumerate(("train", "valid", "test")):
        with h5py.File(folder / f"{split}.h5", "w") as f:
            for j in range(2 if split == "train" else 1):
                pos, types = lagrangebench_trajectory(10 * k + j, lid)
                f.create_dataset(f"{j:05d}/particle_type", data=types)
                f.create_dataset(f"{j:05d}/position", data=pos, dtype=np.float32, compression="gzip")
    meta = {"case": "LDC", "solver": "SPH", "dim": 3, "dx": DX, "dt": DT_SOLVER, "write_every": WRITE_EVERY,
            "g_ext_magnitude": 0.0, "periodic_boundary_conditions": [False, False, periodic],
            "bounds": [[0.0, 0.6], [0.0, 0.6], [0.0, 0.6]], "default_connectivity_radius": 0.072,
            "num_particles_max": 403, "sequence_length_train": FRAMES - 1, "sequence_length_test": FRAMES - 1}
    (folder / "metadata.json").write_text(json.dumps(meta))
    return folder


def test_import_of_a_lagrangebench_data_set(tmp_path, capsys):
    src = interchange.inspect(write_lagrangebench(tmp_path / "3D_LDC"))
    assert src.fps == 20.0 and src.gravity == (0.0, 0.0, 0.0)
    store = Store(tmp_path / "ldc.zarr").create("ldc", 1)
    assert len(interchange.import_h5(src, store, 16)) == 4
    assert "frame rate 20 Hz, not 50 Hz" in capsys.readouterr().err
    assert verify_store(store)[0] == []
    sid = store.scenes("train")[0]
    attrs = store.open_scene(sid).attrs
    assert attrs["fps"] == 20.0 and attrs["spec"]["particle_radius"] == DX / 2
    assert attrs["spec"]["container"] == "imported" and len(attrs["step_mismatch"]) == 2
    np.testing.assert_allclose(read_array(store, sid, "velocities"), np.broadcast_to(VELOCITY, (FRAMES, 60, 3)), atol=1e-5)
    assert read_array(store, sid, "boundary_points").shape == (len(lagrangebench_trajectory(0, False)[1]) - 60, 3)
    # train and eval step with the data set's 20 Hz and zero gravity: the gravity-only baseline is exact here
    clip = ClipDataset(store.path, "train", shuffle_buffer=1).sample(Clip(sid, 0), angle=1.0)
    assert clip["dt"] == 1 / 20 and clip["gravity"].tolist() == [0, 0, 0]
    scene = load_scene(store, sid, "cpu")
    pos, vel = protocol.GravityOnly(scene, "cpu")(*scene.state(0, "cpu"))
    np.testing.assert_allclose(pos.numpy(), scene.positions[1], atol=1e-6)
    assert torch.allclose(vel, torch.from_numpy(scene.velocities[1]), atol=1e-4)


@pytest.mark.parametrize("lid, periodic, message", [(True, False, "moving-wall particles (type 2"),
                                                    (False, True, "periodic boundaries")])
def test_moving_lids_and_periodic_boundaries_are_refused(tmp_path, lid, periodic, message):
    folder = write_lagrangebench(tmp_path / "3D_LDC", lid=lid, periodic=periodic)
    r = run_lfcc("data", "import", f"dataset.interchange={folder}", f"dataset.store={tmp_path / 'ldc.zarr'}",
                 root=tmp_path / "out")
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not (tmp_path / "ldc.zarr").exists()  # refused before anything was written


def test_verify_names_what_train_and_eval_cannot_read(tmp_path):
    store = Store(tmp_path / "s.zarr").create("s", 1)
    arrays = {"positions": np.zeros((4, 2, 3)), "velocities": np.zeros((4, 2, 3)), "density": np.zeros((4, 2)),
              "boundary_points": np.ones((3, 3)), "boundary_normals": np.ones((3, 3))}
    store.write_scene("no-spec", "train", arrays, {"fps": 50}, 4)
    store.write_scene("no-gravity", "train", arrays, {"fps": 50, "spec": {"container": "box", "particle_radius": 0.025,
                                                                           "duration": 0.06, "fps": 50}}, 4)
    problems = verify_store(store)[0]
    assert any("no-spec" in p and "no scene spec" in p for p in problems)
    assert any("no-gravity" in p and "no fps or gravity" in p for p in problems)


@pytest.mark.slow  # four lfcc commands: about a minute and a half on a loaded 2-core machine
def test_train_and_eval_run_on_an_imported_data_set(tmp_path):
    folder = write_lagrangebench(tmp_path / "3D_LDC")
    common = [f"dataset.store={tmp_path / 'ldc.zarr'}", "dataset.name=ldc"]
    r = run_lfcc("data", "import", f"dataset.interchange={folder}", *common, root=tmp_path / "out")
    assert r.returncode == 0, r.stderr
    r = run_lfcc("data", "verify", *common, root=tmp_path / "out")
    assert r.returncode == 0, r.stderr
    r = run_lfcc("train", *common, "train.iterations=2", "train.batch_size=1", "train.shuffle_buffer=4",
                 "train.validate_every=100", root=tmp_path / "out")
    assert r.returncode == 0, r.stderr[-3000:]
    r = run_lfcc("eval", *common, "eval.timing_repeats=2", root=tmp_path / "out")
    assert r.returncode == 0, r.stderr[-3000:]


# -- LagrangeBench 0.0.1 on its own defaults (issue 32) -----------------------------------------------------------
# What its code needs of a data set (lagrangebench/data/data.py, case_setup/, train/trainer.py at tag 0.0.1):
# H5Dataset reads the sequence length of group "00000" and slices `position` [T, N, dim] as float32 and
# `particle_type` [N] as int64 (NodeType, -1 the pad); jaxmd_vmap batches samples of one split with vmap and its
# trainer reuses the training split's neighbour list on the validation split, so every trajectory of every split
# must hold the same N; the case setup reads bounds, radius, statistics and num_particles_max from metadata.json.
LAGRANGEBENCH_INTS = ("dim", "write_every", "num_particles_max", "sequence_length_train", "sequence_length_test")
LAGRANGEBENCH_FLOATS = ("dt", "dx", "default_connectivity_radius")


@pytest.fixture(scope="module")
def default_export(tiny_data, tmp_path_factory):
    """`lfcc data export` with every default, as a LagrangeBench user runs it: (folder, its stdout)."""
    root, store = tiny_data
    folder = tmp_path_factory.mktemp("lb") / "export"
    r = run_lfcc("data", "export", f"dataset.store={store.path}", f"dataset.interchange={folder}", root=root)
    assert r.returncode == 0, r.stderr[-2000:]
    return folder, r.stdout


def test_default_export_has_the_shapes_and_dtypes_lagrangebench_batches(tiny_data, default_export):
    _, store = tiny_data
    folder, _ = default_export
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["lfcc_pad"] is True and meta["lfcc_walls"] == "reachable"
    for key in LAGRANGEBENCH_INTS:
        assert type(meta[key]) is int, key
    for key in LAGRANGEBENCH_FLOATS:
        assert type(meta[key]) is float, key
    for key in ("vel_mean", "vel_std", "acc_mean", "acc_std"):
        assert len(meta[key]) == 3 and all(type(v) is float for v in meta[key]), key
    assert all(type(lo) is float and type(hi) is float and lo < hi for lo, hi in meta["bounds"])
    counts, walls = set(), 0
    for split in ("train", "valid", "test"):
        with h5py.File(folder / f"{split}.h5", "r") as f:
            assert "00000" in f  # H5Dataset reads the split's sequence length there
            frames = f["00000/position"].shape[0]
            for grp in f.values():
                pos, types = grp["position"], grp["particle_type"]
                assert pos.dtype == np.float32 and pos.ndim == 3 and pos.shape[0] == frames and pos.shape[2] == 3
                assert types.dtype == np.int64 and types.shape == pos.shape[1:2]
                assert set(np.unique(types[...]).tolist()) <= {-1, 0, 1}
                counts.add(pos.shape[1])
                walls += int((types[...] == 1).sum())
    assert counts == {meta["num_particles_max"]}  # one particle count in every file: jaxmd_vmap batches them
    assert meta["lfcc_walls_kept"] == walls
    assert meta["lfcc_walls_total"] == sum(len(read_array(store, sid, "boundary_points")) for sid in store.scenes())
    assert 0 < walls < meta["lfcc_walls_total"]


def test_default_export_writes_lagrangebench_configs_for_the_data_set(default_export):
    from omegaconf import OmegaConf

    folder, stdout = default_export
    meta = json.loads((folder / "metadata.json").read_text())
    full = OmegaConf.load(folder / "lagrangebench.yaml")
    quick = OmegaConf.load(folder / "lagrangebench_quick.yaml")
    assert "lagrangebench.yaml" in stdout and "lagrangebench_quick.yaml" in stdout
    for config in (full, quick):
        assert config.extends == "defaults.yaml" and config.mode == "train" and config.model == "gns"
        assert config.data_dir == str(folder.resolve())
        # its trainer asserts eval_n_trajs <= the validation trajectories; defaults.yaml says 5
        assert 1 <= config.eval_n_trajs <= meta["num_trajs_valid"]
        assert config.neighbor_list_backend == "jaxmd_vmap" and config.f64 is True
        assert set(config.metrics) <= {"mse", "mae", "sinkhorn", "e_kin"}
    assert "step_max" not in full  # LagrangeBench's own schedule
    assert 0 < quick.eval_steps < quick.step_max == interchange.QUICK_STEPS  # it validates at step % eval_steps
    assert "matscipy" in (folder / "lagrangebench.yaml").read_text()  # the setting known to fail is named


def test_reimport_of_a_wall_trimmed_export_is_warned_of(default_export, tmp_path, capsys):
    folder, _ = default_export
    meta = json.loads((folder / "metadata.json").read_text())
    back = Store(tmp_path / "back.zarr").create("back", 1)
    interchange.import_h5(interchange.inspect(folder), back, 16)
    err = capsys.readouterr().err
    assert f"{meta['lfcc_walls_kept']:,} of {meta['lfcc_walls_total']:,} wall particles" in err
    assert "dataset.export_walls=all" in err


def test_dim_given_as_a_string_is_named_as_a_type_error(tmp_path):
    folder = write_lagrangebench(tmp_path / "3D_LDC")
    meta = json.loads((folder / "metadata.json").read_text())
    (folder / "metadata.json").write_text(json.dumps(meta | {"dim": "3"}))
    r = run_lfcc("data", "import", f"dataset.interchange={folder}", f"dataset.store={tmp_path / 'ldc.zarr'}",
                 root=tmp_path / "out")
    assert r.returncode == 2, r.stderr
    assert "dim='3' is a str" in r.stderr and "without quotes" in r.stderr and "3D one" not in r.stderr
    assert not (tmp_path / "ldc.zarr").exists()


def test_import_into_a_store_that_holds_scenes_is_refused_unless_replace(tmp_path):
    folder = write_lagrangebench(tmp_path / "3D_LDC")
    common = [f"dataset.interchange={folder}", f"dataset.store={tmp_path / 'ldc.zarr'}", "dataset.name=ldc"]
    old = Store(tmp_path / "ldc.zarr").create("old", 1)
    arrays = {"positions": np.zeros((4, 2, 3)), "velocities": np.zeros((4, 2, 3)), "density": np.zeros((4, 2)),
              "boundary_points": np.ones((3, 3)), "boundary_normals": np.ones((3, 3))}
    old.write_scene("old-0", "train", arrays, {"fps": 50}, 4)
    before = old.manifest()
    r = run_lfcc("data", "import", *common, root=tmp_path / "out")
    assert r.returncode == 2 and "already holds 1 scenes" in r.stderr and "dataset.replace=true" in r.stderr, r.stderr
    assert len([line for line in r.stderr.splitlines() if line.startswith("lfcc ")]) == 1  # one line of lfcc's
    assert old.manifest() == before  # nothing mixed in
    r = run_lfcc("data", "import", *common, "dataset.replace=true", root=tmp_path / "out")
    assert r.returncode == 0, r.stderr
    replaced = Store(tmp_path / "ldc.zarr")
    assert len(replaced.scenes()) == 4 and "old-0" not in replaced.manifest()["scenes"]
    assert not replaced.scene_dir("old-0").exists() and replaced.label == "ldc-v1"
    assert verify_store(replaced)[0] == []


def test_training_with_another_particle_radius_than_the_data_is_refused(tmp_path):
    folder = write_lagrangebench(tmp_path / "3D_LDC")
    meta = json.loads((folder / "metadata.json").read_text())
    (folder / "metadata.json").write_text(json.dumps(meta | {"dx": 0.04}))  # radius 0.02, not the model's 0.025
    common = [f"dataset.store={tmp_path / 'ldc.zarr'}", "dataset.name=ldc"]
    assert run_lfcc("data", "import", f"dataset.interchange={folder}", *common, root=tmp_path / "out").returncode == 0
    r = run_lfcc("train", *common, "train.iterations=1", root=tmp_path / "out")
    assert r.returncode == 2 and "set model.particle_radius=0.02" in r.stderr, r.stderr
    assert not list((tmp_path / "out").rglob("last.pt"))
