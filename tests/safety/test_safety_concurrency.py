"""Issue #10: concurrent writers, resuming with another config, diverged weights, tracking failures,
checksums on read, bad imports, and one clear line (no traceback) for a user's mistakes."""
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from conftest import TINY, read_array, run_lfcc
from pipeline.errors import UserInputError
from pipeline.model.checkpoint import CheckpointError, load_checkpoint, trained_model
from pipeline.store import interchange
from pipeline.store.dataset import ClipDataset
from pipeline.store.zarr_store import Store, StoreError
from pipeline.store.scene import load_scene

HOLD = """import sys, time
from pathlib import Path
from pipeline import locks
with locks.exclusive(Path(sys.argv[1]), "test"):
    print("held", flush=True)
    time.sleep(300)
"""


def hold_lock(folder: Path) -> subprocess.Popen:
    """Another process holding folder's lock, as a running `lfcc shard` or `lfcc train` would."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def store_copy(store: Store, dst: Path) -> Store:
    shutil.copytree(store.path, dst, ignore=shutil.ignore_patterns(".lfcc.lock"))
    return Store(dst)


def train_args(store_path, *extra):
    return ["train", f"dataset.store={store_path}", "dataset.name=tiny", "train.batch_size=1",
            "train.shuffle_buffer=4", "train.validate_every=100", "tracking=off", *extra]


def run_dir(root: Path, name: str = "default") -> Path:
    return root / "checkpoints" / "tiny-v1" / name


# ---- item 2: one writer per store and per training run; a rewrite never hides a scene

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


@pytest.mark.slow
def test_a_second_training_run_with_one_name_is_refused(tiny_data, tmp_path):
    root, store = tiny_data
    holder = hold_lock(run_dir(tmp_path))
    try:
        r = run_lfcc(*train_args(store.path, "train.iterations=1"), root=tmp_path)
    finally:
        kill(holder)
    assert r.returncode == 4 and f"in use by pid {holder.pid}" in r.stderr and "training run" in r.stderr
    assert not (run_dir(tmp_path) / "last.pt").exists()


def test_a_forked_child_does_not_keep_its_parents_lock(tmp_path):
    """A DataLoader worker forked by `lfcc train`: were its copy of the lock open, a killed run's lock would
    stay taken until its workers exited. The parent keeps its lock meanwhile."""
    import multiprocessing

    from pipeline import locks

    fork = multiprocessing.get_context("fork")
    started = fork.Event()
    with locks.exclusive(tmp_path, "test"):
        child = fork.Process(target=_sleep_after_start, args=(started,), daemon=True)
        child.start()
        assert started.wait(60)
        other = subprocess.run([sys.executable, "-c", HOLD, str(tmp_path)], capture_output=True, text=True)
        assert other.returncode != 0 and "in use by" in other.stderr
    try:
        with locks.exclusive(tmp_path, "test"):  # InUseError if the child still held it
            pass
    finally:
        child.kill()
        child.join()


def _sleep_after_start(started) -> None:
    started.set()  # the fork handlers have run by now
    time.sleep(60)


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


# ---- item 5: resuming with another config

@pytest.mark.slow
def test_resume_refuses_a_changed_config_unless_asked(tiny_data, tmp_path):
    root, store = tiny_data
    last = run_dir(tmp_path) / "last.pt"
    assert run_lfcc(*train_args(store.path, "train.iterations=1"), root=tmp_path).returncode == 0
    refused = run_lfcc(*train_args(store.path, "train.iterations=2", "train.lr=0.01"), root=tmp_path)
    assert refused.returncode == 2 and "Traceback" not in refused.stderr
    assert "train.lr" in refused.stderr and "train.resume=changed" in refused.stderr
    assert "train.iterations" not in refused.stderr  # safe to change
    assert load_checkpoint(last)["iteration"] == 1

    changed = run_lfcc(*train_args(store.path, "train.iterations=2", "train.lr=0.01", "train.resume=changed"),
                       root=tmp_path)
    assert changed.returncode == 0 and "resuming" in changed.stdout, changed.stderr[-2000:]
    state = load_checkpoint(last)
    assert state["iteration"] == 2 and state["optimizer"]["param_groups"][0]["initial_lr"] == 0.01

    fresh = run_lfcc(*train_args(store.path, "train.iterations=1", "train.resume=never"), root=tmp_path)
    assert fresh.returncode == 0 and "resuming" not in fresh.stdout, fresh.stderr[-2000:]
    kept = list(run_dir(tmp_path).glob("previous-*/last.pt"))
    assert len(kept) == 1 and load_checkpoint(kept[0])["iteration"] == 2
    assert load_checkpoint(last)["iteration"] == 1


# ---- item 6: diverged weights are never kept, and eval refuses them

def test_eval_refuses_non_finite_weights(evaluated, tmp_path):
    root, store, _ = evaluated
    state = load_checkpoint(run_dir(root) / "last.pt")
    key = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][key] = torch.full_like(state["model"][key], float("inf"))
    torch.save(state, tmp_path / "diverged.pt")
    with pytest.raises(CheckpointError, match="non-finite weights"):
        trained_model(tmp_path / "diverged.pt")


# ---- item 7: tracking failures fail fast with one line

@pytest.mark.slow
@pytest.mark.parametrize("uri", ["http://127.0.0.1:9", "http://no-such-host.invalid:5000"])
def test_an_unreachable_tracking_server_fails_fast(tiny_data, tmp_path, uri):
    root, store = tiny_data
    t0 = time.monotonic()
    r = run_lfcc("data", "verify", f"dataset.store={store.path}", f"tracking.uri={uri}", root=tmp_path, timeout=120)
    assert time.monotonic() - t0 < 60
    assert r.returncode == 2 and uri in r.stderr and "tracking=off" in r.stderr and "Traceback" not in r.stderr


def test_a_corrupted_tracking_database_is_named(tiny_data, tmp_path):
    root, store = tiny_data
    (tmp_path / "mlflow.db").write_bytes(b"not a database" * 100)
    r = run_lfcc("data", "verify", f"dataset.store={store.path}", root=tmp_path)
    assert r.returncode == 2 and str(tmp_path / "mlflow.db") in r.stderr and "tracking=off" in r.stderr
    assert (tmp_path / "mlflow.db").read_bytes() == b"not a database" * 100  # left for the user to look at


RACE = """import sys, time
from hydra import compose, initialize_config_dir
from pipeline import config, tracking
from pipeline.paths import CONF_DIR
config.register()
with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
    cfg = compose(config_name="data", overrides=["paths.root=" + sys.argv[1]])
while time.time() < float(sys.argv[2]):
    time.sleep(0.001)
with tracking.stage_run(cfg, "scenes") as run:
    run.log_metric("x", 1.0)
"""


@pytest.mark.slow
def test_stages_starting_at_once_on_a_fresh_root_share_one_database(tmp_path):
    start = time.time() + 8  # after every process has imported mlflow
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}  # an earlier test's may linger
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path), str(start)], stderr=subprocess.PIPE,
                              text=True, env=env) for _ in range(3)]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], "\n".join(e[-1500:] for e in errors)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert len(client.search_runs([client.get_experiment_by_name("lfcc").experiment_id])) == 3


# ---- item 9: train and eval check checksums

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


# ---- item 8: import checks each file and trajectory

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


# ---- item 10: a user's mistakes give one clear line and a non-zero exit, never a traceback

def _corrupt_chunk(store: Store, sid: str) -> None:
    shard = next((store.scene_dir(sid) / "positions" / "c").rglob("*"))
    while shard.is_dir():
        shard = next(shard.iterdir())
    data = bytearray(shard.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    shard.write_bytes(bytes(data))


def _edit_manifest(store: Store, edit) -> None:
    m = store.manifest()
    for entry in m["scenes"].values():
        edit(entry)
    store.manifest_path.write_text(json.dumps(m))


@pytest.mark.slow
def test_user_mistakes_give_one_line_and_no_traceback(evaluated, tmp_path):
    eval_root, store, _ = evaluated
    good_checkpoint = run_dir(eval_root) / "last.pt"

    def fresh_root(name: str, checkpoint: bytes | None = None) -> Path:
        root = tmp_path / name
        if checkpoint is not None:
            run_dir(root).mkdir(parents=True)
            (run_dir(root) / "last.pt").write_bytes(checkpoint)
        return root

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    torch.save({"format": "lfcc.checkpoint", "x": Evil()}, tmp_path / "evil.pt")
    state = load_checkpoint(good_checkpoint)
    state["model"] = {k: v[..., :1] if v.ndim else v for k, v in state["model"].items()}  # another size
    torch.save(state, tmp_path / "other_size.pt")
    state = load_checkpoint(good_checkpoint)
    state["model"] = {k: v * float("nan") for k, v in state["model"].items()}
    torch.save(state, tmp_path / "nan.pt")
    no_train = store_copy(store, tmp_path / "no_train.zarr")
    _edit_manifest(no_train, lambda e: e.update(split="test"))
    frames = store_copy(store, tmp_path / "frames.zarr")
    _edit_manifest(frames, lambda e: e.update(frames=e["frames"] + 5))
    chunk = store_copy(store, tmp_path / "chunk.zarr")
    for sid in chunk.scenes("train"):
        _corrupt_chunk(chunk, sid)
    checksum = store_copy(store, tmp_path / "checksum.zarr")
    import zarr

    arr = zarr.open_group(checksum.scene_dir(checksum.scenes("test")[0]), mode="r+")["positions"]
    arr[1] = arr[1] + 0.5
    not_json = store_copy(store, tmp_path / "not_json.zarr")
    not_json.manifest_path.write_text("{ not json")
    (tmp_path / "a_file.zarr").write_text("a file, not a store")
    (tmp_path / "empty.zarr").mkdir()
    (tmp_path / "h5").mkdir()
    (tmp_path / "h5" / "train.h5").write_text("not HDF5")
    (tmp_path / "h5" / "metadata.json").write_text('{"dim": 3, "dt": 0.02, "dx": 0.05, "g_ext_magnitude": 9.81}')
    (tmp_path / "h5_no_meta").mkdir()
    (tmp_path / "h5_no_meta" / "train.h5").write_text("not HDF5")
    good = good_checkpoint.read_bytes()

    cases = [  # (what, args, root, words in the message)
        ("garbage checkpoint", train_args(store.path, "train.iterations=1"), fresh_root("g", b"garbage"),
         ["not a readable lfcc checkpoint"]),
        ("truncated checkpoint", train_args(store.path, "train.iterations=1"), fresh_root("t", good[:len(good) // 2]),
         ["not a readable lfcc checkpoint"]),
        ("pickled checkpoint", train_args(store.path, "train.iterations=1"),
         fresh_root("p", (tmp_path / "evil.pt").read_bytes()), ["not a readable lfcc checkpoint"]),
        ("other-size checkpoint", train_args(store.path, "train.iterations=1", "train.resume=changed"),
         fresh_root("o", (tmp_path / "other_size.pt").read_bytes()), ["weights do not fit"]),
        ("no train split", train_args(no_train.path, "train.iterations=1"), fresh_root("n"),
         ["no complete scenes in split 'train'"]),
        ("manifest frame mismatch", train_args(frames.path, "train.iterations=1"), fresh_root("f"),
         ["the manifest says", "lfcc data"]),
        ("corrupt chunk", train_args(chunk.path, "train.iterations=1"), fresh_root("c"),
         ["'positions' cannot be read", "lfcc data"]),
        ("lr=nan", train_args(store.path, "train.lr=nan"), fresh_root("l"), ["train.lr"]),
        ("device tpu", train_args(store.path, "train.iterations=1", "train.device=tpu"), fresh_root("d"),
         ["train.device='tpu'"]),
        ("device cuda:7", train_args(store.path, "train.iterations=1", "train.device=cuda:7"), fresh_root("d7"),
         ["train.device='cuda:7'", "GPU"]),
        ("eval with no manifest", ["eval", "dataset.store=" + str(tmp_path / "empty.zarr"), "tracking=off",
                                   f"eval.checkpoint={good_checkpoint}"], fresh_root("e"), ["no manifest.json"]),
        ("eval on non-finite weights", ["eval", f"dataset.store={store.path}", "tracking=off",
                                        f"eval.checkpoint={tmp_path / 'nan.pt'}"], fresh_root("w"),
         ["non-finite weights"]),
        ("eval on changed data", ["eval", f"dataset.store={checksum.path}", "tracking=off",
                                  f"eval.checkpoint={good_checkpoint}"], fresh_root("s"),
         ["does not match its checksum", "lfcc data verify"]),
        ("verify: manifest not JSON", ["data", "verify", f"dataset.store={not_json.path}", "tracking=off"],
         fresh_root("j"), ["cannot be read as JSON"]),
        ("verify: store is a file", ["data", "verify", "dataset.store=" + str(tmp_path / "a_file.zarr"),
                                     "tracking=off"], fresh_root("a"), ["not an lfcc store"]),
        ("import a non-HDF5 file", ["data", "import", "dataset.interchange=" + str(tmp_path / "h5"), "tracking=off"],
         fresh_root("i"), ["not a readable HDF5 file", "train.h5"]),
        ("import with no metadata.json", ["data", "import", "dataset.interchange=" + str(tmp_path / "h5_no_meta"),
                                          "tracking=off"], fresh_root("m"), ["cannot read the data set's metadata"]),
    ]
    failures = []
    for what, args, root, words in cases:
        r = run_lfcc(*args, root=root, timeout=300)
        if r.returncode in (0, 70) or "Traceback" in r.stderr or not all(w in r.stderr for w in words):
            failures.append(f"{what}: exit {r.returncode}: {r.stderr[-600:]}")
    assert not failures, "\n".join(failures)
