"""One scene in its own process: `python -m pipeline.groundtruth.worker JOB_DIR`.

JOB_DIR holds spec.json and solver.json; the worker writes the solver's scene file,
the container mesh, the frames (positions, velocities, density, sorted by particle
id), the network's boundary particles, and result.json last (the completion mark).
A crash, a non-finite value or a wrong solver set-up ends it with a non-zero status.

An optional task.json changes what it does:
- {"record_state": [frames]}: also writes solver_state.npz, the solver's state at those
  frames beyond the frames themselves (splishsplash.Simulation.solver_state);
- {"restart": {"source": JOB, "start": n, "frames": k, "solver_state": bool}}: a restart
  from frame n of the finished run in JOB (its positions and velocities, and with
  solver_state its recorded solver state), run to frame n + k; writes the frames n..n+k.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.groundtruth import effects as fx
from pipeline.groundtruth import splishsplash as sph
from pipeline.paths import atomic_write_text
from pipeline.scenes import boundary, containers
from pipeline.scenes.spec import SceneSpec, validate

ARRAYS = ("positions", "velocities", "density", "boundary_points", "boundary_normals")


class _Solver:
    """The solver config as attributes (solver.json holds the resolved SolverConfig)."""

    def __init__(self, d: dict):
        self.__dict__.update(d)


def save_array(path: Path, a: np.ndarray) -> None:
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, a)
    tmp.replace(path)


def _set_up(job: Path, spec: SceneSpec, solver, n: int) -> tuple["sph.Simulation", dict]:
    """The solver for this scene, its set-up read back and checked against what was asked for."""
    container = containers.get(spec.container)
    verts, faces = container.mesh()
    containers.write_obj(job / "container.obj", verts, faces)
    scene = sph.scene_config(spec, solver, job / "container.obj", n)
    atomic_write_text(job / "scene.json", json.dumps(scene, indent=1))
    sim = sph.Simulation(job / "scene.json", job / "solver-output", sph.stop_time(spec),
                         solver.dt if solver.time_step == "fixed" else None)
    active = sim.active_methods()
    expected = fx.expected_methods(spec.effects)
    if active != expected:
        raise RuntimeError(f"the solver runs effect methods {active}, the scene asks for {expected}")
    setup = sim.check_setup(sph.expected_setup(spec, solver))
    wanted = fx.expected_parameters(spec.effects)
    parameters = sim.active_parameters(wanted)
    if not _same(parameters, wanted):
        raise RuntimeError(f"the solver runs effect parameters {parameters}, the scene asks for {wanted}")
    return sim, {"solver_methods": active, "solver_setup": setup, "solver_parameters": parameters,
                 "threads": int(solver.threads)}


class _Recorder:
    """on_frame for Simulation.run: frames kept (float32, sorted by id), finiteness checked, wall times."""

    def __init__(self, spec: SceneSpec, first: int, last: int, n: int, sim=None, record_state=()):
        count = last - first + 1
        self.first, self.times, self.sim, self.record = first, np.arange(spec.num_frames) / spec.fps, sim, set(record_state)
        self.out = {k: np.zeros((count, n, 3), np.float32) for k in ("positions", "velocities")}
        self.out["density"] = np.zeros((count, n), np.float32)
        self.stamps = np.zeros(count)
        self.solver_state: dict[str, np.ndarray] = {}
        self.total = spec.num_frames

    def __call__(self, k: int, state: dict) -> None:
        i = k - self.first
        self.stamps[i] = time.perf_counter()
        for key, name in (("position", "positions"), ("velocity", "velocities"), ("density", "density")):
            if not np.isfinite(state[key]).all():
                raise FloatingPointError(f"non-finite {key} at frame {k} (t = {self.times[k]:.3f} s)")
            self.out[name][i] = state[key]
        if k in self.record:
            self.solver_state |= {f"{k}/{name}": v for name, v in self.sim.solver_state().items()}
        print(f"LFCC_PROGRESS {i + 1} {len(self.stamps)}", flush=True)


def simulate(job: Path) -> dict:
    spec = SceneSpec.load(job / "spec.json")
    solver = _Solver(json.loads((job / "solver.json").read_text()))
    task = json.loads((job / "task.json").read_text()) if (job / "task.json").exists() else {}
    validate(spec)
    if "restart" in task:
        return restart(job, spec, solver, task["restart"])
    pos0, vel0 = spec.initial_state()
    frames, n = spec.num_frames, len(pos0)
    start = time.perf_counter()
    sim, checked = _set_up(job, spec, solver, n)
    sim.set_state(pos0, vel0)
    rec = _Recorder(spec, 0, frames - 1, n, sim, task.get("record_state", ()))
    sim.run(rec.times, rec)
    solver_s = time.perf_counter() - start
    stamps, out = rec.stamps, rec.out
    # frame 1 comes after the boundary map is built: time steps alone from there on
    stepping_s = float(stamps[-1] - stamps[1]) if frames > 2 else solver_s
    stepped = (frames - 2) / spec.fps if frames > 2 else spec.duration
    sim.close()
    out["density"][0] = out["density"][1]  # the solver computes density on its first step
    container = containers.get(spec.container)
    points, normals = boundary.sample_surface(*container.mesh(), spec.particle_radius, spec.seed)
    out["boundary_points"], out["boundary_normals"] = points, normals
    for name in ARRAYS:
        save_array(job / f"{name}.npy", out[name])
    if rec.solver_state:
        np.savez(job / "solver_state.tmp.npz", **rec.solver_state)
        (job / "solver_state.tmp.npz").replace(job / "solver_state.npz")
    compression = np.clip(out["density"][1:] / spec.density - 1, 0, None).mean(1)
    return {"status": "ok", "scene_id": spec.scene_id, "particles": n, "frames": frames,
            "boundary_particles": len(points), "solver_s": solver_s, "setup_s": float(stamps[1] - start),
            "stepping_s": stepping_s, "wall_s_per_sim_s": stepping_s / stepped,
            "max_mean_compression": float(compression.max()) if len(compression) else 0.0,
            "fraction_outside": containers.fraction_outside(container, out["positions"], spec.particle_radius),
            **checked}


def restart(job: Path, spec: SceneSpec, solver, task: dict) -> dict:
    """From frame `start` of a finished run, `frames` frames on (fewer at the sequence's end)."""
    source, first = Path(task["source"]), int(task["start"])
    last = min(first + int(task["frames"]), spec.num_frames - 1)
    positions = np.load(source / "positions.npy", mmap_mode="r")
    velocities = np.load(source / "velocities.npy", mmap_mode="r")
    state = None
    if task.get("solver_state"):
        with np.load(source / "solver_state.npz") as z:
            prefix = f"{first}/"
            state = {k[len(prefix):]: z[k] for k in z.files if k.startswith(prefix)}
        if not state:
            raise RuntimeError(f"{source}/solver_state.npz holds no solver state at frame {first}")
    sim, checked = _set_up(job, spec, solver, positions.shape[1])
    sim.restore(np.asarray(positions[first]), np.asarray(velocities[first]), state)
    rec = _Recorder(spec, first, last, positions.shape[1])
    sim.run(rec.times, rec, first=first, last=last)
    sim.close()
    for name in ("positions", "velocities"):
        save_array(job / f"{name}.npy", rec.out[name])
    # the first step after set-up builds the boundary map: timed from the first restarted frame on
    steps = rec.stamps[1:]
    stepping_s = float(steps[-1] - steps[0]) if len(steps) > 1 else math.nan
    return {"status": "ok", "scene_id": spec.scene_id, "particles": int(positions.shape[1]), "start": first,
            "last": last, "stepping_s": stepping_s, "stepped_frames": max(0, len(steps) - 1), **checked}


def _same(active: dict[str, dict[str, float]], wanted: dict[str, dict[str, float]]) -> bool:
    """Equal up to the solver's float32."""
    return active.keys() == wanted.keys() and all(
        math.isclose(active[e][k], v, rel_tol=1e-6, abs_tol=1e-9) for e in wanted for k, v in wanted[e].items())


def main() -> int:
    job = Path(sys.argv[1])
    try:
        result = simulate(job)
    except Exception as err:  # the parent records the failure with this scene's log
        print(f"LFCC_ERROR {type(err).__name__}: {err}", flush=True)
        return 1
    atomic_write_text(job / "result.json", json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
