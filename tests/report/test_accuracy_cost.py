"""What accuracy costs in time: restarts of DFSPH from a stored run, their spread, and the scaling fit."""
import math

import numpy as np
import pytest

from conftest import SilentBar
from pipeline.config import SolverConfig
from pipeline.groundtruth import jobs
from pipeline.report import scaling, sweep
from pipeline.scenes.spec import Body, SceneSpec



def falling_cube(frames: int) -> SceneSpec:
    """About 200 particles that hit the floor of the small box at ~0.1 s and splash."""
    return SceneSpec("cube", "test", 0, "box_small", [Body("cube", 0.3, np.eye(3).tolist(), [0.1, 0.2, 0.0],
                                                           [0.5, 0.0, 0.0])], 0.025, 1000.0, (frames - 1) / 50, 50,
                     {"viscosity": {"method": "weiler_2018", "coefficient": 0.01, "boundary_coefficient": 0.0},
                      "surface_tension": None, "vorticity": None, "drag": None})


def _restart(tmp_path, spec, solver, ref, start, solver_state):
    job = tmp_path / f"restart-{solver_state}"
    job.mkdir()
    task = {"restart": {"source": str(ref), "start": start, "frames": 2, "solver_state": solver_state}}
    result = jobs.run_worker(job, spec, solver, "k", 300, SilentBar(), task)
    assert result["status"] == "ok", result.get("error")
    got, want = np.load(job / "positions.npy"), np.load(ref / "positions.npy")[start:start + 3]
    assert got.shape == want.shape and np.array_equal(got[0], want[0])
    return [float(np.linalg.norm(got[k].astype(np.float64) - want[k], axis=1).mean() * 1000) for k in (1, 2)]


def test_a_dfsph_restart_from_its_own_stored_state_reproduces_it(tmp_path):
    """Restarted mid-splash from its stored frame with the recorded solver state (particle order, the pressure
    and viscosity solvers' warm starts), the run reproduces itself to 1e-3 mm (measured: ~1e-4 mm); from the
    frame alone it does not (the warm starts restart at zero)."""
    spec = falling_cube(frames=13)
    solver = {**SolverConfig(time_step="fixed", dt=0.002).__dict__}
    ref = tmp_path / "ref"
    ref.mkdir()
    result = jobs.run_worker(ref, spec, solver, "k", 300, SilentBar(), {"record_state": [9]})
    assert result["status"] == "ok", result.get("error")
    with np.load(ref / "solver_state.npz") as z:
        assert {"9/id", "9/p / rho^2", "9/p_v / rho^2", "9/velocity difference", "9/time step size"} <= set(z.files)
    floor = _restart(tmp_path, spec, solver, ref, 9, solver_state=True)
    frames_only = _restart(tmp_path, spec, solver, ref, 9, solver_state=False)
    assert max(floor) < 1e-3, floor
    assert frames_only[1] > 10 * max(floor[1], 1e-4), (floor, frames_only)


def test_a_restart_from_a_frame_without_recorded_state_says_so(tmp_path):
    spec = falling_cube(frames=4)
    solver = {**SolverConfig(time_step="fixed", dt=0.004).__dict__}
    ref = tmp_path / "ref"
    ref.mkdir()
    assert jobs.run_worker(ref, spec, solver, "k", 300, SilentBar(), {"record_state": [1]})["status"] == "ok"
    job = tmp_path / "restart"
    job.mkdir()
    task = {"restart": {"source": str(ref), "start": 2, "frames": 1, "solver_state": True}}
    result = jobs.run_worker(job, spec, solver, "k", 300, SilentBar(), task)
    assert result["status"] == "failed" and "no solver state at frame 2" in result["error"]


def test_spread_of_restart_errors():
    s = sweep.spread([1.0, 2.0, 3.0, 4.0, None, math.nan])
    assert s["mean"] == pytest.approx(2.5) and s["std"] == pytest.approx(math.sqrt(1.25))
    assert s["p10"] == pytest.approx(1.3) and s["p90"] == pytest.approx(3.7)
    assert s["count"] == 4 and s["nonfinite"] == 1
    assert sweep.error_keys([10, 5, 2, 1]) == ["n1_mm", "n2_mm", "h5_mm", "h10_mm"]


def test_scaling_fit_recovers_a_known_exponent_and_crossover():
    rng = np.random.default_rng(0)
    counts = np.array([1000, 4000, 16000, 32000])
    solver = 2e-3 * counts ** 1.25 * np.exp(rng.normal(0, 0.01, len(counts)))  # 1 % timing noise
    learned = 0.05 * counts ** 0.9
    f, g = scaling.fit_power_law(counts, solver), scaling.fit_power_law(counts, learned)
    assert f["exponent"] == pytest.approx(1.25, abs=0.02) and g["exponent"] == pytest.approx(0.9, abs=1e-9)
    assert g["coefficient"] == pytest.approx(0.05, rel=1e-6)
    n = scaling.crossover(f, g)  # 2e-3 n^1.25 = 0.05 n^0.9  ->  n = 25^(1 / 0.35)
    assert n == pytest.approx(25 ** (1 / 0.35), rel=0.1)
    assert scaling.crossover(g, g) is None


def test_scaling_cube_has_about_the_asked_particle_count():
    spec = falling_cube(frames=4)
    for n in (1000, 4000):
        got = len(scaling.cube_spec(spec, "box", n, 6).initial_state()[0])
        assert abs(got - n) / n < 0.15, got
