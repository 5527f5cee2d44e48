"""`lfcc rollout`: emitters, removal, guards, exports read back by their libraries, dlf weights, the suite."""
from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import run_lfcc, tiny_checkpoint
from pipeline.errors import NonFiniteState
from pipeline.config import ModelConfig
from pipeline.model.cconv_net import CConvNet
from pipeline.model.dlf_weights import to_dlf
from pipeline.scenes.world import GRAVITY
from pipeline.rollout.export import Exporter
from pipeline.rollout.measure import Measures
from pipeline.rollout.simulate import GUARD_OFFSET, BoundaryGuard, Guards, Rollout
from pipeline.rollout.run import PRESETS, load_scene
from pipeline.scenes.spec import Body, Emitter, SceneSpec, validate

EYE = np.eye(3).tolist()
SMALL = ModelConfig(channels=[4, 4, 4, 3])


def scene(bodies, container="box", duration=0.2, **kw) -> SceneSpec:
    spec = SceneSpec("t", "test", 0, container, bodies, 0.025, 1000.0, duration, 50, {}, **kw)
    validate(spec)
    return spec


def cube(y=0.5, v=(0.0, 0.0, 0.0), scale=0.2, x=0.0) -> Body:
    return Body("cube", scale, EYE, [x, y, 0.0], list(v))


def zero_net(shape=SMALL) -> CConvNet:
    """No correction at all: the step is gravity alone, so every position is known in closed form."""
    net = CConvNet(shape)
    for p in net.parameters():
        torch.nn.init.zeros_(p)
    return net.eval()


def lift_net(shape=None, lift=0.05) -> CConvNet:
    """A model built to fail: a constant correction of `lift` m upwards every step (energy from nowhere)."""
    net = zero_net(shape)
    with torch.no_grad():
        net.dense3.bias[1] = 128 * lift  # the network's output is h3 / 128
    return net


def test_emitters_add_their_layers_at_their_times():
    nozzle = Emitter("square", 0.06, [0.0, 2.0, 0.0], [0.0, -1.0, 0.0], 1.0, rate=10.0, start=0.1, stop=0.35)
    disc = Emitter("disc", 0.06, [0.5, 2.0, 0.0], [1.0, 0.0, 0.0], 3.0, start=0.3)  # a jet: 3 / 0.05 = 60 layers/s
    spec = scene([], duration=0.4, emitters=[nozzle, disc])
    frames = list(Rollout(zero_net(), spec, "cpu").frames())
    emitted = {f.index: f.emitted for f in frames if f.emitted}
    # square: 3 x 3 lattice points per layer at t = 0.1, 0.2, 0.3 (frames 5, 10, 15); disc: 5 points per layer
    # leaving at 0.3 + j / 60, each added at the first frame (every 0.02 s) at or after that time
    assert emitted == {5: 9, 10: 9, 15: 9 + 5, 16: 5, 17: 5, 18: 5, 19: 5, 20: 10}
    assert len(frames[-1].ids) == 27 + 5 * 7 and frames[-1].ids.tolist() == list(range(62))
    jet = frames[16]
    assert np.allclose(jet.vel[-5:], [3.0, 0.0, 0.0])
    # the layer that left at 0.3 + 1/60 s has travelled 3 m/s for the rest of the frame
    assert np.allclose(jet.pos[-5:, 0], 0.5 + 3.0 * (0.32 - (0.3 + 1 / 60)), atol=1e-5)


def test_particles_leaving_are_removed_and_counted():
    spec = scene([cube(y=0.3, v=(0.0, -10.0, 0.0))], duration=0.2)
    rollout = Rollout(zero_net(), spec, "cpu")
    measures = Measures(rollout.domain, spec.particle_radius)
    frames = [f for f in rollout.frames()]
    for f in frames:
        measures.add(f)
    floor = rollout.floor
    assert floor == pytest.approx(-0.05 * 4.0)
    y0, _ = spec.initial_state()
    t = np.arange(len(frames)) / spec.fps
    y = y0[:, 1][None] - 10.0 * t[:, None] + 0.5 * GRAVITY[1] * t[:, None] ** 2  # gravity alone: exact
    gone_by = (y < floor).cumsum(0) > 0
    expected = np.diff(gone_by.sum(1), prepend=0)
    assert [len(f.removed) for f in frames] == expected.tolist()
    assert expected.sum() == len(y0)  # everything falls through a network that corrects nothing
    assert measures.rows[-1]["removed_total"] == len(y0) and measures.rows[-1]["left_total"] == 1.0
    k = int(np.argmax(expected > 0))
    assert set(frames[k].removed.tolist()) == set(np.nonzero(gone_by[k] & ~gone_by[k - 1])[0].tolist())

    boxed = Rollout(zero_net(), scene([cube(y=0.5, v=(3.0, 0.0, 0.0))]), "cpu",
                    domain_box=[[-0.5, -1.0, -0.5], [0.5, 4.0, 0.5]])
    sideways = list(boxed.frames())
    assert sum(len(f.removed) for f in sideways) > 0 and len(sideways[-1].ids) < len(sideways[0].ids)


class PlantedNaN(torch.nn.Module):
    """The zero network, except that particles `which` get a NaN correction on call `at`."""

    def __init__(self, at: int, which: list[int]):
        super().__init__()
        self.inner, self.at, self.which, self.calls = zero_net(), at, which, 0
        self.config = self.inner.config

    def geometry(self, pos, box):
        return self.inner.geometry(pos, box)

    def forward(self, *args, **kwargs):
        self.calls += 1
        delta = self.inner(*args, **kwargs)
        if self.calls == self.at:
            delta = delta.clone()
            delta[self.which] = float("nan")
        return delta


def test_a_planted_nan_stops_the_rollout_naming_frame_and_particles():
    spec = scene([cube()])
    with pytest.raises(NonFiniteState, match=r"frame 3 .*ids 2, 5$") as err:
        list(Rollout(PlantedNaN(3, [2, 5]), spec, "cpu").frames())
    assert err.value.frame == 3 and err.value.particles == [2, 5] and err.value.exit_code == 1


def test_clamps_are_off_by_default_and_bound_speed_and_correction():
    spec = scene([cube(y=1.0)])
    free = list(Rollout(lift_net(SMALL, lift=0.2), spec, "cpu").frames(5))
    assert np.linalg.norm(free[-1].vel, axis=1).max() > 9.0  # 0.2 m per step = 10 m/s upwards
    capped = list(Rollout(lift_net(SMALL, lift=0.2), spec, "cpu", Guards(max_speed=1.0)).frames(5))
    assert np.linalg.norm(capped[-1].vel, axis=1).max() <= 1.0 + 1e-5
    small = list(Rollout(lift_net(SMALL, lift=0.2), spec, "cpu", Guards(max_correction=0.01)).frames(1))
    assert np.abs(small[1].pos[:, 1] - free[1].pos[:, 1]).max() == pytest.approx(0.19, abs=1e-5)


def test_the_boundary_guard_puts_particles_back_inside_without_their_into_wall_velocity():
    spec = scene([cube()])
    domain = spec.domain()
    guard = BoundaryGuard(domain, *domain.boundary_particles(spec.particle_radius, spec.seed), spec.particle_radius)
    pos = np.array([[1.05, 0.5, 0.0],     # past the x = 1 wall, moving out
                    [1.02, 0.5, 0.3],     # past it, moving back in
                    [0.3, -0.04, 0.2],    # under the floor
                    [1.03, -0.02, -0.5],  # past the wall and under the floor: a corner
                    [0.0, 0.5, 0.0]], np.float32)  # inside: untouched
    vel = np.array([[2.0, -1.0, 0.5], [-3.0, 0.0, 0.0], [0.1, -5.0, 0.0], [1.0, -2.0, 0.5], [1.0, 2.0, 3.0]],
                   np.float32)
    before = pos.copy(), vel.copy()
    p, v, moved = guard(pos, vel)
    assert moved.tolist() == [True, True, True, True, False]
    assert domain.inside(p).all() and np.array_equal(pos, before[0]) and np.array_equal(vel, before[1])
    inset = GUARD_OFFSET * spec.particle_radius
    assert p[0] == pytest.approx([1 - inset, 0.5, 0.0], abs=1e-5) and v[0] == pytest.approx([0.0, -1.0, 0.5])
    assert p[1, 0] == pytest.approx(1 - inset, abs=1e-5) and v[1] == pytest.approx([-3.0, 0.0, 0.0])  # inwards: kept
    assert p[2] == pytest.approx([0.3, inset, 0.2], abs=1e-5) and v[2] == pytest.approx([0.1, 0.0, 0.0])
    assert p[3] == pytest.approx([1 - inset, inset, -0.5], abs=1e-5) and v[3] == pytest.approx([0.0, 0.0, 0.5])
    assert np.array_equal(p[4], pos[4]) and np.array_equal(v[4], vel[4])


def test_the_boundary_guard_brings_back_particles_far_past_slanted_corners():
    spec = scene([cube()], container="slanted_x")  # its floor meets the x = -1 wall at an acute angle
    domain = spec.domain()
    guard = BoundaryGuard(domain, *domain.boundary_particles(spec.particle_radius, spec.seed), spec.particle_radius)
    low, high = domain.bounds()
    rng = np.random.default_rng(0)
    pos = rng.uniform(low - 2.0, high + 2.0, (600, 3)).astype(np.float32)
    p, _, moved = guard(pos, rng.normal(size=(600, 3)).astype(np.float32))
    assert moved.sum() > 300 and domain.inside(p).all()


def test_the_boundary_guard_is_off_by_default_and_keeps_a_falling_cube_in_the_box():
    falling = scene([cube(y=0.3, v=(0.0, -10.0, 0.0))], duration=0.2)
    off = list(Rollout(zero_net(), falling, "cpu", Guards(boundary_guard=False)).frames())
    default = list(Rollout(zero_net(), falling, "cpu").frames())
    assert all(np.array_equal(a.pos, b.pos) and np.array_equal(a.ids, b.ids) for a, b in zip(off, default))
    assert sum(f.guarded for f in off) == 0 and sum(len(f.removed) for f in off) == len(off[0].ids)
    on = Rollout(zero_net(), falling, "cpu", Guards(boundary_guard=True))
    measures = Measures(on.domain, falling.particle_radius)
    frames = [f for f in on.frames()]
    for f in frames:
        measures.add(f)
    assert sum(len(f.removed) for f in frames) == 0 and len(frames[-1].ids) == len(frames[0].ids)
    assert all(on.domain.inside(f.pos).all() for f in frames) and measures.rows[-1]["left_total"] == 0.0
    assert frames[2].guarded > 0 and [r["guarded"] for r in measures.rows] == [f.guarded for f in frames]
    assert frames[-1].vel[:, 1].min() > -1.0  # the guarded ones lost their downward speed (the rest still fall)
    # inside the box, away from the walls, the guard touches nothing
    calm = scene([cube(y=1.0)], duration=0.1)
    guarded = list(Rollout(zero_net(), calm, "cpu", Guards(boundary_guard=True)).frames())
    for a, b in zip(guarded, Rollout(zero_net(), calm, "cpu").frames()):
        assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel) and a.guarded == 0


def test_exports_read_back_to_the_same_positions(tmp_path):
    import meshio
    from plyfile import PlyData

    spec = scene([cube(y=0.3, v=(0.0, -10.0, 0.0)), cube(y=0.5, x=0.5)], duration=0.1)
    frames = list(Rollout(zero_net(), spec, "cpu").frames())
    assert len(frames[-1].ids) < len(frames[0].ids)  # some particles removed: ids must survive
    run = Exporter(tmp_path / "a", ["npz", "ply", "vtk"], "run")
    per_frame = Exporter(tmp_path / "b", ["npz"], "frame")
    for f in frames:
        run.add(f)
        per_frame.add(f)
    assert [p.name for p in run.close()] == ["rollout.npz", "rollout.pvd"]
    per_frame.close()
    npz = np.load(tmp_path / "a" / "rollout.npz")
    for f in frames:
        name = f"frame_{f.index:05d}"
        assert np.array_equal(npz["positions"][f.index, f.ids], f.pos)
        assert npz["present"][f.index].sum() == len(f.ids)
        one = np.load(tmp_path / "b" / "npz" / f"{name}.npz")
        assert np.array_equal(one["pos"], f.pos) and np.array_equal(one["ids"], f.ids)
        ply = PlyData.read(str(tmp_path / "a" / "ply" / f"{name}.ply"))["vertex"]
        assert np.array_equal(np.stack([ply["x"], ply["y"], ply["z"]], 1), f.pos)
        assert np.array_equal(np.stack([ply["vx"], ply["vy"], ply["vz"]], 1), f.vel)
        assert np.array_equal(ply["id"], f.ids)
        vtu = meshio.read(tmp_path / "a" / "vtk" / f"{name}.vtu")
        assert np.array_equal(vtu.points.astype(np.float32), f.pos)
        assert np.array_equal(vtu.point_data["velocity"].astype(np.float32), f.vel)
    series = ET.parse(tmp_path / "a" / "rollout.pvd").getroot().find("Collection")
    listed = [(d.get("file"), float(d.get("timestep"))) for d in series]
    assert listed == [(f"vtk/frame_{f.index:05d}.vtu", pytest.approx(f.time)) for f in frames]
    assert not list(tmp_path.rglob(".*tmp*"))  # every file renamed into place


def test_presets_are_valid_scene_specs_and_old_specs_keep_their_json():
    names = sorted(p.stem for p in PRESETS.glob("*.json"))
    assert len(names) >= 12
    specs = {n: load_scene(n) for n in names}
    assert specs["emitter_fill"].emitters and specs["emitter_obstacle"].obstacles
    assert specs["obj_container"].container.endswith("hexagon.obj")
    assert specs["default_1000"].num_frames == 1001 and specs["drop_box_offset_1000"].offset[0] == 1000
    plain = scene([cube()])
    assert not {"offset", "obstacles", "emitters", "allow_outside"} & set(json.loads(plain.to_json()))
    assert SceneSpec.from_dict(json.loads(specs["emitter_obstacle"].to_json())) == specs["emitter_obstacle"]


def test_scene_domains_and_emitters_are_checked():
    from pipeline.scenes.spec import Obstacle, SpecError

    block = PRESETS / "block.obj"
    inside = scene([cube(y=1.5)], obstacles=[Obstacle(str(block), 1.0, EYE, [0.0, 0.5, 0.0])])
    assert inside.domain().inside(np.array([[0.0, 0.5, 0.0], [0.0, 1.5, 0.0], [0.0, 0.5, 0.5]])).tolist() == \
        [False, True, True]
    with pytest.raises(SpecError, match="inside an obstacle"):
        scene([cube(y=0.5)], obstacles=[Obstacle(str(block), 1.0, EYE, [0.0, 0.5, 0.0])])
    with pytest.raises(SpecError, match="emitter 0 shape 'hose'"):
        scene([cube()], emitters=[Emitter("hose", 0.1, [0, 1, 0], [0, -1, 0], 1.0)])
    with pytest.raises(SpecError, match="emitter 0 at .* outside the container"):
        scene([cube()], emitters=[Emitter("disc", 0.1, [0, 5, 0], [0, -1, 0], 1.0)])
    with pytest.raises(SpecError, match="does not fit"):
        scene([cube(x=0.95)])
    scene([cube(x=0.95)], allow_outside=True)


@pytest.mark.slow
def test_lfcc_rollout_runs_dlf_weights_like_the_model_they_came_from(tmp_path):
    torch.manual_seed(0)
    net = CConvNet().eval()
    torch.save(to_dlf(net.state_dict()), tmp_path / "weights.pt")
    spec = scene([cube(y=0.4, scale=0.2)], duration=0.1,
                 emitters=[Emitter("disc", 0.06, [0.3, 0.6, 0.0], [0, -1, 0], 1.0, rate=25.0)])
    spec.save(tmp_path / "scene.json")
    r = run_lfcc("rollout", f"rollout.checkpoint=dlf:{tmp_path / 'weights.pt'}",
                 f"rollout.scene={tmp_path / 'scene.json'}", "rollout.export=[npz]", "rollout.render=true",
                 "rollout.render_every=2", "rollout.viewer=true", root=tmp_path / "out")
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "out" / "rollouts" / "published-reference-weights" / "t"
    npz = np.load(out / "rollout.npz")
    for f in Rollout(net, spec, "cpu").frames():
        assert np.allclose(npz["positions"][f.index, f.ids], f.pos, atol=1e-6)
    assert sorted(p.name for p in (out / "png").glob("*.png")) == [f"frame_{k:05d}.png" for k in (0, 2, 4)]
    with Image.open(out / "rollout.gif") as gif:
        assert gif.n_frames == 3
    data = re.search(r'id="data">(.*?)</script>', (out / "viewer.html").read_text(), re.S).group(1)
    assert json.loads(data)["frames"] == list(range(6))  # every frame, not only those drawn
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert summary["emitted"] == 5 * 3 and summary["first_nonfinite"] is None  # layers at t = 0, 0.04, 0.08
    assert "| emitted, removed | 15, 0 |" in r.stdout


@pytest.mark.slow
def test_stability_suite_passes_the_ground_truth_and_fails_a_model_built_to_fail(tmp_path):
    torch.save(to_dlf(lift_net().state_dict()), tmp_path / "lift.pt")
    scene([cube(y=0.5, v=(0.0, -3.0, 0.0))], duration=0.4).save(tmp_path / "drop.json")
    scene([cube(y=0.5)], duration=0.4, emitters=[Emitter("disc", 0.06, [0.5, 1.0, 0], [0, -1, 0], 1.0)]).save(
        tmp_path / "jet.json")
    r = run_lfcc("rollout", "+suite=smoke", f"rollout.checkpoint=dlf:{tmp_path / 'lift.pt'}",
                 f"rollout.suite.scenes=[{tmp_path / 'drop.json'},{tmp_path / 'jet.json'}]", "rollout.suite.at_rest=[]",
                 "rollout.suite.twins=[]", "rollout.viewer=true",
                 "rollout.suite.max_frames=15", root=tmp_path / "out")
    assert r.returncode == 1, r.stderr[-3000:]
    assert "cases failed" in r.stderr and "drop (learned)" in r.stderr
    result = json.loads((tmp_path / "out" / "rollouts" / "published-reference-weights" / "smoke" /
                         "stability.json").read_text())
    cases = {(c["scene"], c["simulator"]): c for c in result["cases"]}
    assert cases["drop", "groundtruth"]["status"] == "pass"
    assert cases["jet", "groundtruth"]["status"] == "n/a" and "emitters" in cases["jet", "groundtruth"]["reason"]
    failed = cases["drop", "learned"]
    assert failed["status"] == "fail"
    growth = next(f for f in failed["failures"] if f["check"] == "energy_growth")
    assert growth["frame"] > 0 and growth["particles"] and f"at frame {growth['frame']}" in growth["message"]
    assert "| fail |" in r.stdout and "learned only: the solver cannot take emitters" in r.stdout
    pictures = [p.name for p in (tmp_path / "out" / "rollouts" / "published-reference-weights" / "smoke" / "png")
                .glob("*.png")]
    assert "drop-learned.png" in pictures and "drop-groundtruth.png" not in pictures
    suite = tmp_path / "out" / "rollouts" / "published-reference-weights" / "smoke"
    learned = "published reference weights"  # the suite's viewers: both sides where both ran
    for name, sides in (("drop", [learned, "DFSPH ground truth"]), ("jet", [learned])):
        data = json.loads(re.search(r'id="data">(.*?)</script>', (suite / "viewer" / f"{name}.html").read_text(),
                                    re.S).group(1))
        assert [s["name"] for s in data["sides"]] == sides and data["frames"] == list(range(16))


def test_a_moved_scene_is_compared_with_its_twin_frame_by_frame():
    from pipeline.rollout.stability import twin_difference

    rng = np.random.default_rng(0)
    twin = [rng.random((5, 3)) for _ in range(3)]
    offset = [1000.0, 0.0, 1000.0]
    ids = np.arange(5)
    moved = [(x + offset).astype(np.float32) for x in twin]
    moved[2][3, 1] += 0.004  # one particle 4 mm off at frame 2; particle 0 gone from the twin there
    d = twin_difference(offset, lambda k: (ids, moved[k], moved[k]),
                        lambda k: (ids[1:] if k == 2 else ids, twin[k][1:] if k == 2 else twin[k], twin[k]), 2)
    ulp = 1000 * float(np.spacing(np.float32(1000.0)))  # mm: float32 rounding 1000 m out
    assert d["frame0_max_mm"] <= ulp and d["max_mm"]["frame"] == 2 and d["particles"] == 4
    assert d["max_mm"]["value"] == pytest.approx(4.0, abs=2 * ulp)
    assert [r["particles"] for r in d["per_frame"]] == [5, 5, 4] and d["first_over_mm"] == 2


def test_lfcc_rollout_names_a_missing_scene_and_the_presets(tmp_path):
    r = run_lfcc("rollout", "rollout.scene=no_such_scene", root=tmp_path)
    assert r.returncode == 2 and "neither a file nor a preset" in r.stderr and "floor_impact_10" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "rollouts").exists()
    r = run_lfcc("rollout", "rollout.scene=rest_in_box", root=tmp_path)  # no model trained under this config
    assert r.returncode == 2 and "no checkpoint at" in r.stderr
    r = run_lfcc("rollout", "+suite=smoke", "rollout.suite.scenes=[drop_box]", "rollout.suite.at_rest=[]",
                 root=tmp_path)
    assert r.returncode == 2 and "rollout.suite.twins names scenes not in rollout.suite.scenes" in r.stderr
    assert "rollout.suite.twins=[]" in r.stderr


@pytest.mark.slow
def test_a_trained_models_rollout_is_a_run_nested_under_its_training_run(evaluated):
    import mlflow
    from mlflow.tracking import MlflowClient

    
    out, store, _ = evaluated
    run_id = torch.load(tiny_checkpoint(out), weights_only=True)["run_id"]
    r = run_lfcc("rollout", f"rollout.checkpoint=runs:/{run_id}", "rollout.scene=particle_pair", "rollout.frames=3",
                 "rollout.export=[ply]", root=out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert len(list((out / "rollouts" / "default" / "particle_pair" / "ply").glob("*.ply"))) == 4
    mlflow.set_tracking_uri(f"sqlite:///{out / 'mlflow.db'}")
    client = MlflowClient()
    rollouts = client.search_runs([client.get_run(run_id).info.experiment_id], "tags.`lfcc.stage` = 'rollout'")
    assert len(rollouts) == 1 and rollouts[0].data.tags["mlflow.parentRunId"] == run_id
    logged = {a.path for a in client.list_artifacts(rollouts[0].info.run_id, "rollout")}
    assert {"rollout/summary.json", "rollout/frames.csv"} <= logged
