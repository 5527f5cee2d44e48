"""A user's mistakes through the `lfcc` command: one line naming what is wrong and how to fix it, a non-zero
exit (2 for bad input, 1 for a full disk), never a traceback."""
import errno
import json
import os
from pathlib import Path

import pytest
import torch

from conftest import composed, run_lfcc, store_copy, tiny_checkpoint, train_args
from pipeline import cli
from pipeline.model.checkpoint import load_checkpoint
from pipeline.store.zarr_store import Store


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


def write_a_summary(cfg):
    """A stage that writes one file (cli._run_task runs it as it runs a real one)."""
    from pipeline.paths import atomic_write_text

    atomic_write_text(Path(cfg.paths.root) / "summary.json", "{}")


def one_line_exit_1(root, stage_function: str, capsys) -> str:
    """What `lfcc bench` prints when its stage is this module's stage_function, asserting one line and exit 1."""
    cfg = composed("bench", f"paths.root={root}")
    with pytest.raises(SystemExit) as exit_:
        cli._run_task("bench", cli.Stage("bench", f"{__name__}:{stage_function}", ""), cfg)
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 1 and len(err.splitlines()) == 1
    return err


def test_a_full_disk_is_the_users_error_naming_the_path_and_free_space(tmp_path, monkeypatch, capsys):
    def no_space(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", no_space)
    err = one_line_exit_1(tmp_path, "write_a_summary", capsys)
    assert err.startswith(f"lfcc bench: no space left on the device writing {tmp_path}/.summary.")
    assert " GiB free there): free some space, or set paths.root" in err and "internal" not in err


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
    good_checkpoint = tiny_checkpoint(eval_root)

    def fresh_root(name: str, checkpoint: bytes | None = None) -> Path:
        root = tmp_path / name
        if checkpoint is not None:
            tiny_checkpoint(root).parent.mkdir(parents=True)
            tiny_checkpoint(root).write_bytes(checkpoint)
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


def fail_on_a_full_disk(cfg):
    """A stage whose writer (torch's, zarr's) raises its own error from the full disk's OSError."""
    where = Path(cfg.paths.root) / "checkpoints" / "last.pt"
    raise RuntimeError("the writer failed") from OSError(errno.ENOSPC, "No space left on device", str(where))


def test_a_full_disk_behind_another_error_is_still_the_users(tmp_path, capsys):
    err = one_line_exit_1(tmp_path, "fail_on_a_full_disk", capsys)
    assert err.startswith(f"lfcc bench: no space left on the device writing {tmp_path}/checkpoints/last.pt (")


@pytest.mark.parametrize("full", ["the output root", "hydra's run folder"])
def test_a_full_disk_before_the_stage_starts_is_the_users(tmp_path, monkeypatch, full):
    """The output root made before any work, then Hydra making its run folder <root>/runs/<stage>/<time>/."""
    root = tmp_path / "out"
    mkdir = Path.mkdir
    no_room_for = (lambda path: path == root) if full == "the output root" else (lambda path: "runs" in path.parts)

    def no_room(self, *args, **kwargs):
        if no_room_for(self):
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", no_room)
    r = run_lfcc("scenes", "dataset=demo", "scene=demo", "tracking=off", root=root)
    assert r.returncode == 1, r.stderr
    line = f"lfcc scenes: no space left on the device writing {root}"
    assert r.stderr.startswith(line) and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "GiB free there): free some space" in r.stderr and "internal" not in r.stderr
    assert not (root / "scenes").exists()
