"""model.precision=bf16 (the apply op's GEMMs on bf16 operands, csrc/cconv/cconv.h) and model.chunk_queries
(search, geometry and convolution per chunk of fluid particles, pipeline/model/cconv_net.py)."""
import dataclasses
import warnings

import pytest
import torch
from omegaconf import OmegaConf

import pipeline.ops.cconv as cconv
from pipeline import config
from pipeline.bench.ops import bench_scene
from pipeline.errors import ConfigError
from pipeline.model import integrate
from pipeline.model.cconv_net import ChunkedGeometry, CConvNet
from pipeline.model.factory import build_model
from pipeline.ops import ConvOptions, _ext, cconv_apply, cconv_geometry, radius_search
from pipeline.ops.options import Bf16BackwardError
from pipeline.model import checkpoint

_ext.load()
OPS = torch.ops.lfcc
BF16_TOL = 1.6e-2  # torch.testing's rtol for bfloat16: 2^-6, a few roundings of 2^-9
STEP_TOL = 1e-2  # measured 1.4e-3 to 1.9e-3 (three seeds, 1000 particles, untrained weights)
DT, GRAVITY = 0.02, [0.0, -9.81, 0.0]


@pytest.fixture
def native_bf16(monkeypatch):
    """As on a CPU with AVX512-BF16 / AMX: bf16 is not replaced by fp32 (the GEMMs are emulated here)."""
    monkeypatch.setattr(cconv, "bf16_supported", lambda: True)


def sample(cin: int, cout: int, seed: int = 0, interpolation: str = "linear"):
    g = torch.Generator().manual_seed(seed)
    inp, out = torch.rand(400, 3, generator=g), torch.rand(250, 3, generator=g)
    options = dataclasses.replace(ConvOptions(), interpolation=interpolation)
    geo = cconv_geometry(inp, out, 0.5, radius_search(inp, out, 0.25), options)
    filters = (torch.rand(4, 4, 4, cin, cout, generator=g) - 0.5) * 0.1
    return filters, torch.randn(400, cin, generator=g), geo


def apply(filters, feats, geo, bf16: bool):
    nb = geo.neighbors
    return OPS.cconv_apply(filters, feats, geo.corner_index, geo.corner_weight, nb.index, nb.row_splits, bf16)


# rows of 64 and 96 channels are sorted by tap (8 taps per pair, 1 (nearest), or zero weights (linear_border));
# rows of 3 channels run as 4 with a zero channel
@pytest.mark.parametrize("cin, cout, interpolation", [(3, 32, "linear"), (4, 32, "linear"), (96, 64, "linear"),
                                                      (64, 64, "linear"), (64, 32, "nearest"),
                                                      (96, 32, "linear_border")])
def test_bf16_apply_agrees_with_fp32_to_bf16_tolerance(cin, cout, interpolation):
    filters, feats, geo = sample(cin, cout, interpolation=interpolation)
    fp32, bf16 = apply(filters, feats, geo, False), apply(filters, feats, geo, True)
    assert bf16.dtype == torch.float32 and bf16.shape == fp32.shape
    err = float((bf16 - fp32).abs().max() / fp32.abs().max())
    assert 0 < err < BF16_TOL  # rounded (not silently fp32), within bf16's tolerance


def test_bf16_leaves_the_features_first_layer_in_fp32():
    filters, feats, geo = sample(64, 3)  # the network's last layer: 4 Cout <= Cin
    assert torch.equal(apply(filters, feats, geo, True), apply(filters, feats, geo, False))


def test_bf16_apply_has_no_backward_and_says_to_train_in_fp32():
    filters, feats, geo = sample(96, 64)
    filters.requires_grad_()
    out = apply(filters, feats, geo, True)
    with pytest.raises(Bf16BackwardError, match=r"bf16=True has no backward: train .* in fp32"):
        out.sum().backward()
    with torch.no_grad():  # inference does not ask for one
        apply(filters, feats, geo, True)


def test_bf16_takes_float32_only():
    filters, feats, geo = sample(4, 8)
    with pytest.raises(RuntimeError, match="bf16=True takes float32"):
        OPS.cconv_apply(filters.double(), feats.double(), geo.corner_index, geo.corner_weight.double(),
                        geo.neighbors.index, geo.neighbors.row_splits, True)


def test_opcheck_bf16_apply():
    filters, feats, geo = sample(6, 5)
    nb = geo.neighbors
    torch.library.opcheck(OPS.cconv_apply.default, (filters, feats, geo.corner_index, geo.corner_weight,
                                                    nb.index, nb.row_splits, True),
                          test_utils=("test_schema", "test_faketensor", "test_autograd_registration"))


def test_without_native_bf16_precision_bf16_runs_fp32_with_one_warning(monkeypatch):
    monkeypatch.setattr(cconv, "bf16_supported", lambda: False)
    monkeypatch.setattr(cconv, "_warned_bf16", [])
    filters, feats, geo = sample(96, 64)
    with pytest.warns(UserWarning, match="no native bf16 .* runs in fp32"):
        out = cconv_apply(filters, feats, geo, precision="bf16")
    assert torch.equal(out, cconv_apply(filters, feats, geo))
    with warnings.catch_warnings():  # once per process
        warnings.simplefilter("error")
        cconv_apply(filters, feats, geo, precision="bf16")


def test_bf16_torch_backend_agrees_with_the_compiled_one(native_bf16):
    filters, feats, geo = sample(96, 64)
    compiled = cconv_apply(filters, feats, geo, precision="bf16")
    vectorised = cconv_apply(filters, feats, geo, backend="torch", precision="bf16")
    assert float((compiled - vectorised).abs().max() / compiled.abs().max()) < BF16_TOL


def nets(**shape):
    torch.manual_seed(0)
    net = CConvNet().eval()
    other = CConvNet(config.ModelConfig(**shape)).eval()
    other.load_state_dict(net.state_dict())
    return net, other


def test_a_bf16_step_stays_within_a_percent_of_the_fp32_step(native_bf16):
    pos, vel, box, normals = bench_scene(1000)
    net, net16 = nets(precision="bf16")
    assert all(getattr(net16, name).precision == "bf16" for name in ("conv0_fluid", "conv1", "conv2", "conv3"))
    with torch.no_grad():
        x, _, counts = integrate.step(net, pos, vel, box, normals, None, DT, GRAVITY)
        x16, _, counts16 = integrate.step(net16, pos, vel, box, normals, None, DT, GRAVITY)
    pos_star, _ = integrate.predict(pos, vel, DT, GRAVITY)
    dx, dx16 = x - pos_star, x16 - pos_star
    err = float((dx16 - dx).abs().max() / dx.abs().max())
    assert 0 < err < STEP_TOL
    assert torch.equal(counts, counts16)  # the search and geometry stay fp32


@pytest.mark.parametrize("chunk", [1, 3, 64, 250])
def test_a_chunked_frame_gives_the_whole_frames_bits(chunk):
    pos, vel, box, normals = bench_scene(600)
    net, chunked = nets(chunk_queries=chunk)
    with torch.no_grad():
        assert isinstance(chunked.geometry(pos, box).fluid, ChunkedGeometry)
        assert torch.equal(chunked(pos, vel, box, normals), net(pos, vel, box, normals))
        whole = integrate.step(net, pos, vel, box, normals, None, DT, GRAVITY)
        parts = integrate.step(chunked, pos, vel, box, normals, None, DT, GRAVITY)
    assert all(torch.equal(a, b) for a, b in zip(whole, parts))  # positions, velocities, neighbour counts


def test_a_chunked_layer_convolves_only_the_input_points_its_rows_use():
    pos, vel, box, normals = bench_scene(600)
    net = CConvNet(config.ModelConfig(chunk_queries=100))
    g = net.geometry(pos, box).fluid
    chunks = list(g.chunks())
    assert [(s, e) for s, e, _, _ in chunks] == [(s, min(s + 100, 600)) for s in range(0, 600, 100)]
    whole = radius_search(pos, pos, 0.5 * net.config.extent, ignore_query_point=True)
    for s, e, used, geo in chunks:
        rows = whole.index[whole.row_splits[s]:whole.row_splits[e]]
        assert torch.equal(used, torch.unique(rows)) and torch.equal(used[geo.neighbors.index], rows)
    assert torch.equal(g.neighbors.counts, whole.counts)


def test_a_frame_within_one_chunk_runs_whole():
    pos, _, box, _ = bench_scene(50)
    assert not isinstance(CConvNet(config.ModelConfig(chunk_queries=50)).geometry(pos, box).fluid, ChunkedGeometry)


@pytest.mark.parametrize("key, value", [("precision", "fp16"), ("chunk_queries", -1)])
def test_bad_runtime_settings_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=f"model.{key}"):
        config.ModelConfig(**{key: value})


def test_a_checkpoint_runs_at_the_command_lines_precision_and_chunking(tmp_path):
    """Precision and chunking are not part of the weights: the running config's model keys win."""
    stored = OmegaConf.structured(config.TrainStageConfig)
    net = build_model(stored.model)
    path = tmp_path / "last.pt"
    config_dict = OmegaConf.to_container(stored)
    del config_dict["model"]["precision"]  # as a checkpoint written before the key existed
    torch.save({"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "model": net.state_dict(),
                "optimizer": {}, "scheduler": {}, "iteration": 1, "epoch": 0, "taken": 0, "run_id": None,
                "config": config_dict}, path)
    running = OmegaConf.structured(config.EvalStageConfig)
    running.model.precision, running.model.chunk_queries = "bf16", 500
    tm, source = checkpoint.load_model(running, str(path))
    assert source == str(path)
    assert (tm.net.config.precision, tm.net.config.chunk_queries, tm.net.conv1.precision) == ("bf16", 500, "bf16")
    assert tm.config["model"]["precision"] == "bf16"  # what eval records is what ran
    assert checkpoint.trained_model(path).net.config.precision == "fp32"


def test_training_refuses_bf16():
    from pipeline.train.loop import train

    cfg = OmegaConf.structured(config.TrainStageConfig)
    cfg.model.precision = "bf16"
    with pytest.raises(ConfigError, match="model.precision=bf16 is for eval, rollout and sweeps"):
        train(cfg, None)


def test_a_sweeps_learned_point_trains_without_its_runtime_keys():
    from pipeline.report.sweep import training_overrides

    overrides = ["model.precision=bf16", "+model.chunk_queries=4096", "model.channels=[64,64,64,3]", "train=demo"]
    assert training_overrides(overrides) == ["model.channels=[64,64,64,3]", "train=demo"]
