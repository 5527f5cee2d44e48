"""The stability options of training (issue 33): a horizon of k steps with the loss on every one, and GNS input
noise; the paper's behaviour is the default, bit for bit."""
import math
from dataclasses import replace

import pytest
import torch

from conftest import run_lfcc, tiny_checkpoint, train_args
from pipeline.config import TrainConfig
from pipeline.errors import ConfigError
from pipeline.model.cconv_net import CConvNet
from pipeline.model.checkpoint import load_checkpoint
from pipeline.model.integrate import clip_steps
from pipeline.model.loss import position_loss, clip_loss
from pipeline.store.dataset import ClipDataset
from pipeline.train.noise import noise_generator, with_input_noise


def first_sample(store, frames: int) -> dict:
    data = ClipDataset(store.path, "train", frames=frames, rotate=False, shuffle_buffer=1)
    return data.sample(data.clips[0])


def net() -> CConvNet:
    torch.manual_seed(0)
    return CConvNet()


def test_horizon_two_is_the_papers_loss_bit_for_bit(tiny_data):
    _, store = tiny_data
    sample, model, tcfg = first_sample(store, 3), net(), TrainConfig()
    (p1, _, n1), (p2, _, n2) = clip_steps(model, sample)
    papers = 0.5 * position_loss(p1, sample["pos1"], n1) + 0.5 * position_loss(p2, sample["pos2"], n2)
    assert tcfg.horizon == 2 and torch.equal(clip_loss(model, sample, tcfg), papers)


def test_a_longer_horizon_averages_the_loss_of_every_step(tiny_data):
    _, store = tiny_data
    sample, model = first_sample(store, 5), net()
    steps = clip_steps(model, sample, count=4)
    by_hand = sum(position_loss(p, sample[f"pos{k}"], n) for k, (p, _, n) in enumerate(steps, start=1)) / 4
    loss = clip_loss(model, sample, replace(TrainConfig(), horizon=4))
    assert len(steps) == 4 and torch.allclose(loss, by_hand, rtol=1e-6)
    assert not torch.allclose(loss, clip_loss(model, sample, TrainConfig()))


def test_training_with_a_horizon_and_noise_runs_and_records_them(tiny_data, tmp_path):
    _, store = tiny_data
    root = tmp_path / "out"
    r = run_lfcc(*train_args(store.path, "train.iterations=2", "train.horizon=3", "train.input_noise=0.001"),
                 root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    stored = load_checkpoint(tiny_checkpoint(root))["config"]
    assert "horizon: 3" in stored and "input_noise: 0.001" in stored


def sample_of(n: int, dt: float = 0.02) -> dict:
    g = torch.Generator().manual_seed(1)
    return {"pos0": torch.rand(n, 3, generator=g), "vel0": torch.rand(n, 3, generator=g),
            "pos1": torch.rand(n, 3, generator=g), "pos2": torch.rand(n, 3, generator=g),
            "vel1": torch.rand(n, 3, generator=g), "box": torch.rand(5, 3, generator=g), "dt": dt}


def test_input_noise_moves_inputs_and_targets_by_one_random_walk_step():
    sample, std = sample_of(30_000), 0.002
    (noisy,) = with_input_noise([sample], std, noise_generator(0, 7, 0))
    delta = noisy["pos0"] - sample["pos0"]
    n = delta.numel()
    assert abs(float(delta.mean())) < 4 * std / math.sqrt(n)  # zero mean, within four standard errors
    assert float(delta.std()) == pytest.approx(std, rel=0.02)
    assert torch.allclose(noisy["vel0"] - sample["vel0"], delta / sample["dt"], atol=1e-5)
    for key in ("pos1", "pos2"):  # the targets move with the input: the network undoes the velocity's error
        assert torch.allclose(noisy[key] - sample[key], delta, atol=1e-6)
    assert noisy["vel1"] is sample["vel1"] and noisy["box"] is sample["box"]  # walls and the rest untouched


def test_input_noise_is_the_same_for_the_same_iteration_and_new_for_the_next():
    sample = sample_of(100)

    def drawn(iteration: int, rank: int = 0) -> torch.Tensor:
        return with_input_noise([sample], 0.01, noise_generator(3, iteration, rank))[0]["pos0"]

    assert torch.equal(drawn(5), drawn(5))  # a resumed run draws what the killed one would have
    assert not torch.equal(drawn(5), drawn(6)) and not torch.equal(drawn(5), drawn(5, rank=1))


def test_no_input_noise_leaves_the_batch_as_it_is():
    batch = [sample_of(10)]
    assert with_input_noise(batch, 0.0, noise_generator(0, 0, 0)) is batch


@pytest.mark.parametrize("key, value", [("horizon", 0), ("horizon", -2), ("input_noise", float("nan")),
                                        ("input_noise", float("inf")), ("input_noise", -0.001)])
def test_a_horizon_or_noise_scale_that_is_not_finite_and_positive_is_refused(key, value):
    with pytest.raises(ConfigError, match=f"train.{key}="):
        TrainConfig(**{key: value})


def test_a_bad_noise_scale_on_the_command_line_is_one_line_and_exit_2(out_root):
    r = run_lfcc("train", "train.input_noise=nan")
    assert r.returncode == 2 and "train.input_noise=nan must be a finite number >= 0" in r.stderr
