"""`lfcc train`: one run per name, resume refusing a changed config unless asked."""
import pytest

from conftest import hold_lock, kill, run_lfcc, tiny_checkpoint, train_args
from pipeline.model.checkpoint import load_checkpoint


@pytest.mark.slow
def test_a_second_training_run_with_one_name_is_refused(tiny_data, tmp_path):
    root, store = tiny_data
    holder = hold_lock(tiny_checkpoint(tmp_path).parent)
    try:
        r = run_lfcc(*train_args(store.path, "train.iterations=1"), root=tmp_path)
    finally:
        kill(holder)
    assert r.returncode == 4 and f"in use by pid {holder.pid}" in r.stderr and "training run" in r.stderr
    assert not tiny_checkpoint(tmp_path).exists()


@pytest.mark.slow
def test_resume_refuses_a_changed_config_unless_asked(tiny_data, tmp_path):
    root, store = tiny_data
    last = tiny_checkpoint(tmp_path)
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
    kept = list(tiny_checkpoint(tmp_path).parent.glob("previous-*/last.pt"))
    assert len(kept) == 1 and load_checkpoint(kept[0])["iteration"] == 2
    assert load_checkpoint(last)["iteration"] == 1
