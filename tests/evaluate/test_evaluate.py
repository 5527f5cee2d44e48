"""Evaluation: metrics against hand-computed cases, the protocol's frame alignment, and `lfcc eval` end to end."""
import json
import math
import time

import numpy as np
import pytest
import torch

from conftest import run_lfcc, tiny_checkpoint
from pipeline import metrics
from pipeline.evaluate import protocol
from pipeline.store.scene import Scene
from pipeline.evaluate.stage import summarize
from pipeline.model.cconv_net import CConvNet
from pipeline.model.integrate import correct, predict
from pipeline.scenes.world import GRAVITY
from pipeline.scenes import containers


R = 0.025


class ConstantDelta(CConvNet):
    """The real network's geometry, but a fixed correction Δx (nan from step `nan_at` on)."""

    def __init__(self, delta, nan_at=None):
        super().__init__()
        self.delta, self.nan_at, self.calls = torch.tensor(delta, dtype=torch.float32), nan_at, 0

    def forward(self, pos, vel, box, box_normals, viscosity=None, geometry=None):
        self.calls += 1
        d = self.delta.expand_as(pos).clone()
        return d.fill_(math.nan) if self.nan_at is not None and self.calls >= self.nan_at else d


DT = 1 / 50  # the scene's frame interval


def ballistic_scene(frames=12) -> Scene:
    """Ground truth made by the learned step's own integrator with Δx = 0, so a zero correction is exact."""
    g = torch.Generator().manual_seed(0)
    pos = torch.rand(60, 3, generator=g) * 0.3 + torch.tensor([-0.15, 0.5, -0.15])
    vel = torch.rand(60, 3, generator=g) - 0.5
    ps, vs = [pos], [vel]
    for _ in range(frames - 1):
        star, _ = predict(ps[-1], vs[-1], DT, GRAVITY)
        p, v = correct(ps[-1], star, torch.zeros_like(star), DT)
        ps.append(p)
        vs.append(v)
    box = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    return Scene("s0", torch.stack(ps).numpy(), torch.stack(vs).numpy(), box, torch.ones_like(box), 0.0,
                          containers.get("box"), R, DT, GRAVITY)


def test_known_displacements_give_known_errors():
    gt = torch.rand(50, 3)
    assert metrics.mean_distance_mm(gt, gt) == 0.0
    assert metrics.mean_distance_mm(gt + torch.tensor([0.003, 0.0, 0.0]), gt) == pytest.approx(3.0, rel=1e-4)
    half = gt.clone()
    half[:25] += torch.tensor([0.0, 0.003, 0.004])  # 5 mm for half of them, 0 for the rest
    assert metrics.mean_distance_mm(half, gt) == pytest.approx(2.5, rel=1e-4)


def test_chamfer_by_hand():
    a = torch.tensor([[0.0, 0.0, 0.0]])
    b = torch.tensor([[0.003, 0.0, 0.0], [0.001, 0.0, 0.0]])
    # a -> b: 1 mm; b -> a: (3 + 1) / 2 = 2 mm; symmetric mean: 1.5 mm
    assert metrics.chamfer_mm(a, b) == pytest.approx(1.5)
    perm = torch.rand(40, 3)
    assert metrics.chamfer_mm(perm[torch.randperm(40)], perm) == 0.0  # a point cloud, order does not matter


def test_density_kinetic_energy_and_leaks_by_hand():
    lone = torch.zeros(1, 3)
    # one particle: W(0, 4r) (2r)^3 = 8 / (pi 64 r^3) * 8 r^3 = 1 / pi
    assert float(metrics.relative_density(lone, R)[0]) == pytest.approx(1 / math.pi, rel=1e-5)
    grid = torch.stack(torch.meshgrid(*[torch.arange(9.0)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2 * R
    centre = int(np.argmin(((grid - 8 * R) ** 2).sum(1)))
    assert float(metrics.relative_density(grid, R)[centre]) == pytest.approx(1.0, abs=0.05)  # rest lattice
    assert metrics.compression(torch.tensor([0.9, 1.0, 1.2, 1.4])) == pytest.approx(0.15)
    assert metrics.kinetic_energy(torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])) == pytest.approx(6.25)
    box = containers.get("box")
    inside = np.array([[0.0, 0.5, 0.0]] * 4)
    leaked = np.vstack([inside, [[0.0, -0.5, 0.0]]])  # one particle below the floor
    assert containers.fraction_outside(box, inside, R) == 0.0
    assert containers.fraction_outside(box, leaked, R) == pytest.approx(0.2)


def test_protocol_frames_and_alignment():
    assert protocol.stride_frames(12, 5) == [0, 5]  # f + 2 must exist: 10 + 2 = 12 is past the end
    assert protocol.end_frames(12, 3) == [7, 8, 9]
    scene = ballistic_scene()
    exact = protocol.Stepper(ConstantDelta([0.0, 0.0, 0.0]), scene, "cpu")
    assert all(r["n1_mm"] < 1e-3 and r["n2_mm"] < 1e-3 for r in protocol.two_step_errors(exact, [0, 5]))
    rows, nonfinite, step_ms = protocol.rollout(exact, 5, [1, 10])
    assert nonfinite is None and [r["frame"] for r in rows] == list(range(1, 12))  # prediction k vs ground truth k
    assert max(r["error_mm"] for r in rows) < 1e-3 and all(t > 0 for t in step_ms)
    # a constant 1 mm correction: n+1 is 1 mm off; n+2 carries it in position and velocity: 3 mm
    off = protocol.Stepper(ConstantDelta([0.001, 0.0, 0.0]), scene, "cpu")
    r = protocol.two_step_errors(off, [0])[0]
    assert r["n1_mm"] == pytest.approx(1.0, rel=1e-3) and r["n2_mm"] == pytest.approx(3.0, rel=1e-3)
    rows, _, _ = protocol.rollout(off, 5, [])
    assert [round(x["error_mm"], 2) for x in rows[:4]] == [1.0, 3.0, 6.0, 10.0]  # k (k + 1) / 2 mm
    # rolling on from the same starts: n+4 is 10 mm off; past the sequence's end there is no value
    r0, r5, r9 = protocol.two_step_errors(off, [0, 5, 9], horizons=[4])
    assert r0["h4_mm"] == pytest.approx(10.0, rel=1e-3) and r5["h4_mm"] == pytest.approx(10.0, rel=1e-3)
    assert r9["h4_mm"] is None and r9["n2_mm"] == pytest.approx(3.0, rel=1e-3)  # frame 13 does not exist


def test_a_diverging_rollout_reports_its_first_non_finite_frame():
    scene = ballistic_scene()
    rows, nonfinite, _ = protocol.rollout(protocol.Stepper(ConstantDelta([0.0] * 3, nan_at=4), scene, "cpu"), 5, [])
    assert nonfinite == 4 and len(rows) == 3
    broken = protocol.Stepper(ConstantDelta([0.0] * 3, nan_at=1), scene, "cpu")
    assert all(math.isnan(r["n1_mm"]) and math.isnan(r["n2_mm"]) for r in protocol.two_step_errors(broken, [0, 5]))
    per_scene = {"frames": 12, "particles": 60, "first_nonfinite": nonfinite, "rollout": rows, "nstep": [],
                 "end": [], "rollout_step_ms": 1.0, "timing": {"inference_ms": 1.0, "nns_ms": 0.5}}
    s = summarize([per_scene], [1, 5, 20])
    assert s["h1_error_mm"] < 1e-3 and math.isnan(s["h5_error_mm"]) and "h20_error_mm" not in s
    assert s["diverged_scenes"] == 1 and s["first_nonfinite_frame"] == 4 and math.isnan(s["rollout_mean_mm"])


def test_two_step_errors_average_over_scene_frame_pairs():
    def scene(n1s):
        return {"frames": 12, "particles": 10, "first_nonfinite": None, "rollout": [{"frame": 1, "error_mm": 1.0,
                "outside": 0.0}], "nstep": [{"n1_mm": v, "n2_mm": 2 * v} for v in n1s], "end": [{"n1_mm": 1.0,
                "n2_mm": 1.0}], "rollout_step_ms": 1.0, "timing": {"inference_ms": 2.0, "nns_ms": 1.0}}

    s = summarize([scene([1.0, 3.0]), scene([5.0])], [1])
    assert s["n1_mm"] == pytest.approx(3.0) and s["n2_mm"] == pytest.approx(6.0)  # not the mean of scene means (3.5)


class Sleeping(protocol.Stepper):
    """A step that takes 20 ms and a search that takes 5 ms, counting the calls."""

    def __init__(self, scene):
        super().__init__(None, scene, "cpu")
        self.calls = {"step": 0, "search": 0}

    def __call__(self, pos, vel):
        self.calls["step"] += 1
        time.sleep(0.02)
        return pos, vel

    def search(self, pos, vel):
        self.calls["search"] += 1
        time.sleep(0.005)


def test_timing_measures_the_step_and_its_search_apart():
    stepper = Sleeping(ballistic_scene())
    t = protocol.timing(stepper, 5, repeats=3)
    assert stepper.calls == {"step": 3 + protocol.WARMUP, "search": 3 + protocol.WARMUP}  # warm-up untimed
    low, high = t["inference_range_ms"]
    assert 20 <= low <= t["inference_ms"] <= high < 1000  # the median of what was timed, in ms
    assert 5 <= t["nns_ms"] < 1000 and t["nns_ms"] < t["inference_ms"]
    assert t["particles"] == 60 and t["frame"] == 5


def test_timing_of_the_network_includes_its_search():
    t = protocol.timing(protocol.Stepper(CConvNet().eval(), ballistic_scene(), "cpu"), 5, repeats=3)
    assert 0 < t["nns_ms"] and 0 < t["inference_range_ms"][0] <= t["inference_ms"]


def test_the_gravity_only_baseline_has_no_search_to_time():
    with pytest.raises(TypeError, match="no network"):
        protocol.GravityOnly(ballistic_scene(), "cpu").search(None, None)


@pytest.mark.slow
def test_lfcc_eval_end_to_end_logs_with_the_models_run(evaluated):
    from mlflow.tracking import MlflowClient
    import mlflow

    out, store, stdout = evaluated
    assert "Table 1" in stdout and "Table 2" in stdout and "| default |" in stdout
    folder = out / "eval" / "demo-v1" / "default" / "test"
    result = json.loads((folder / "metrics.json").read_text())
    s = result["summary"]
    assert s["scenes"] == 1 and s["n1_mm"] > 0 and s["n2_mm"] > 0 and s["end_n1_mm"] > 0
    assert s["inference_ms"] > 0 and s["nns_ms"] > 0 and s["rollout_step_ms"] > 0
    assert result["meta"]["threads"] >= 1 and result["meta"]["device"] == "cpu"
    assert result["meta"]["trained_on"] == [] and "not held out" not in stdout  # its test split is its own
    frames = store.manifest()["scenes"][store.scenes("test")[0]]["frames"]
    assert len((folder / "rollout.csv").read_text().splitlines()) == frames  # header + frames 1 .. F-1
    state = torch.load(tiny_checkpoint(out), weights_only=True)
    mlflow.set_tracking_uri(f"sqlite:///{out / 'mlflow.db'}")
    client = MlflowClient()
    model_run = client.get_run(state["run_id"])
    assert model_run.data.metrics["eval_test_n1_mm"] == pytest.approx(s["n1_mm"])
    evals = client.search_runs([model_run.info.experiment_id], "tags.`lfcc.stage` = 'eval'")
    assert len(evals) == 1 and evals[0].data.tags["mlflow.parentRunId"] == state["run_id"]
    assert evals[0].data.tags["lfcc.held_out"] == "true"
    assert evals[0].data.metrics["n2_mm"] == pytest.approx(s["n2_mm"])


@pytest.mark.slow
def test_lfcc_eval_takes_a_model_from_its_mlflow_run(evaluated, tmp_path):
    out, store, _ = evaluated
    run_id = torch.load(tiny_checkpoint(out), weights_only=True)["run_id"]
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint=runs:/{run_id}", "eval.timing_repeats=1",
                 root=out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert list((out / "eval" / "downloads" / run_id).rglob("last.pt")) and "| default |" in r.stdout
    r = run_lfcc("eval", f"dataset.store={store.path}", "eval.checkpoint=runs:/0123456789abcdef", root=out)
    assert r.returncode == 2 and "has no artifact" in r.stderr


def test_lfcc_eval_without_a_model_says_what_to_do(tiny_data, tmp_path):
    root, store = tiny_data
    r = run_lfcc("eval", f"dataset.store={store.path}", "dataset.name=tiny", root=tmp_path / "none")
    assert r.returncode == 2 and "train this model first" in r.stderr
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint={tmp_path / 'nope.pt'}", root=tmp_path)
    assert r.returncode == 2 and "no such file" in r.stderr
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint={garbage}", root=tmp_path)
    assert r.returncode == 2 and "not a readable lfcc checkpoint" in r.stderr


@pytest.mark.slow
def test_lfcc_eval_takes_published_weights_as_dlf_and_scores_them_as_their_own_checkpoint(evaluated, tmp_path):
    from pipeline.model.dlf_weights import to_dlf

    out, store, _ = evaluated
    state = torch.load(tiny_checkpoint(out), weights_only=True)
    weights = tmp_path / "published.pt"
    torch.save(to_dlf(state["model"]), weights)
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint=dlf:{weights}", "eval.timing_repeats=1",
                 root=out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "| published reference weights |" in r.stdout
    ours = json.loads((out / "eval" / "demo-v1" / "default" / "test" / "metrics.json").read_text())["summary"]
    theirs = json.loads((out / "eval" / "demo-v1" / "published-reference-weights" / "test" / "metrics.json")
                        .read_text())
    for key in ("n1_mm", "n2_mm", "end_n1_mm", "end_n2_mm", "h10_error_mm"):
        assert theirs["summary"][key] == pytest.approx(ours[key], rel=1e-6), key
    assert len(theirs["meta"]["load_average"]) == 3
    assert theirs["meta"]["trained_on"] is None  # trained elsewhere: neither held out nor not


def test_lfcc_eval_names_the_scenes_a_model_trained_on(evaluated, tmp_path):
    out, store, _ = evaluated
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint={tiny_checkpoint(out)}", "eval.split=train",
                 "eval.timing_repeats=1", "eval.max_scenes=2", root=tmp_path)  # the shared root's runs stay as they are
    assert r.returncode == 0, r.stderr[-3000:]
    trained = store.scenes("train")[:2]
    assert f"2 of these scenes ({', '.join(trained)}) were drawn from the seed of a scene default trained on" in r.stdout
    folder = tmp_path / "eval" / "demo-v1" / "default" / "train"
    assert json.loads((folder / "metrics.json").read_text())["meta"]["trained_on"] == trained
    assert "not held out" in (folder / "tables.md").read_text()


def test_lfcc_eval_refuses_a_wrong_dlf_file(tiny_data, tmp_path):
    from pipeline.model.dlf_weights import to_dlf

    _, store = tiny_data
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint=dlf:{tmp_path / 'none.pt'}", root=tmp_path)
    assert r.returncode == 2 and "no such weights file" in r.stderr and "Traceback" not in r.stderr
    narrow = CConvNet().state_dict()
    narrow["conv1.kernel"] = narrow["conv1.kernel"][..., :8]
    torch.save(to_dlf(narrow), tmp_path / "narrow.pt")
    r = run_lfcc("eval", f"dataset.store={store.path}", f"eval.checkpoint=dlf:{tmp_path / 'narrow.pt'}", root=tmp_path)
    assert r.returncode == 2 and "conv1.kernel has shape" in r.stderr and "Traceback" not in r.stderr
