"""Time-to-accuracy: the run folder's curve.csv and MLflow get validation error against wall time and
iterations, joined across resumes; the expected time is printed first; a resume on changed data is refused."""
import csv
import json
import shutil

import torch

from conftest import run_lfcc
from pipeline.model.checkpoint import load_checkpoint
from pipeline.train.progress import COLUMNS, Curve, expected_seconds


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_resumed_curve_drops_the_rows_written_after_its_checkpoint(tmp_path):
    path = tmp_path / "curve.csv"
    curve = Curve(path, 0)
    for it in (2, 4, 6):
        curve.add({k: it for k in COLUMNS})
    assert [r["iteration"] for r in rows(path)] == ["2", "4", "6"]
    resumed = Curve(path, 4)  # the checkpoint was at 4: the row at 6 came from the killed process
    resumed.add({k: 8 for k in COLUMNS})
    assert [r["iteration"] for r in rows(path)] == ["2", "4", "8"]


def test_expected_seconds_count_iterations_and_validations():
    # 10 iterations from 0, validating every 5: two validations on the way and the final one
    assert expected_seconds(2.0, 1.0, 0, 10, 5) == 10 * 2.0 + 3 * 1.0
    assert expected_seconds(2.0, 1.0, 5, 10, 5) == 5 * 2.0 + 2 * 1.0


def args(store, *extra):
    return ["train", f"dataset.store={store}", "dataset.name=tiny", "train.batch_size=1", "train.shuffle_buffer=4",
            "train.validate_every=2", "train.checkpoint_every=2", "train.validate_clips=2", *extra]


def test_the_curve_is_written_tracked_and_joined_across_a_resume(tiny_data, tmp_path):
    _, store = tiny_data
    root = tmp_path / "out"
    first = run_lfcc(*args(store.path, "train.iterations=4"), root=root)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "expect about" in first.stdout and "s an iteration, measured now" in first.stdout
    run_dir = root / "checkpoints" / "tiny-v1" / "default"
    curve = rows(run_dir / "curve.csv")
    assert [int(r["iteration"]) for r in curve] == [2, 4]
    assert all(float(r["valid_n1_mm"]) > 0 and float(r["valid_n2_mm"]) > float(r["valid_n1_mm"]) for r in curve)
    assert int(curve[-1]["samples"]) == 4
    wall = load_checkpoint(run_dir / "last.pt")["wall_seconds"]
    assert 0 < float(curve[-1]["wall_s"]) <= wall  # the row is written before the checkpoint is

    second = run_lfcc(*args(store.path, "train.iterations=6"), root=root)
    assert second.returncode == 0 and "resuming" in second.stdout, second.stderr[-2000:]
    joined = rows(run_dir / "curve.csv")
    assert [int(r["iteration"]) for r in joined] == [2, 4, 6] and joined[:2] == curve
    assert float(joined[2]["wall_s"]) > wall  # the second piece's clock starts at the checkpoint's

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{root / 'mlflow.db'}")
    run_id = load_checkpoint(run_dir / "last.pt")["run_id"]
    history = client.get_metric_history(run_id, "valid_n1_mm")
    assert sorted(m.step for m in history) == [2, 4, 6]
    assert [m.step for m in client.get_metric_history(run_id, "core_hours")] != []


def test_a_resume_on_changed_data_is_refused_and_keeps_the_checkpoint(tiny_data, tmp_path):
    _, store = tiny_data
    copy = tmp_path / "store.zarr"
    shutil.copytree(store.path, copy)
    root = tmp_path / "out"
    assert run_lfcc(*args(copy, "train.iterations=2", "tracking=off"), root=root).returncode == 0
    last = root / "checkpoints" / "tiny-v1" / "default" / "last.pt"
    before = last.read_bytes()
    manifest = json.loads((copy / "manifest.json").read_text())
    dropped = sorted(sid for sid, e in manifest["scenes"].items() if e["split"] == "train")[0]
    del manifest["scenes"][dropped]  # the store now holds other train data under the same path
    (copy / "manifest.json").write_text(json.dumps(manifest))
    r = run_lfcc(*args(copy, "train.iterations=4", "tracking=off"), root=root)
    assert r.returncode == 2 and "trained on other data" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert last.read_bytes() == before
    assert torch.load(last, weights_only=True)["iteration"] == 2
