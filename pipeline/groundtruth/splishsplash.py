"""SPlisHSPlasH 2.19 (pysplishsplash): the only module that knows the solver's quirks (reference-notes §7).

- `import pysplishsplash` segfaults unless libGLdispatch is loaded first, globally.
- It finds resources through /proc/self/exe: the venv must be made with --copies, and
  outputDir is always given.
- Particles are z-sorted every 500 steps: frames are reordered by particle id.
- Frames land on the first step after each frame time unless the step is clipped to
  hit it: both the time step and the CFL bounds are set before each step.
- Fluid blocks are the only way to create particles without files; bodies of any
  shape are written into the particle buffers after set-up, with the particle count
  made exact by the block sizes.
- Bad input kills the process: callers validate first and run this in a worker process.
- A restart reproduces a run (~1e-4 mm) only with the run's particle order and warm-start
  fields restored (solver_state / restore), in a fresh process: re-entering runSimulation
  in one process keeps state we cannot reach and gives 10-25 mm (docs/bench/history.md).
"""
from __future__ import annotations

import ctypes
import glob
import math
import os
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.groundtruth import effects as fx
from pipeline.scenes.world import GRAVITY

BOUNDARY_METHODS = {"akinci_2012": 0, "koschier_2017": 1, "bender_2019": 2, "nogina_sellan_2026": 3}
EFFECT_GETTERS = {"viscosity": "getViscosityMethod", "surface_tension": "getSurfaceTensionMethod",
                  "vorticity": "getVorticityMethod", "drag": "getDragMethod"}
EFFECT_OBJECTS = {"viscosity": "getViscosityBase", "surface_tension": "getSurfaceTensionBase",
                  "vorticity": "getVorticityBase", "drag": "getDragBase"}
FAR_AWAY = 1000.0  # where the placeholder blocks are created before the real particles are written
TIME_TOLERANCE = 1e-5  # the solver's clock is float32
MIN_PARTICLES = 8  # the smallest lattice block the solver fills (2 x 2 x 2)
PAST_THE_END = 1e9  # a clock value past any stopAt
FRAME_FIELDS = ("position", "velocity")  # what a stored frame holds
TIME_STEP_KEY = "time step size"
# fields of 6-vectors and 6x6 matrices have no buffer view: read and written per particle through their method
PER_PARTICLE_FIELDS = {"viscosity lambda": ("getViscosityBase", "getViscosityLambda", "setViscosityLambda"),
                       "target strain rate": ("getViscosityBase", "getTargetStrainRate", "setTargetStrainRate"),
                       "viscosity factor": ("getViscosityBase", "getViscosityFactor", "setViscosityFactor")}


def import_solver():
    """pysplishsplash, with libGLdispatch loaded globally first (else the import segfaults)."""
    try:
        ctypes.CDLL("libGLdispatch.so.0", mode=ctypes.RTLD_GLOBAL)
    except OSError:
        import importlib.util

        spec = importlib.util.find_spec("pysplishsplash")
        bundled = glob.glob(str(Path(spec.origin).parent / "pysplishsplash.libs" / "libGLdispatch*")) if spec else []
        if not bundled:
            raise RuntimeError("libGLdispatch.so.0 not found: install libglvnd (Debian: libglvnd0) or "
                               "reinstall pysplishsplash") from None
        ctypes.CDLL(bundled[0], mode=ctypes.RTLD_GLOBAL)
    import pysplishsplash

    return pysplishsplash


def block_dims(n: int) -> list[tuple[int, int, int]]:
    """Lattice blocks (particles per axis, each >= 2: SPlisHSPlasH leaves a block one
    particle thick empty) holding exactly n particles: a cube, then at most one each of
    3x3xb, 2x3xc and 2x2xa."""
    def slab(k: int, per: int, dims) -> list:
        return [(*dims, k // per)] if k else []

    for s in range(max(2, int(round(n ** (1 / 3)))), 1, -1):
        rest = n - s ** 3
        if rest < 0:
            continue
        for b in [0, *range(2, rest // 9 + 1)]:
            for c in [0, *range(2, (rest - 9 * b) // 6 + 1)]:
                a4 = rest - 9 * b - 6 * c
                if a4 == 0 or (a4 % 4 == 0 and a4 >= 8):
                    return [(s, s, s)] + slab(9 * b, 9, (3, 3)) + slab(6 * c, 6, (2, 3)) + slab(a4, 4, (2, 2))
    raise ValueError(f"{n} fluid particles cannot be laid out in solver blocks; a scene needs at least "
                     f"{MIN_PARTICLES}")


def _fluid_blocks(n: int, radius: float) -> list[dict]:
    """Blocks whose lattices hold exactly n particles (SPlisHSPlasH fits round(size / 2r) - 1 per axis)."""
    d = 2 * radius
    blocks, y = [], FAR_AWAY
    for dims in block_dims(n):
        size = [(k + 1) * d for k in dims]
        blocks.append({"denseMode": 0, "start": [FAR_AWAY, y, FAR_AWAY],
                       "end": [FAR_AWAY + size[0], y + size[1], FAR_AWAY + size[2]],
                       "translation": [0, 0, 0], "scale": [1, 1, 1], "initialVelocity": [0, 0, 0], "id": "Fluid"})
        y += size[1] + 10 * d
    return blocks


def solver_radius(spec, solver_cfg) -> float:
    """The particle radius the solver is given. SPlisHSPlasH 2.19 gives each particle the volume
    (2 r)^3 and no way to set it; scaling r by rest_volume^(1/3) gives the volume
    rest_volume * (2 r)^3 (0.8 in the SPlisHSPlasH of the paper's data), and so its rest density,
    while our particles keep their 2 r lattice and the network its radius."""
    return spec.particle_radius * float(solver_cfg.rest_volume) ** (1 / 3)


def scene_config(spec, solver_cfg, mesh_file: Path, n_particles: int) -> dict:
    fixed = solver_cfg.time_step == "fixed"
    radius = solver_radius(spec, solver_cfg)
    return {
        "Configuration": {
            "particleRadius": radius, "simulationMethod": 4,
            "boundaryHandlingMethod": BOUNDARY_METHODS[solver_cfg.boundary],
            "cflMethod": 0 if fixed else 1, "cflFactor": solver_cfg.cfl_factor,
            "cflMaxTimeStepSize": solver_cfg.dt if fixed else solver_cfg.cfl_max_dt,
            "timeStepSize": solver_cfg.dt, "stopAt": stop_time(spec),
            "gravitation": list(GRAVITY), "enableVTKExport": False, "enablePartioExport": False,
            "enableRigidBodyExport": False, "enableStateExport": False,
            # 2.19 reads the pressure solver's settings only here (a "Simulation" block is ignored)
            "DFSPH": {"maxError": solver_cfg.max_error, "maxErrorV": solver_cfg.max_error_v,
                      "maxIterations": solver_cfg.max_iterations, "maxIterationsV": solver_cfg.max_iterations_v,
                      "enableDivergenceSolver": True},
        },
        "RigidBodies": [{"geometryFile": str(Path(mesh_file).resolve()), "translation": [0, 0, 0], "scale": [1, 1, 1],
                         "isDynamic": False, "isWall": True, "mapInvert": True, "mapThickness": 0.0,
                         "mapResolution": list(solver_cfg.map_resolution)}],
        "Materials": [fx.material(spec.effects, spec.density)],
        "FluidBlocks": _fluid_blocks(n_particles, radius),
    }


DFSPH_KEYS = ("maxError", "maxErrorV", "maxIterations", "maxIterationsV")


def expected_setup(spec, solver_cfg) -> dict[str, float]:
    radius = solver_radius(spec, solver_cfg)
    return {"boundary_method": BOUNDARY_METHODS[solver_cfg.boundary], "particle_radius": radius,
            "support_radius": 4 * radius, "particle_volume": (2 * radius) ** 3, "density0": float(spec.density),
            "maxError": solver_cfg.max_error, "maxErrorV": solver_cfg.max_error_v,
            "maxIterations": solver_cfg.max_iterations, "maxIterationsV": solver_cfg.max_iterations_v}


def _read_parameters(obj, keys) -> dict[str, float]:
    """Values of a solver object's parameters by their scene-file keys (SPlisHSPlasH's ParameterObject)."""
    ids = {obj.getName(i): i for i in range(obj.numParameters())}
    missing = [k for k in keys if k not in ids]
    if missing:
        raise RuntimeError(f"{type(obj).__name__} has no parameters {missing} (it has {sorted(ids)})")
    out = {}
    for key in keys:
        kind = obj.getType(ids[key])
        out[key] = float(obj.getValueFloat(ids[key]) if kind in (obj.FLOAT, obj.DOUBLE) else obj.getValueInt(ids[key]))
    return out


def stop_time(spec) -> float:
    """Half a frame past the last frame: the last frame time itself is always reached."""
    return spec.duration + 0.5 / spec.fps


class Simulation:
    """One scene in this process: set up, write the initial state, step to exact frame times."""

    def __init__(self, scene_file: Path, output_dir: Path, stop_at: float, fixed_dt: float | None):
        self.sph = import_solver()
        self.base = self.sph.Exec.SimulatorBase()
        output_dir.mkdir(parents=True, exist_ok=True)
        # absolute: the solver resolves a relative scene file against its executable's folder, not the cwd
        self.base.init(sceneFile=str(scene_file.resolve()), useGui=False, useCache=False,
                       outputDir=str(output_dir.resolve()),
                       initialPause=False, stopAt=stop_at)
        self.base.initSimulation()
        self.sim = self.sph.Simulation.getCurrent()
        self.tm = self.sph.TimeManager.getCurrent()
        self.fm = self.sim.getFluidModel(0)
        self.fixed_dt = fixed_dt
        self.cfl_max = self.sim.getValueFloat(self.sim.CFL_MAX_TIMESTEPSIZE)
        self.cfl_min = self.sim.getValueFloat(self.sim.CFL_MIN_TIMESTEPSIZE)

    def active_methods(self) -> dict[str, int]:
        return {name: int(getattr(self.fm, getter)()) for name, getter in EFFECT_GETTERS.items()}

    def active_parameters(self, wanted: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
        """The values the solver runs for the named parameters of each effect ({effect: {solver key: value}})."""
        return {effect: _read_parameters(getattr(self.fm, EFFECT_OBJECTS[effect])(), keys)
                for effect, keys in wanted.items()}

    def active_setup(self) -> dict[str, float]:
        """What the solver really runs, read back after set-up (unknown keys are ignored silently)."""
        ts = self.sim.getTimeStep()
        return {"boundary_method": int(self.sim.getBoundaryHandlingMethod()),
                "particle_radius": float(self.sim.getParticleRadius()),
                "support_radius": float(self.sim.getSupportRadius()),
                "particle_volume": float(self.fm.getVolume(0)), "density0": float(self.fm.getDensity0()),
                **_read_parameters(ts, DFSPH_KEYS)}

    def check_setup(self, expected: dict[str, float]) -> dict[str, float]:
        """The read-back set-up, or RuntimeError naming what differs from `expected`."""
        active = self.active_setup()
        wrong = {k: (active[k], v) for k, v in expected.items()
                 if not math.isclose(active[k], v, rel_tol=1e-5, abs_tol=1e-9)}
        if wrong:
            raise RuntimeError("the solver runs a set-up other than the one asked for: "
                               + ", ".join(f"{k} = {a} (asked {e})" for k, (a, e) in wrong.items()))
        return active

    def _buffer(self, name: str) -> np.ndarray:
        return np.asarray(self.fm.getFieldBuffer(name))

    def set_state(self, pos: np.ndarray, vel: np.ndarray) -> None:
        n = self.fm.numActiveParticles()
        if n != len(pos):
            raise RuntimeError(f"solver created {n} particles, the scene has {len(pos)}")
        ids = self._buffer("id")[:n]
        self._buffer("position")[:n] = pos[ids]
        self._buffer("velocity")[:n] = vel[ids]

    def state(self) -> dict[str, np.ndarray]:
        n = self.fm.numActiveParticles()
        order = np.argsort(self._buffer("id")[:n], kind="stable")
        return {k: self._buffer(k)[:n][order].copy() for k in ("position", "velocity", "density")}

    def run(self, frame_times: np.ndarray, on_frame: Callable[[int, dict], None], first: int = 0,
            last: int | None = None) -> None:
        """Calls on_frame(k, state) at every frame time from frame `first` (before its first step; the
        solver's clock is set to it) to frame `last` (default: the last); runSimulation can be re-entered."""
        last = len(frame_times) - 1 if last is None else last
        self.tm.setTime(float(frame_times[first]))
        on_frame(first, self.state())
        nxt = first + 1

        def after_step():
            nonlocal nxt
            if nxt > last:
                return
            t = self.tm.getTime()
            if t >= frame_times[nxt] - TIME_TOLERANCE:
                self.tm.setTime(float(frame_times[nxt]))  # no drift of the float32 clock
                on_frame(nxt, self.state())
                nxt += 1
                t = self.tm.getTime()
            if nxt > last:
                self.tm.setTime(PAST_THE_END)  # runSimulation returns once the clock is past stopAt
            else:
                self._clip_step(frame_times[nxt] - t)

        if nxt <= last:
            self._clip_step(frame_times[nxt] - self.tm.getTime())
            self.base.setTimeStepCB(after_step)
            self.base.runSimulation()
        if nxt <= last:
            raise RuntimeError(f"the solver stopped after frame {nxt - 1} of {first}..{last}")

    def solver_state(self) -> dict[str, np.ndarray]:
        """What a restart needs beyond the frames: every field other than position and velocity, in the
        solver's own particle order ('id': z-sorted every 500 steps), and the current time step size.
        Measured (docs/bench/history.md): the order and the warm starts of the iterative solvers ('p / rho^2',
        'p_v / rho^2', Weiler 2018's 'velocity difference', Bender-Koschier 2017's 'viscosity lambda') set
        the restart error; with them it is ~1e-4 mm. A field with neither a buffer nor a known method is
        left out (RuntimeError would lose the run)."""
        n = self.fm.numActiveParticles()
        state = {}
        for name in (self.fm.getField(i).name for i in range(self.fm.numberOfFields())):
            if name in FRAME_FIELDS:
                continue
            if name in PER_PARTICLE_FIELDS:
                owner, getter, _ = PER_PARTICLE_FIELDS[name]
                get = getattr(getattr(self.fm, owner)(), getter)
                state[name] = np.stack([np.asarray(get(i)) for i in range(n)]).astype(np.float32)
                continue
            try:
                state[name] = self._buffer(name)[:n].copy()
            except (RuntimeError, ValueError, TypeError):  # no buffer view
                continue
        return state | {TIME_STEP_KEY: np.float64(self.tm.getTimeStepSize())}

    def restore(self, pos: np.ndarray, vel: np.ndarray, solver_state: dict[str, np.ndarray] | None) -> None:
        """A stored frame (positions and velocities sorted by id) with, if given, the solver state recorded
        with it (solver_state()): the fields in their recorded particle order, then the frame in that order."""
        for name, values in (solver_state or {}).items():
            if name == TIME_STEP_KEY:
                self.tm.setTimeStepSize(float(values))
            elif name in PER_PARTICLE_FIELDS:
                owner, _, setter = PER_PARTICLE_FIELDS[name]
                put = getattr(getattr(self.fm, owner)(), setter)
                for i, v in enumerate(values.astype(np.float64)):
                    put(i, v)
            else:
                self._buffer(name)[:len(values)] = values
        self.set_state(pos, vel)

    def _clip_step(self, remaining: float) -> None:
        """Make the next step end exactly at the next frame time, never past it."""
        remaining = max(float(remaining), 1e-7)
        if self.fixed_dt is not None:
            steps = max(1, math.ceil(remaining / self.fixed_dt - 1e-6))
            self.tm.setTimeStepSize(remaining / steps)
            return
        self.sim.setValueFloat(self.sim.CFL_MAX_TIMESTEPSIZE, min(self.cfl_max, remaining))
        self.sim.setValueFloat(self.sim.CFL_MIN_TIMESTEPSIZE, min(self.cfl_min, remaining))
        self.tm.setTimeStepSize(min(self.tm.getTimeStepSize(), remaining))

    def close(self) -> None:
        self.base.cleanup()


def solver_threads_env(threads: int) -> dict[str, str]:
    """The solver follows OMP_NUM_THREADS; it is bit-reproducible only with 1 (reference-notes §9)."""
    return {**os.environ, "OMP_NUM_THREADS": str(threads)}
