"""Steps of several intervals (issue 33's sub-stepping): clips at frame strides, the network's time-step input,
and the checks around them; stride 1 and no input are the paper's behaviour, unchanged."""
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from conftest import run_lfcc, tiny_arrays, tiny_checkpoint, train_args
from pipeline.config import ModelConfig, TrainConfig
from pipeline.errors import ConfigError
from pipeline.model.cconv_net import CConvNet
from pipeline.model.checkpoint import load_checkpoint
from pipeline.model.integrate import clip_steps
from pipeline.store.dataset import ClipDataset
from pipeline.store.zarr_store import Store
from pipeline.train.loop import changed_keys

FRAMES = 12


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """One train scene of FRAMES frames whose positions tell each frame apart."""
    arrays = tiny_arrays(FRAMES)
    arrays["positions"] += np.arange(FRAMES, dtype=np.float32)[:, None, None]  # frame k at y offset k
    store = Store(tmp_path_factory.mktemp("strides") / "s.zarr").create("tiny", 1)
    store.write_scene("s-0", "train", arrays, {"fps": 50, "gravity": [0, -9.81, 0],
                                               "spec": {"particle_radius": 0.025}}, 16)
    return store, arrays


def test_a_clip_at_stride_s_holds_frames_n_n_plus_s_n_plus_2s_and_steps_s_intervals(store):
    s, arrays = store
    data = ClipDataset(s.path, "train", rotate=False, shuffle_buffer=1, strides=(1, 3))
    assert len(data) == (FRAMES - 2) + (FRAMES - 6)  # every start whose n + 2s is a frame
    clip = next(c for c in data.clips if c.stride == 3 and c.frame == 4)
    sample = data.sample(clip)
    for k in range(3):
        assert np.array_equal(sample[f"pos{k}"].numpy(), arrays["positions"][4 + 3 * k])
    assert sample["dt"] == pytest.approx(3 / 50)


def test_stride_one_gives_the_clips_and_order_it_always_did(store):
    s, _ = store
    plain = ClipDataset(s.path, "train", shuffle_buffer=4)
    strided = ClipDataset(s.path, "train", shuffle_buffer=4, strides=(1,))
    assert plain.clips == strided.clips and plain.order(0) == strided.order(0)
    assert all(c.stride == 1 for c in plain.clips) and plain.sample(plain.clips[0])["dt"] == pytest.approx(1 / 50)


def test_the_time_step_is_an_input_of_the_network_that_asks_for_it(store):
    s, _ = store
    data = ClipDataset(s.path, "train", rotate=False, shuffle_buffer=1)
    sample = data.sample(data.clips[0])
    torch.manual_seed(0)
    timed = CConvNet(ModelConfig(time_step_input=True))
    assert timed.conv0_fluid.in_channels == 5 and timed.dense0_fluid.in_features == 5
    args = (sample["pos0"], sample["vel0"], sample["box"], sample["box_normals"])
    at_20ms, at_5ms = timed(*args, dt=0.02), timed(*args, dt=0.005)
    assert not torch.allclose(at_20ms, at_5ms)
    with pytest.raises(ValueError, match="pass dt="):
        timed(*args)
    assert len(clip_steps(timed, sample)) == 2  # the step hands the clip's dt to the network
    torch.manual_seed(0)
    plain = CConvNet()
    assert plain.conv0_fluid.in_channels == 4 and torch.equal(plain(*args, dt=0.02), plain(*args, dt=0.005))


@pytest.mark.parametrize("strides", [[], [0], [2, 2], [-1, 1]])
def test_frame_strides_that_are_not_distinct_positive_numbers_are_refused(strides):
    with pytest.raises(ConfigError, match="train.frame_strides="):
        TrainConfig(frame_strides=strides)


@pytest.mark.parametrize("strides", ["[1,2]", "[2]"])
def test_strides_without_the_time_step_input_are_one_line_and_exit_2(out_root, strides):
    r = run_lfcc("train", f"train.frame_strides={strides}")
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "an interval other than the store's" in line
    assert "set model.time_step_input=true, or train.frame_strides=[1]" in line


def test_a_checkpoint_from_before_the_keys_resumes_and_a_changed_stride_does_not():
    cfg = OmegaConf.create({"train": {"lr": 0.001, "frame_strides": [1]}, "model": {"time_step_input": False}})
    old = OmegaConf.to_yaml({"train": {"lr": 0.001}, "model": {}})  # written before the keys existed
    assert changed_keys(old, cfg) == []
    cfg.train.frame_strides = [1, 2]
    assert changed_keys(old, cfg) == ["train.frame_strides"]


def test_training_on_strides_with_the_time_step_input_runs_and_records_them(tiny_data, tmp_path):
    _, tiny = tiny_data
    root = tmp_path / "out"
    r = run_lfcc(*train_args(tiny.path, "train.iterations=2", "model.time_step_input=true",
                             "train.frame_strides=[1,2]"), root=root)  # validated once, at the end
    assert r.returncode == 0, r.stderr[-3000:]
    stored = OmegaConf.create(load_checkpoint(tiny_checkpoint(root))["config"])
    assert stored.model.time_step_input and list(stored.train.frame_strides) == [1, 2]
