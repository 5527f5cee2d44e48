"""HDF5 import and export (pipeline/store/interchange.py, `lfcc data import|export`): every file, setting and
trajectory checked, an import all or nothing, an export never looking complete when it is not, one export per
folder."""
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import ESCAPE, assert_intact, composed, tiny_arrays, tiny_store
from pipeline.errors import InUseError, UserInputError
from pipeline.store import interchange
from pipeline.store.zarr_store import Store, StoreError

NAN = math.nan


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


def _h5(tmp_path: Path, store: Store) -> Path:
    src = tmp_path / "h5"
    interchange.export_h5(store, src)
    for split in ("valid", "test"):
        (src / f"{split}.h5").unlink()
    return src


def _edit_trajectory(path: Path, edit) -> None:
    with h5py.File(path, "r+") as f:
        edit(f["00000"])


def _replace(grp, name, data) -> None:
    del grp[name]
    grp.create_dataset(name, data=data)


def _foreign(grp) -> None:
    """Make an lfcc-written trajectory read as another project's (positions only)."""
    for name in [n for n in grp if n.startswith("lfcc_")]:
        del grp[name]
    del grp.attrs["lfcc_attrs"]


IMPORT_CASES = {  # the datasets import reads: lfcc's own (a round trip) or LagrangeBench's position
    "nan position": (lambda g: _replace(g, "lfcc_position", np.where(
        np.arange(g["lfcc_position"].shape[1])[None, :, None] == 0, np.nan, g["lfcc_position"][...])), "non-finite"),
    "inf velocity": (lambda g: _replace(g, "lfcc_velocity", g["lfcc_velocity"][...] * np.inf), "non-finite"),
    "2-d positions": (lambda g: _replace(g, "lfcc_position", g["lfcc_position"][..., :2]), "positions has shape"),
    "short density": (lambda g: _replace(g, "lfcc_density", g["lfcc_density"][1:]), "density has shape"),
    "no particle_type": (lambda g: g.__delitem__("particle_type"), "no dataset 'particle_type'"),
    "unknown particle type": (lambda g: _replace(g, "particle_type", g["particle_type"][...] + 5), "particle type"),
    "huge claimed size": (lambda g: (g.__delitem__("lfcc_density"),
                                     g.create_dataset("lfcc_density", shape=(10**7, 10**6), dtype="f4",
                                                      chunks=(1, 1000))), "claims shape"),
    "foreign nan position": (lambda g: (_foreign(g), _replace(g, "position", g["position"][...] * np.nan)),
                             "non-finite"),
    "foreign 2-d positions": (lambda g: (_foreign(g), _replace(g, "position", g["position"][..., :2])),
                              "position has shape"),
}


@pytest.mark.parametrize("case", sorted(IMPORT_CASES))
def test_import_rejects_bad_trajectories(tiny_data, tmp_path, case):
    root, store = tiny_data
    src = _h5(tmp_path, store)
    edit, words = IMPORT_CASES[case]
    _edit_trajectory(src / "train.h5", edit)
    target = Store(tmp_path / "imported.zarr").create("imported", 1)
    with pytest.raises(UserInputError, match=words) as err:
        interchange.import_h5(interchange.inspect(src), target, 16)
    assert "train.h5" in str(err.value) and "trajectory 00000" in str(err.value)
    assert target.scenes() == []


@pytest.mark.parametrize("dt", [0, -0.02, "NaN", "fast"])
def test_import_rejects_a_bad_time_step(tiny_data, tmp_path, dt):
    root, store = tiny_data
    src = _h5(tmp_path, store)
    meta = json.loads((src / "metadata.json").read_text())
    (src / "metadata.json").write_text(json.dumps({**meta, "dt": float(dt) if dt == "NaN" else dt}))
    with pytest.raises(UserInputError, match="dt="):
        interchange.inspect(src)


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


def test_export_refuses_a_folder_another_run_writes(tmp_path, holder):
    from pipeline.store import stage

    root = tmp_path / "out"
    proc = holder(root / "interchange", ".tiny.lock")
    cfg = composed("data", f"paths.root={root}", f"dataset.interchange={root / 'interchange' / 'tiny'}", "tracking=off")
    with pytest.raises(InUseError, match=f"export folder .*interchange/tiny is in use by pid {proc.pid}"):
        stage.export(cfg)


def test_an_export_replaces_a_symlinked_target_and_never_follows_it(tmp_path, victim):
    store = tiny_store(tmp_path / "s.zarr", 5, split="train")
    out = tmp_path / "out"
    out.mkdir()
    (out / "train.h5").symlink_to(victim / "keep.txt")
    assert interchange.export_h5(store, out) == [out / "train.h5"]
    assert not (out / "train.h5").is_symlink() and h5py.is_hdf5(out / "train.h5")
    assert_intact(victim)
