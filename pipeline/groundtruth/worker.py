"""One scene in its own process: `python -m pipeline.groundtruth.worker JOB_DIR`.

JOB_DIR holds spec.json and solver.json; the worker writes the solver's scene file,
the container mesh, the frames (positions, velocities, density, sorted by particle
id), the network's boundary particles, and result.json last (the completion mark).
A crash, a non-finite value, a wrong solver set-up or a blow-up (particles leaving the
container, energy rising: `solver.max_outside_fraction`, `solver.max_energy_gain`) ends it
with a non-zero status, so the scene is recorded failed and never becomes training data.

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
from pipeline.paths import atomic_file, atomic_write_text
from pipeline.scenes import containers
from pipeline.scenes.spec import SceneSpec, validate
from pipeline.scenes.world import GRAVITY

ARRAYS = ("positions", "velocities", "density", "boundary_points", "boundary_normals")


class _Solver:
    """The solver config as attributes (solver.json holds the resolved SolverConfig)."""

    def __init__(self, d: dict):
        self.__dict__.update(d)


class BlowUp(Exception):
    """The solver's frames are not physical: the scene must not become training data."""


def energy_per_mass(pos: np.ndarray, vel: np.ndarray, floor: float) -> float:
    """Mean kinetic + potential energy per unit mass (J/kg), heights from the container's lowest point."""
    return float(0.5 * (vel.astype(np.float64) ** 2).sum(1).mean() - GRAVITY[1] * (pos[:, 1] - floor).mean())


def check_frame(k: int, t: float, state: dict, container, radius: float, solver, initial_energy: float) -> float:
    """Raise BlowUp if frame k leaks particles or has gained energy; returns its energy gain over frame 0."""
    for key in ("position", "velocity", "density"):
        if not np.isfinite(state[key]).all():
            raise FloatingPointError(f"non-finite {key} at frame {k} (t = {t:.3f} s)")
    outside = containers.fraction_outside(container, state["position"], 2 * radius)
    if outside > solver.max_outside_fraction:
        raise BlowUp(f"{100 * outside:.1f} % of the particles left the container at frame {k} (t = {t:.3f} s; "
                     f"allowed: solver.max_outside_fraction={solver.max_outside_fraction})")
    gain = energy_per_mass(state["position"], state["velocity"], container.bounds()[0][1]) / initial_energy - 1
    if gain > solver.max_energy_gain:
        raise BlowUp(f"kinetic + potential energy rose {100 * gain:.0f} % above its initial value at frame {k} "
                     f"(t = {t:.3f} s; allowed: solver.max_energy_gain={solver.max_energy_gain}): the solver blew up")
    return gain


def save_array(path: Path, a: np.ndarray) -> None:
    with atomic_file(path) as tmp:
        np.save(tmp, a)


def unsupported(spec: SceneSpec) -> str | None:
    """Why the solver side cannot simulate this scene (None: it can); such scenes are learned-only."""
    if spec.emitters:
        return "emitters (the solver is given a fixed particle set)"
    if spec.obstacles:
        return "obstacles (the solver is given one wall mesh)"
    n = sum(len(p) for p in spec.body_particles())
    if n < sph.MIN_PARTICLES:
        return f"{n} particles (SPlisHSPlasH's fluid blocks hold at least {sph.MIN_PARTICLES})"
    return None


def _set_up(job: Path, spec: SceneSpec, solver, n: int) -> tuple["sph.Simulation", dict]:
    """The solver for this scene, its set-up read back and checked against what was asked for."""
    reason = unsupported(spec)
    if reason:
        raise ValueError(f"the ground truth cannot take this scene: {reason}")
    verts, faces = spec.domain().container_mesh()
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
    """on_frame for Simulation.run: frames kept (float32, sorted by id), finiteness checked, wall times;
    `guard(k, state)` (check_frame) may fail a blow-up and returns the frame's energy gain."""

    def __init__(self, spec: SceneSpec, first: int, last: int, n: int, sim=None, record_state=(), guard=None):
        count = last - first + 1
        self.guard, self.gains = guard, np.zeros(count)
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
        if self.guard is not None:
            self.gains[i] = self.guard(k, state)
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
    scene_domain = spec.domain()
    initial_energy = energy_per_mass(pos0, vel0, scene_domain.bounds()[0][1])
    rec = _Recorder(spec, 0, frames - 1, n, sim, task.get("record_state", ()),
                    guard=lambda k, state: check_frame(k, k / spec.fps, state, scene_domain, spec.particle_radius,
                                                       solver, initial_energy))
    sim.run(rec.times, rec)
    solver_s = time.perf_counter() - start
    stamps, out = rec.stamps, rec.out
    # frame 1 comes after the boundary map is built: time steps alone from there on
    stepping_s = float(stamps[-1] - stamps[1]) if frames > 2 else solver_s
    stepped = (frames - 2) / spec.fps if frames > 2 else spec.duration
    sim.close()
    out["density"][0] = out["density"][1]  # the solver computes density on its first step
    points, normals = scene_domain.boundary_particles(spec.particle_radius, spec.seed)
    out["boundary_points"], out["boundary_normals"] = points, normals
    for name in ARRAYS:
        save_array(job / f"{name}.npy", out[name])
    if rec.solver_state:
        with atomic_file(job / "solver_state.npz") as tmp:
            np.savez(tmp, **rec.solver_state)
    compression = np.clip(out["density"][1:] / spec.density - 1, 0, None).mean(1)
    return {"status": "ok", "scene_id": spec.scene_id, "particles": n, "frames": frames,
            "boundary_particles": len(points), "solver_s": solver_s, "setup_s": float(stamps[1] - start),
            "stepping_s": stepping_s, "wall_s_per_sim_s": stepping_s / stepped,
            "max_mean_compression": float(compression.max()) if len(compression) else 0.0,
            "fraction_outside": containers.fraction_outside(scene_domain, out["positions"], spec.particle_radius),
            "max_energy_gain": float(rec.gains.max()), **checked}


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
