"""One scene in its own process: `python -m pipeline.groundtruth.worker JOB_DIR`.

JOB_DIR holds spec.json and solver.json; the worker writes the solver's scene file,
the container mesh, the frames (positions, velocities, density, sorted by particle
id), the network's boundary particles, and result.json last (the completion mark).
A crash, a non-finite value, a wrong solver set-up or a blow-up (particles leaving the
container, energy rising: `solver.max_outside_fraction`, `solver.max_energy_gain`) ends it
with a non-zero status, so the scene is recorded failed and never becomes training data.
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
from pipeline.scenes import containers
from pipeline.scenes.spec import SceneSpec, validate

ARRAYS = ("positions", "velocities", "density", "boundary_points", "boundary_normals")


class _Solver:
    """The solver config as attributes (solver.json holds the resolved SolverConfig)."""

    def __init__(self, d: dict):
        self.__dict__.update(d)


class BlowUp(Exception):
    """The solver's frames are not physical: the scene must not become training data."""


def energy_per_mass(pos: np.ndarray, vel: np.ndarray, floor: float) -> float:
    """Mean kinetic + potential energy per unit mass (J/kg), heights from the container's lowest point."""
    return float(0.5 * (vel.astype(np.float64) ** 2).sum(1).mean() + sph.GRAVITY * (pos[:, 1] - floor).mean())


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
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, a)
    tmp.replace(path)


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


def simulate(job: Path) -> dict:
    spec = SceneSpec.load(job / "spec.json")
    solver = _Solver(json.loads((job / "solver.json").read_text()))
    validate(spec)
    reason = unsupported(spec)
    if reason:
        raise ValueError(f"the ground truth cannot take this scene: {reason}")
    scene_domain = spec.domain()
    verts, faces = scene_domain.container_mesh()
    containers.write_obj(job / "container.obj", verts, faces)
    pos0, vel0 = spec.initial_state()
    scene = sph.scene_config(spec, solver, job / "container.obj", len(pos0))
    atomic_write_text(job / "scene.json", json.dumps(scene, indent=1))
    frames = spec.num_frames
    times = np.arange(frames) / spec.fps
    n = len(pos0)
    out = {k: np.zeros((frames, n, 3), np.float32) for k in ("positions", "velocities")}
    out["density"] = np.zeros((frames, n), np.float32)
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
    sim.set_state(pos0, vel0)
    start = time.perf_counter()
    stamps, gains = np.zeros(frames), np.zeros(frames)
    initial_energy = energy_per_mass(pos0, vel0, scene_domain.bounds()[0][1])

    def on_frame(k: int, state: dict) -> None:
        stamps[k] = time.perf_counter()
        gains[k] = check_frame(k, times[k], state, scene_domain, spec.particle_radius, solver, initial_energy)
        for key, name in (("position", "positions"), ("velocity", "velocities"), ("density", "density")):
            out[name][k] = state[key]
        print(f"LFCC_PROGRESS {k + 1} {frames}", flush=True)

    sim.run(times, on_frame)
    solver_s = time.perf_counter() - start
    # frame 1 comes after the boundary map is built: time steps alone from there on
    stepping_s = float(stamps[-1] - stamps[1]) if frames > 2 else solver_s
    stepped = (frames - 2) / spec.fps if frames > 2 else spec.duration
    sim.close()
    out["density"][0] = out["density"][1]  # the solver computes density on its first step
    points, normals = scene_domain.boundary_particles(spec.particle_radius, spec.seed)
    out["boundary_points"], out["boundary_normals"] = points, normals
    for name in ARRAYS:
        save_array(job / f"{name}.npy", out[name])
    compression = np.clip(out["density"][1:] / spec.density - 1, 0, None).mean(1)
    return {"status": "ok", "scene_id": spec.scene_id, "particles": n, "frames": frames,
            "boundary_particles": len(points), "solver_s": solver_s, "setup_s": float(stamps[1] - start),
            "stepping_s": stepping_s, "wall_s_per_sim_s": stepping_s / stepped,
            "max_mean_compression": float(compression.max()) if len(compression) else 0.0,
            "fraction_outside": containers.fraction_outside(scene_domain, out["positions"], spec.particle_radius),
            "max_energy_gain": float(gains.max()),
            "solver_methods": active, "solver_setup": setup, "solver_parameters": parameters,
            "threads": int(solver.threads)}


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
