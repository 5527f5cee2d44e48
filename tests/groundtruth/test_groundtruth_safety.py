"""Ground truth (pipeline/groundtruth/): specs whose id climbs out, blow-ups detected and failed alone."""
import json

import numpy as np
import pytest

from conftest import assert_intact, demo_spec, run_lfcc
from pipeline.groundtruth import jobs, worker
from pipeline.scenes import containers


def test_groundtruth_refuses_a_spec_whose_id_climbs_out(tmp_path, victim):
    """The real command on a spec edited by hand: exit 2, no job folder anywhere, victim intact."""
    root = tmp_path / "out"
    scenes = root / "scenes" / "demo"
    scenes.mkdir(parents=True)
    (scenes / "bad.json").write_text(json.dumps(demo_spec(scene_id="../../../victim")))
    (scenes / "index.json").write_text(json.dumps({"dataset": "demo", "seed": 0, "scenes": [
        {"scene_id": "bad", "split": "train", "file": "bad.json"}]}))
    r = run_lfcc("groundtruth", "dataset=demo", "scene=demo", "tracking=off", root=root)
    assert r.returncode == 2, r.stderr
    assert "not a safe name" in r.stderr and "Traceback" not in r.stderr
    assert_intact(victim)
    assert not (root / "groundtruth").exists()


class _Solver:
    max_outside_fraction = 0.01
    max_energy_gain = 1.0


def _state(pos, vel):
    return {"position": pos, "velocity": vel, "density": np.full(len(pos), 1000.0)}


def test_a_frame_that_leaks_or_gains_energy_is_a_blow_up():
    box = containers.get("box")
    rng = np.random.default_rng(0)
    pos = rng.uniform([-0.5, 0.5, -0.5], [0.5, 1.5, 0.5], (1000, 3))
    vel = np.zeros_like(pos)
    e0 = worker.energy_per_mass(pos, vel, 0.0)
    assert worker.check_frame(3, 0.06, _state(pos, vel), box, 0.025, _Solver, e0) == pytest.approx(0.0)
    leaked = pos.copy()
    leaked[:20, 1] = 9.0  # 2 % above the lid
    with pytest.raises(worker.BlowUp, match=r"2\.0 % of the particles left the container at frame 3.*"
                                            r"solver\.max_outside_fraction=0\.01"):
        worker.check_frame(3, 0.06, _state(leaked, vel), box, 0.025, _Solver, e0)
    fast = np.full_like(pos, 5.0)  # 37.5 J/kg of kinetic energy on top of ~10 J/kg potential
    with pytest.raises(worker.BlowUp, match=r"energy rose \d+ % above its initial value at frame 3.*"
                                            r"solver\.max_energy_gain=1\.0"):
        worker.check_frame(3, 0.06, _state(pos, fast), box, 0.025, _Solver, e0)
    with pytest.raises(FloatingPointError, match="non-finite velocity at frame 3"):
        worker.check_frame(3, 0.06, _state(pos, np.where(pos > 1.4, np.nan, vel)), box, 0.025, _Solver, e0)


@pytest.mark.slow
def test_groundtruth_fails_a_blown_up_scene_and_the_others_go_on(tmp_path):
    """The real solver, made coarse (particle walls, one 20 ms step a frame): a body thrown at the floor
    at 20 m/s goes through it and that scene fails with a clear error; the body at rest is ok."""
    root = tmp_path / "out"
    args = ["dataset=demo", "scene=demo", "dataset.num_train=2", "dataset.num_valid=0", "dataset.num_test=0",
            "dataset.duration=0.06", "scene.scale=[0.3,0.3]", "scene.bodies=[1,1]", "scene.containers=[box]",
            "tracking=off", "solver.boundary=akinci_2012", "solver.time_step=fixed", "solver.dt=0.02",
            "solver.max_iterations=1"]
    assert run_lfcc("scenes", *args, root=root).returncode == 0
    bad = root / "scenes" / "demo" / "demo-train-00001.json"
    d = json.loads(bad.read_text())
    d["bodies"][0]["velocity"] = [0.0, -20.0, 0.0]
    bad.write_text(json.dumps(d))
    r = run_lfcc("groundtruth", *args, root=root)
    assert r.returncode == 1, r.stderr
    assert "demo-train-00001 FAILED: BlowUp:" in r.stderr and "left the container" in r.stderr
    good = jobs.read_result(root / "groundtruth" / "demo" / "demo-train-00000")
    failed = jobs.read_result(root / "groundtruth" / "demo" / "demo-train-00001")
    assert good["status"] == "ok" and 0 <= good["max_energy_gain"] <= 1.0
    assert failed["status"] == "failed" and "solver.max_outside_fraction" in failed["error"]
