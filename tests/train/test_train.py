"""Training: the loss falls, resume is exact (with DataLoader workers too), NaN stops cleanly, experiments run, weights convert."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from conftest import LFCC, run_lfcc, tiny_checkpoint
from pipeline import config
from pipeline.model.cconv_net import CConvNet
from pipeline.model.dlf_weights import WeightsError, dlf_state, from_dlf, to_dlf
from pipeline.model.factory import build_model
from pipeline.paths import CONF_DIR
from pipeline.store.dataset import ClipDataset
from pipeline.model.checkpoint import CheckpointError, load_checkpoint, trained_model
from pipeline.model.loss import batch_loss, clip_loss
from pipeline.train.loop import lr_factor

config.register()


def train_args(store, *extra):
    return ["train", f"dataset.store={store.path}", "dataset.name=tiny", "train.batch_size=1",
            "train.shuffle_buffer=4", *extra]


def test_a_few_iterations_decrease_the_loss(tiny_data, tmp_path):
    root, store = tiny_data
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train")
    torch.manual_seed(0)
    model = build_model(cfg.model)
    clips = [c for k, c in enumerate(ClipDataset(store.path, "train", rotate=False, shuffle_buffer=1)) if k < 6]

    def mean_loss():
        with torch.no_grad():
            return float(sum(clip_loss(model, s, cfg.train) for s in clips)) / len(clips)

    before = mean_loss()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-6)
    for _ in range(3):
        for s in clips:
            opt.zero_grad()
            batch_loss(model, [s], cfg.train).backward()
            opt.step()
    assert mean_loss() < 0.8 * before


@pytest.mark.parametrize("workers", [0, 2])
def test_resume_after_a_kill_gives_the_same_parameters(tiny_data, tmp_path, workers):
    root, store = tiny_data
    a, b = tmp_path / "a", tmp_path / "b"
    args = train_args(store, "train.iterations=12", "train.checkpoint_every=2", "train.validate_every=100",
                      "tracking=off", f"train.num_workers={workers}")
    assert run_lfcc(*args, root=a).returncode == 0
    proc = subprocess.Popen([LFCC, *args], env={**os.environ, "LFCC_ROOT": str(b)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not tiny_checkpoint(b).exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = load_checkpoint(tiny_checkpoint(b))["iteration"]
    second = run_lfcc(*args, root=b)
    assert second.returncode == 0, second.stderr[-2000:]
    assert killed_at == 12 or "resuming" in second.stdout
    assert f"% of it waiting for data (train.num_workers={workers})" in second.stdout or killed_at == 12
    sa, sb = load_checkpoint(tiny_checkpoint(a)), load_checkpoint(tiny_checkpoint(b))
    assert sa["iteration"] == sb["iteration"] == 12
    for k in sa["model"]:
        assert torch.equal(sa["model"][k], sb["model"][k]), k


def test_a_checkpoint_stored_before_a_key_rename_resumes_and_loads(tiny_data, tmp_path):
    """A last.pt whose config says train.validate_windows (train.validate_clips' old name): eval's loader
    reads it under today's name and a rerun resumes it as unchanged."""
    root, store = tiny_data
    args = train_args(store, "train.validate_every=100", "tracking=off")
    assert run_lfcc(*args, "train.iterations=1", root=tmp_path).returncode == 0
    last = tiny_checkpoint(tmp_path)
    state = torch.load(last, weights_only=True)
    stored = OmegaConf.create(state["config"])
    stored.train.validate_windows = stored.train.pop("validate_clips")
    torch.save({**state, "config": OmegaConf.to_yaml(stored)}, last)
    assert trained_model(last).config["train"]["validate_clips"] == 32
    resumed = run_lfcc(*args, "train.iterations=2", root=tmp_path)
    assert resumed.returncode == 0 and "resuming" in resumed.stdout, resumed.stderr[-2000:]
    assert load_checkpoint(last)["iteration"] == 2


def test_divergence_stops_and_keeps_the_last_good_checkpoint(tiny_data, tmp_path):
    """lr=1e30: weights of ~1e30 are finite, but their loss is not: they never become a checkpoint."""
    root, store = tiny_data
    diverge = ["train.iterations=5", "train.checkpoint_every=1", "train.lr=1e30", "tracking=off"]
    r = run_lfcc(*train_args(store, *diverge), root=tmp_path / "fresh")
    assert r.returncode == 1 and "non-finite" in r.stderr and "none written yet" in r.stderr
    assert not tiny_checkpoint(tmp_path / "fresh").exists()
    assert not tiny_checkpoint(tmp_path / "fresh").with_name("model.pt").exists()

    ok = run_lfcc(*train_args(store, "train.iterations=2", "train.checkpoint_every=1", "tracking=off"), root=tmp_path)
    assert ok.returncode == 0, ok.stderr[-2000:]
    good = load_checkpoint(tiny_checkpoint(tmp_path))
    r = run_lfcc(*train_args(store, *diverge, "train.validate_every=1", "train.resume=changed"), root=tmp_path)
    assert r.returncode == 1 and "non-finite" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    kept = load_checkpoint(tiny_checkpoint(tmp_path))
    assert kept["iteration"] == 2 and all(torch.equal(kept["model"][k], v) for k, v in good["model"].items())


EXPERIMENTS = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_runs_an_iteration_and_is_tracked(tiny_data, tmp_path, experiment):
    root, store = tiny_data
    r = run_lfcc(*train_args(store, f"+experiment={experiment}", "train.iterations=1", "train.device=cpu"),
                 root=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("lfcc").experiment_id])
    assert runs and "loss" in runs[0].data.metrics and runs[0].data.params["model.name"] in ("cconv", "pcnn")
    assert 0 <= runs[0].data.metrics["data_wait_fraction"] <= 1 and "waiting for data" in r.stdout


def test_two_process_torchrun(tiny_data, tmp_path):
    root, store = tiny_data
    torchrun = str(Path(sys.executable).with_name("torchrun"))
    cmd = [torchrun, "--standalone", "--nproc-per-node=2", "-m", "pipeline.cli",
           *train_args(store, "train.iterations=2", "tracking=off")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "LFCC_ROOT": str(tmp_path), "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert load_checkpoint(tiny_checkpoint(tmp_path))["iteration"] == 2


def test_dlf_layout_round_trips():
    net = CConvNet()
    dlf = to_dlf(net.state_dict())
    assert "gravity" in dlf and dlf["conv1.offset"].shape == (3,) and dlf["conv1.kernel"].shape == (4, 4, 4, 96, 64)
    assert sum(v.numel() for k, v in dlf.items() if k != "gravity" and not k.endswith("offset")) == 692902
    back = from_dlf(dlf)
    assert back.keys() == net.state_dict().keys()
    assert all(torch.equal(back[k], v) for k, v in net.state_dict().items())
    with pytest.raises(WeightsError, match="offset"):
        from_dlf({**dlf, "conv1.offset": torch.ones(3)})


def test_bad_checkpoints_and_weights_are_rejected_clearly(tmp_path):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(garbage)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(1)}, other)
    with pytest.raises(CheckpointError, match="not an lfcc checkpoint"):
        load_checkpoint(other)

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    pickled = tmp_path / "evil.pt"
    torch.save({"format": "lfcc.checkpoint", "x": Evil()}, pickled)
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(pickled)
    net = CConvNet()
    wrong = to_dlf(net.state_dict())
    wrong["conv1.kernel"] = torch.zeros(4, 4, 4, 96, 32)
    torch.save(wrong, tmp_path / "wrong.pt")
    with pytest.raises(WeightsError, match="conv1.kernel has shape"):
        dlf_state(tmp_path / "wrong.pt", net)


def test_learning_rate_schedules():
    assert lr_factor(0, 50000, "reference") == 1 and lr_factor(24999, 50000, "reference") == 1
    assert lr_factor(25000, 50000, "reference") == 0.5
    assert lr_factor(49999, 50000, "reference") * 1e-3 == pytest.approx(3.125e-5)
    assert lr_factor(49999, 50000, "paper") * 1e-3 == pytest.approx(1.5625e-5)
    cosine = [lr_factor(i, 1000, "cosine") for i in range(0, 1001, 50)]
    assert cosine[0] == 1 and cosine[-1] == pytest.approx(0.5 ** 5) and cosine[10] == pytest.approx((1 + 0.5 ** 5) / 2)
    assert all(a > b for a, b in zip(cosine, cosine[1:]))
