"""lfcc estimate: viscosity by gradient descent through the network (the paper's Table 3)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from conftest import run_lfcc
from pipeline.config import EstimateConfig, ModelConfig
from pipeline.estimate.optimize import Bounds, ViscosityLoss, initial_values, loss_surface, optimise
from pipeline.store.scene import Scene
from pipeline.model.cconv_net import CConvNet
from pipeline.model.integrate import step

TRUE_NU = 0.17
DT, GRAVITY = 1 / 50, (0.0, -9.81, 0.0)


def toy_net() -> CConvNet:
    """A viscosity network whose output depends strongly on nu (its nu input weights scaled up)."""
    torch.manual_seed(0)
    net = CConvNet(ModelConfig(use_viscosity=True)).double()
    with torch.no_grad():
        net.dense0_fluid.weight[:, 4] *= 20.0
        net.conv0_fluid.kernel[..., 4, :] *= 20.0
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def observed(net, frames: int = 6) -> Scene:
    """A 4x4x4 block over a floor, its frames simulated by `net` itself at nu = TRUE_NU."""
    g = np.arange(4) * 0.05
    pos = np.stack(np.meshgrid(g, g + 0.1, g, indexing="ij"), -1).reshape(-1, 3)
    fx, fz = np.meshgrid(np.arange(-4, 8) * 0.05, np.arange(-4, 8) * 0.05, indexing="ij")
    box = np.stack([fx.ravel(), np.zeros(fx.size), fz.ravel()], 1)
    normals = np.tile([0.0, 1.0, 0.0], (len(box), 1))
    p, v = torch.from_numpy(pos), torch.zeros(len(pos), 3, dtype=torch.float64)
    box_t, normals_t = torch.from_numpy(box), torch.from_numpy(normals)
    ps, vs = [p.numpy()], [v.numpy()]
    with torch.no_grad():
        for _ in range(frames - 1):
            p, v, _ = step(net, p, v, box_t, normals_t, torch.tensor(TRUE_NU, dtype=torch.float64), DT, GRAVITY)
            ps.append(p.numpy())
            vs.append(v.numpy())
    return Scene("toy", np.stack(ps), np.stack(vs), box_t, normals_t, TRUE_NU, None, 0.025, DT, GRAVITY)


def ecfg(**changes):
    return OmegaConf.structured(EstimateConfig(**{"starts": 3, "steps": 2, "start_frames": [0, 2], **changes}))


@pytest.mark.slow
def test_lbfgs_converges_to_the_true_viscosity_from_several_starts():
    net = toy_net()
    loss_fn = ViscosityLoss(net, observed(net), [0, 2], 2, True, "cpu")
    for initial in (0.02, 0.28):
        trace = optimise(loss_fn, Bounds(0.0, 0.5), initial, ecfg(iterations=20))
        assert trace.status != "diverged"
        assert trace.estimate == pytest.approx(TRUE_NU, rel=0.001), trace.nu[-5:]
        assert trace.loss[-1] < 1e-3 * trace.loss[0]


def test_the_loss_surface_has_its_minimum_at_the_true_viscosity():
    net = toy_net()
    surface = loss_surface(ViscosityLoss(net, observed(net), [0, 2], 2, True, "cpu"), Bounds(0.0, 0.5), 12)
    nu, loss = zip(*surface)
    assert abs(nu[int(np.argmin(loss))] - TRUE_NU) <= 0.5 / 13  # within one grid spacing
    assert max(loss) > 100 * min(loss)  # the data do tell viscosities apart


class FrozenGeometry(torch.nn.Module):
    """The network with its convolution geometry computed from recorded positions: the loss that
    features-only gradients (no gradient through the geometry) are the exact derivative of."""

    def __init__(self, net):
        super().__init__()
        self.net, self.config, self.recorded, self.calls = net, net.config, [], None

    def geometry(self, pos, box):
        if self.calls is None:
            self.recorded.append(pos.detach().clone())
        else:
            pos, self.calls = self.recorded[self.calls], self.calls + 1
        return self.net.geometry(pos, box)

    def forward(self, *args, **kwargs):
        return self.net(*args, **kwargs)


def test_the_loss_gradient_matches_finite_differences_through_positions():
    net = toy_net()
    loss_fn = ViscosityLoss(net, observed(net), [0, 1], 3, True, "cpu")
    bounds = Bounds(0.0, 0.5)
    theta = torch.tensor(bounds.theta(0.09), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: loss_fn(bounds.nu(t)), (theta,), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_features_only_gradient_matches_finite_differences_with_the_geometry_held():
    net = toy_net()
    scene, bounds = observed(net), Bounds(0.0, 0.5)
    theta = torch.tensor(bounds.theta(0.09), dtype=torch.float64, requires_grad=True)
    frozen = FrozenGeometry(net)
    ViscosityLoss(frozen, scene, [0, 1], 3, False, "cpu")(bounds.nu(theta.detach()))  # records the geometry

    def held(t):
        frozen.calls = 0
        return ViscosityLoss(frozen, scene, [0, 1], 3, False, "cpu")(bounds.nu(t))

    assert torch.autograd.gradcheck(held, (theta,), eps=1e-6, atol=1e-6, rtol=1e-4)
    nu = bounds.nu(theta)
    ViscosityLoss(net, scene, [0, 1], 3, False, "cpu")(nu).backward()  # what lfcc estimate computes
    frozen_grad = torch.autograd.grad(held(theta), theta)[0]
    assert float(theta.grad) == pytest.approx(float(frozen_grad), rel=1e-10)


def test_position_gradients_change_the_gradient():
    """Through the geometry as well as the features: a different (fuller) gradient from step 2 on."""
    net = toy_net()
    scene = observed(net)
    grads = []
    for flag in (True, False):
        nu = torch.tensor(0.09, dtype=torch.float64, requires_grad=True)
        ViscosityLoss(net, scene, [0], 3, flag, "cpu")(nu).backward()
        grads.append(float(nu.grad))
    assert grads[0] != pytest.approx(grads[1], rel=1e-6)


def test_a_non_finite_loss_is_reported_as_diverged():
    net = toy_net()
    with torch.no_grad():
        net.dense3.bias[0] = float("nan")
    trace = optimise(ViscosityLoss(net, observed(toy_net()), [0], 2, True, "cpu"), Bounds(0.0, 0.5), 0.1, ecfg())
    assert trace.status == "diverged" and "non-finite loss" in trace.reason and trace.estimate is None


def test_initial_values_are_seeded_and_inside_the_range():
    cfg = ecfg(starts=10)
    a, b = initial_values(cfg, 0), initial_values(cfg, 0)
    assert a == b and a != initial_values(cfg, 1)
    assert all(0.01 <= v <= 0.3 for v in a) and len(a) == 10


@pytest.mark.parametrize("bad, expected", [("estimate.init_range=[0.0,0.3]", "strictly inside"),
                                           ("estimate.gradients=[geometry]", "estimate.gradients"),
                                           ("estimate.steps=0", "estimate.steps")])
def test_bad_settings_are_refused_naming_the_key(out_root, bad, expected):
    r = run_lfcc("estimate", bad)
    assert r.returncode == 2 and expected in r.stderr, r.stderr


def test_a_model_without_viscosity_input_is_refused(tiny_data, tmp_path):
    from pipeline.model.dlf_weights import to_dlf

    _, store = tiny_data
    weights = tmp_path / "dlf.pt"
    torch.save(to_dlf(CConvNet().state_dict()), weights)
    r = run_lfcc("estimate", f"dataset.store={store.path}", f"estimate.checkpoint=dlf:{weights}",
                 "estimate.start_frames=[0,3]", root=tmp_path / "out")  # steps that fit the 11-frame scenes
    assert r.returncode == 2 and "without viscosity as an input" in r.stderr, r.stderr
    assert not (tmp_path / "out" / "estimates").exists()


@pytest.mark.slow
def test_lfcc_estimate_end_to_end_writes_table3(tiny_data, tmp_path):
    """A viscosity model trained for 2 iterations on the tiny store, then `lfcc estimate` on its test scene."""
    _, store = tiny_data
    root = tmp_path / "out"
    common = [f"dataset.store={store.path}", "dataset.name=tiny", "model.use_viscosity=true",
              "tracking.run_name=visc"]
    r = run_lfcc("train", *common, "train.iterations=2", "train.batch_size=1", "train.shuffle_buffer=4",
                 "train.validate_every=100", root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    r = run_lfcc("estimate", *common, "estimate.starts=2", "estimate.iterations=2", "estimate.start_frames=[0,3]",
                 "estimate.surface_points=3", root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    out = next((root / "estimates" / "visc").iterdir())
    result = json.loads((out / "estimate.json").read_text())
    assert {s["mode"] for s in result["scenes"]} == {"positions", "features"}
    for s in result["scenes"]:
        assert s["true"] == pytest.approx(0.01) and s["starts"] == 2 and len(s["traces"]) == 2
        assert len(s["surface"]) == 3
        assert all(len(t["nu"]) == len(t["loss"]) for t in s["traces"])
    table = (out / "table3.md").read_text()
    assert "Avg. relative error % (ours, positions)" in table and "Avg. relative error % (ours, features)" in table
    assert (out / "loss.png").stat().st_size > 0
    assert "start 2/2" in r.stdout
    r = run_lfcc("report", root=root)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Table 3: viscosity estimation" in r.stdout


def test_a_rerun_reuses_finished_scene_results_with_the_same_settings(monkeypatch, tmp_path):
    """parts/<mode>/<scene>.json: kept when the settings match, recomputed when one changes."""
    from pipeline.estimate import stage

    net = toy_net()
    scene = observed(net)
    monkeypatch.setattr(stage, "load_scene", lambda store, sid, device: scene)
    cfg = OmegaConf.create({"estimate": OmegaConf.to_container(ecfg(starts=1, iterations=2, surface_points=0,
                                                                    gradients=["positions"]))})
    key = {"model": "toy", "steps": 2}
    first = stage.estimate_scene(net, None, "toy", 0, cfg, "cpu", tmp_path, key)
    calls = []
    monkeypatch.setattr(stage, "optimise", lambda *a: calls.append(a))
    again = stage.estimate_scene(net, None, "toy", 0, cfg, "cpu", tmp_path, key)
    assert not calls and again == json.loads(json.dumps(first))
    with pytest.raises(AttributeError):  # a changed setting: computed anew (here by the stub, which returns None)
        stage.estimate_scene(net, None, "toy", 0, cfg, "cpu", tmp_path, {**key, "steps": 3})
    assert calls


def test_start_frames_past_the_scene_are_refused_naming_the_key():
    from pipeline.errors import UserInputError

    net = toy_net()
    with pytest.raises(UserInputError, match=r"estimate.start_frames=\[9\].*below 3"):
        ViscosityLoss(net, observed(net), [9], 3, True, "cpu")
