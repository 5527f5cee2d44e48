"""Checkpoints and reference weights (pipeline/model/checkpoint.py): stored names that climb out, non-finite
weights, files that are not what they claim."""
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from conftest import tiny_checkpoint
from pipeline import config
from pipeline.model import checkpoint
from pipeline.model.cconv_net import CConvNet
from pipeline.model.checkpoint import CheckpointError, load_checkpoint, trained_model
from pipeline.model.dlf_weights import WeightsError, to_dlf
from pipeline.model.factory import build_model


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


def test_eval_refuses_non_finite_weights(evaluated, tmp_path):
    root, store, _ = evaluated
    state = load_checkpoint(tiny_checkpoint(root))
    key = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][key] = torch.full_like(state["model"][key], float("inf"))
    torch.save(state, tmp_path / "diverged.pt")
    with pytest.raises(CheckpointError, match="non-finite weights"):
        trained_model(tmp_path / "diverged.pt")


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


def test_a_checkpoint_written_to_a_full_disk_raises_the_full_disks_error(tmp_path, monkeypatch):
    """torch.save given a path reports a full disk as a bare RuntimeError; through a Python file it is the
    OSError (ENOSPC) that lfcc reports as the user's. /dev/full answers every write with ENOSPC."""
    import builtins
    import errno

    from pipeline.errors import DiskFull

    monkeypatch.setattr(checkpoint, "open", lambda path, mode: builtins.open("/dev/full", mode), raising=False)
    with pytest.raises(OSError) as err:
        checkpoint.save_weights(tmp_path / "model.pt", CConvNet())
    assert err.value.errno == errno.ENOSPC and DiskFull.behind(err.value, tmp_path) is not None
    assert list(tmp_path.iterdir()) == []  # neither the file nor its temporary
