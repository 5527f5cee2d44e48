"""model.conv=antisymmetric[_walls]: the network's position correction of a closed fluid sums to zero (the plain
network's does not), the wall term acts only where a wall is in reach, its config checks, and checkpoints of
another kind refused naming model.conv."""
from dataclasses import asdict

import pytest
import torch
from omegaconf import OmegaConf

from pipeline.config import ModelConfig
from pipeline.errors import ConfigError
from pipeline.model.checkpoint import CheckpointError, load_model, load_weights
from pipeline.model.factory import build_model
from pipeline.model.registry import MODEL_FORMAT, MODEL_VERSION


def fluid_block(n_side=8, dtype=torch.float32, seed=0):
    """n_side^3 particles 2r apart, jittered, moving randomly: a closed fluid system with no walls."""
    g = torch.Generator().manual_seed(seed)
    axis = torch.arange(n_side, dtype=dtype) * 0.05
    pos = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    pos = pos + 0.01 * torch.randn(pos.shape, generator=g, dtype=dtype)
    vel = torch.randn(pos.shape, generator=g, dtype=dtype)
    return pos, vel, pos.new_zeros(0, 3), pos.new_zeros(0, 3)


def wall_below(block, depth=0.08):
    """A floor of wall particles (normals up) just under the fluid block, within reach of its lowest layers."""
    pos, vel, _, _ = block
    axis = torch.arange(-2, 10, dtype=pos.dtype) * 0.04
    xz = torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    floor = torch.stack([xz[:, 0], torch.full_like(xz[:, 0], -depth), xz[:, 1]], 1)
    return pos, vel, floor, torch.tensor([0.0, 1.0, 0.0], dtype=pos.dtype).expand_as(floor).contiguous()


def random_net(conv: str, dtype=torch.float32, **model):
    torch.manual_seed(1)
    net = build_model(ModelConfig(conv=conv, **model)).to(dtype)
    with torch.no_grad():
        for p in net.parameters():  # larger than the initialisation, so the correction is far from rounding
            p.uniform_(-0.5, 0.5)
    return net


def correction(conv: str, dtype=torch.float32, walls=False, **model):
    block = fluid_block(dtype=dtype)
    with torch.no_grad():
        return random_net(conv, dtype, **model)(*(wall_below(block) if walls else block))


@pytest.mark.parametrize("conv", ["antisymmetric", "antisymmetric_walls"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_correction_of_a_closed_fluid_sums_to_zero(dtype, conv):
    dx = correction(conv, dtype)
    assert float(dx.abs().mean()) > 1e-3
    eps = torch.finfo(dtype).eps
    assert float(dx.sum(0).abs().max()) < 64 * eps * float(dx.abs().sum(0).max())
    plain = correction("cconv", dtype)  # the paper's last layer does not conserve: the check above can fail
    assert float(plain.sum(0).abs().max()) > 1e-2 * float(plain.abs().sum(0).max())


@pytest.mark.parametrize("walls", [False, True])
@pytest.mark.parametrize("conv", ["antisymmetric", "antisymmetric_walls"])
def test_chunked_frame_is_the_whole_frame(conv, walls):
    whole = correction(conv, torch.float64, walls=walls)
    torch.testing.assert_close(correction(conv, torch.float64, walls=walls, chunk_queries=100), whole)


def test_only_the_wall_term_can_push_the_fluid_and_only_where_a_wall_is_in_reach():
    eps = torch.finfo(torch.float64).eps
    alone = correction("antisymmetric", torch.float64, walls=True)  # walls in reach, yet nothing pushes
    assert float(alone.sum(0).abs().max()) < 64 * eps * float(alone.abs().sum(0).max())
    net = random_net("antisymmetric_walls", torch.float64)
    inputs = wall_below(fluid_block(dtype=torch.float64))
    with torch.no_grad():
        dx = net(*inputs)
        assert float(dx.sum(0).abs().max()) > 1e-3 * float(dx.abs().sum(0).max())  # the walls push
        near = net.geometry(inputs[0], inputs[2]).boundary.neighbors.counts > 0
        assert 0 < int(near.sum()) < near.numel()
        for part in ((net.conv3_walls.kernel,), (net.dense3_walls.weight, net.dense3_walls.bias)):
            kept = [p.clone() for p in part]
            for p in part:
                p.zero_()
            without = net(*inputs)  # each part of the term counts near a wall, and nowhere else
            torch.testing.assert_close(dx[~near], without[~near], rtol=0, atol=0)
            assert float((dx[near] - without[near]).abs().max()) > 1e-6
            for p, k in zip(part, kept):
                p.copy_(k)


def test_last_layer_has_no_bias_or_dense_branch_and_learns_through_positions():
    net = build_model(ModelConfig(conv="antisymmetric"))
    assert net.conv3.bias is None and not hasattr(net, "dense3")
    pos, vel, box, normals = fluid_block(n_side=5)
    pos.requires_grad_()
    net(pos, vel, box, normals).square().sum().backward()
    assert float(net.conv3.kernel.grad.abs().max()) > 0 and bool(torch.isfinite(pos.grad).all())


@pytest.mark.parametrize("model, message", [
    ({"conv": "dmcf"}, "model.conv='dmcf' is not allowed"),
    ({"conv": "antisymmetric", "interpolation": "nearest"}, "model.conv=antisymmetric: model.interpolation='nearest'"),
    ({"conv": "antisymmetric", "normalize": True}, "model.conv=antisymmetric: model.normalize=True"),
    ({"conv": "antisymmetric", "name": "pcnn"}, "model.name=pcnn has none"),
    ({"conv": "antisymmetric_walls", "normalize": True}, "model.conv=antisymmetric_walls: model.normalize=True"),
])
def test_config_refuses_what_it_cannot_build(model, message):
    with pytest.raises(ConfigError, match=message):
        ModelConfig(**model)


def model_file(tmp_path, conv: str):
    config = ModelConfig(conv=conv)
    state = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "iteration": 1,
             "model": build_model(config).state_dict(),
             "config": OmegaConf.to_yaml({"model": asdict(config), "tracking": {"run_name": conv}})}
    path = tmp_path / f"{conv}.pt"
    torch.save(state, path)
    return path


def test_a_checkpoint_of_the_other_kind_is_refused_naming_model_conv(tmp_path):
    asked = OmegaConf.create({"model": {"conv": "antisymmetric"}})
    with pytest.raises(CheckpointError, match="model.conv=antisymmetric, but this is a model.conv=cconv network"):
        load_model(asked, str(model_file(tmp_path, "cconv")))
    tm, _ = load_model(asked, str(model_file(tmp_path, "antisymmetric")))
    assert tm.net.config.conv == "antisymmetric"
    tm, _ = load_model(OmegaConf.create({"model": {}}), str(model_file(tmp_path, "antisymmetric")))
    assert tm.net.config.conv == "antisymmetric"  # a checkpoint runs as what it was trained as
    weights = torch.load(model_file(tmp_path, "cconv"), weights_only=True)["model"]
    with pytest.raises(CheckpointError, match="model.conv=antisymmetric cannot load the weights of a model.conv=cconv"):
        load_weights(build_model(ModelConfig(conv="antisymmetric")), weights, tmp_path / "x.pt")


def test_the_wall_term_is_a_kind_of_its_own(tmp_path):
    walls = OmegaConf.create({"model": {"conv": "antisymmetric_walls"}})
    with pytest.raises(CheckpointError, match="model.conv=antisymmetric_walls, but this is a model.conv=antisymmetric "
                                              "network: train one with `lfcc train model.conv=antisymmetric_walls`"):
        load_model(walls, str(model_file(tmp_path, "antisymmetric")))
    assert load_model(walls, str(model_file(tmp_path, "antisymmetric_walls")))[0].net.config.conv == "antisymmetric_walls"
    weights = torch.load(model_file(tmp_path, "antisymmetric_walls"), weights_only=True)["model"]
    with pytest.raises(CheckpointError, match="model.conv=antisymmetric cannot load the weights of a "
                                              "model.conv=antisymmetric_walls"):
        load_weights(build_model(ModelConfig(conv="antisymmetric")), weights, tmp_path / "x.pt")
