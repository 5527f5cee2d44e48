"""SceneSpec: a validated, versioned JSON document holding everything needed to rerun a scene."""
from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from pipeline import config
from pipeline.config.checks import finite_number
from pipeline.errors import SpecError
from pipeline.paths import atomic_write_text, safe_name
from pipeline.scenes import domain, shapes

FORMAT, VERSION = "lfcc.scene", 1


@dataclass
class Body:
    shape: str  # a built-in shape or the path of a closed OBJ mesh
    scale: float
    rotation: list[list[float]]
    position: list[float]
    velocity: list[float]

    def particles(self, spacing: float) -> np.ndarray:
        local = shapes.sample_body(self.shape, self.scale, np.asarray(self.rotation), spacing)
        return local + np.asarray(self.position)


@dataclass
class Obstacle:
    """A static closed OBJ mesh inside the container (centred on its vertex mean, scaled, rotated, placed)."""

    mesh: str
    scale: float = 1.0
    rotation: list[list[float]] = field(default_factory=lambda: np.eye(3).tolist())
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


EMIT_EPS = 1e-9  # frame times are k / fps: layers due exactly at a frame time are emitted on it


@dataclass
class Emitter:
    """A nozzle that adds layers of particles (a 2 r lattice across its opening) while the scene runs."""

    shape: str  # disc (size: radius) | square (size: half the side)
    size: float
    position: list[float]
    direction: list[float]
    speed: float  # m/s along direction
    rate: Optional[float] = None  # layers per second; None: speed / (2 r), a continuous jet
    start: float = 0.0  # s
    stop: Optional[float] = None  # s; None: the end of the scene

    def layer_rate(self, radius: float) -> float:
        return self.rate if self.rate is not None else self.speed / (2 * radius)

    def layers_until(self, radius: float, until: float) -> int:
        """How many layers have left the nozzle by time `until` (it emits from start until before stop)."""
        end = until if self.stop is None else min(until, self.stop - EMIT_EPS)
        if end < self.start - EMIT_EPS:
            return 0
        return math.floor((end - self.start) * self.layer_rate(radius) + EMIT_EPS) + 1

    def opening_rows(self, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """The 2 r lattice across the opening, row by row: each row's index i and half-width (the row holds
        j = -w..w; w = -1: empty). O(size / r), so the layer's size is known without building it."""
        spacing = 2 * radius
        k = math.floor(self.size / spacing + EMIT_EPS)
        rows = np.arange(-k, k + 1)
        if self.shape == "square":
            return rows, np.full(len(rows), k)
        room = (self.size / spacing) ** 2 * (1 + EMIT_EPS) - rows.astype(np.float64) ** 2
        return rows, np.where(room >= 0, np.floor(np.sqrt(np.maximum(room, 0))), -1).astype(np.int64)

    def layer_size(self, radius: float) -> int:
        _, half_widths = self.opening_rows(radius)
        return int((2 * half_widths + 1).clip(min=0).sum())


EMITTER_SHAPES = ("disc", "square")
# keys added for rollouts; left out of the JSON at their defaults, so older specs (and their job keys) are unchanged
EXTENSIONS = {"offset": [0.0, 0.0, 0.0], "obstacles": [], "emitters": [], "allow_outside": False}


@dataclass
class SceneSpec:
    scene_id: str
    split: str
    seed: int
    container: str
    bodies: list[Body]
    particle_radius: float
    density: float
    duration: float
    fps: int
    effects: dict[str, Optional[dict[str, Any]]] = field(default_factory=dict)
    format: str = FORMAT
    version: int = VERSION
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # the whole scene moved by this
    obstacles: list[Obstacle] = field(default_factory=list)
    emitters: list[Emitter] = field(default_factory=list)
    allow_outside: bool = False  # a hard case: bodies may start on or past the walls

    @property
    def num_frames(self) -> int:
        return int(round(self.duration * self.fps)) + 1

    def body_particles(self) -> list[np.ndarray]:
        return [b.particles(2 * self.particle_radius) + np.asarray(self.offset) for b in self.bodies]

    def domain(self) -> domain.Domain:
        return domain.of(self.container, self.offset,
                         [(o.mesh, o.scale, o.rotation, o.position) for o in self.obstacles])

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of all fluid particles, bodies in order."""
        parts = self.body_particles()
        pos = np.concatenate([np.zeros((0, 3)), *parts])  # an emitter-only scene starts empty
        vel = np.concatenate([np.zeros((0, 3)), *[np.tile(np.asarray(b.velocity), (len(p), 1))
                                                   for b, p in zip(self.bodies, parts)]])
        return pos, vel

    def active_effects(self) -> dict[str, dict[str, Any]]:
        return {k: v for k, v in self.effects.items() if v is not None}

    def to_json(self) -> str:
        d = asdict(self)
        return json.dumps({k: v for k, v in d.items() if k not in EXTENSIONS or v != EXTENSIONS[k]}, indent=1)

    def save(self, path: Path) -> None:
        atomic_write_text(path, self.to_json())

    @classmethod
    def from_dict(cls, d: dict) -> "SceneSpec":
        if d.get("format") != FORMAT:
            raise SpecError(f"not a scene spec: format is {d.get('format')!r}, expected {FORMAT!r}")
        if d.get("version") != VERSION:
            raise SpecError(f"scene spec version {d.get('version')} is not supported (this lfcc reads {VERSION})")
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise SpecError(f"unknown scene spec keys: {', '.join(sorted(unknown))}")
        missing = [k for k, f in cls.__dataclass_fields__.items()
                   if k not in d and f.default is MISSING and f.default_factory is MISSING]
        if missing:
            raise SpecError(f"scene spec {d.get('scene_id', '?')!r} lacks {', '.join(missing)}")
        safe_name("scene spec scene_id", d["scene_id"], SpecError)
        try:
            parts = {"bodies": [Body(**b) for b in d["bodies"]],
                     "obstacles": [Obstacle(**o) for o in d.get("obstacles", [])],
                     "emitters": [Emitter(**e) for e in d.get("emitters", [])]}
            return cls(**{**d, **parts})
        except (TypeError, KeyError) as err:
            raise SpecError(f"malformed scene spec {d['scene_id']!r}: {err}") from None

    @classmethod
    def load(cls, path: Path) -> "SceneSpec":
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise SpecError(f"{path}: cannot read scene spec: {err}") from None
        return cls.from_dict(_resolve_meshes(d, Path(path).parent))


def _resolve_meshes(d: dict, folder: Path) -> dict:
    """OBJ paths relative to the spec's own folder (how presets name their meshes) made absolute."""
    def resolve(name: str) -> str:
        return str((folder / name).resolve()) if name.endswith(".obj") and (folder / name).is_file() else name

    d = dict(d)
    d["container"] = resolve(str(d.get("container", "")))
    d["bodies"] = [{**b, "shape": resolve(str(b.get("shape", "")))} for b in d.get("bodies", [])]
    d["obstacles"] = [{**o, "mesh": resolve(str(o.get("mesh", "")))} for o in d.get("obstacles", [])]
    return d


def viscosity_coefficient(spec: dict) -> float:
    """A stored spec's viscosity coefficient (0 when the scene has no viscosity)."""
    return float((spec.get("effects", {}).get("viscosity") or {}).get("coefficient", 0.0))


def _finite_positive(value) -> bool:
    return finite_number(value) and value > 0


def _finite_vector(value) -> bool:
    return isinstance(value, (list, tuple)) and len(value) == 3 and all(map(finite_number, value))


def _is_rotation(value) -> bool:
    """A 3x3 orthonormal matrix of finite numbers (a scale or shear hidden in it would defeat the size checks)."""
    if not (isinstance(value, (list, tuple)) and len(value) == 3 and all(map(_finite_vector, value))):
        return False
    r = np.asarray(value, dtype=np.float64)
    return bool(np.allclose(r @ r.T, np.eye(3), atol=1e-3))


def _check_vector(where: str, key: str, value) -> None:
    if not _finite_vector(value):
        raise SpecError(f"{where}: {key} must be [x, y, z] of finite numbers, got {value!r}")


def _check_rotation(where: str, key: str, value) -> None:
    if not _is_rotation(value):
        raise SpecError(f"{where}: {key} must be a 3x3 rotation matrix (orthonormal rows of finite numbers), "
                        f"got {value!r}")


def _check_placements(spec: SceneSpec, where: str) -> None:
    """Offset, bodies' and obstacles' placements: finite, before any mesh is moved or lattice sampled."""
    _check_vector(where, "offset", spec.offset)
    for i, body in enumerate(spec.bodies):
        for key in ("position", "velocity"):
            _check_vector(where, f"body {i} {key}", getattr(body, key))
        _check_rotation(where, f"body {i} rotation", body.rotation)
    for i, obstacle in enumerate(spec.obstacles):
        if not _finite_positive(obstacle.scale):
            raise SpecError(f"{where}: obstacle {i} scale must be positive and finite, got {obstacle.scale!r}")
        _check_rotation(where, f"obstacle {i} rotation", obstacle.rotation)
        _check_vector(where, f"obstacle {i} position", obstacle.position)


# the bounds of a spec validated outside a stage's config (the ground-truth worker, on specs `lfcc scenes` checked
# with the user's scene.max_particles and scene.max_boundary_particles): 10x those keys' defaults or more
MAX_PARTICLES = MAX_BOUNDARY_PARTICLES = 10 ** 7


def _check_boundary_size(scene_domain, radius: float, limit: int, where: str) -> None:
    """The container's and obstacles' surface samples, counted from their area before any is drawn."""
    count = scene_domain.boundary_count(radius)
    if count > limit:
        raise SpecError(f"{where}: its container and obstacles would need about {count:.3g} boundary particles "
                        f"(surface area / particle spacing^2), over the limit of {limit} "
                        f"(scene.max_boundary_particles): use smaller meshes, or raise scene.max_boundary_particles")


def validate(spec: SceneSpec, max_particles: int = MAX_PARTICLES,
             max_boundary_particles: int = MAX_BOUNDARY_PARTICLES) -> None:
    """Everything the solver would silently ignore or crash on, checked in Python first; what the scene will
    allocate (fluid particles, emitted ones included, and boundary samples) is bounded before anything is."""
    safe_name("scene spec scene_id", spec.scene_id, SpecError)
    where = f"scene {spec.scene_id}"
    if not _finite_positive(spec.particle_radius):
        raise SpecError(f"{where}: particle_radius must be positive and finite, got {spec.particle_radius!r}")
    for key in ("density", "duration", "fps"):
        if not _finite_positive(getattr(spec, key)):
            raise SpecError(f"{where}: {key} must be positive and finite, got {getattr(spec, key)!r}")
    _check_placements(spec, where)
    try:
        container = spec.domain()
    except (ValueError, OSError) as err:
        raise SpecError(f"{where}: {err}") from None
    _check_boundary_size(container, spec.particle_radius, max_boundary_particles, where)
    emitted = _validate_emitters(spec, container, max_particles)
    for name, params in spec.effects.items():
        if name not in config.EFFECT_METHODS:
            raise SpecError(f"{where}: unknown effect {name!r}; known effects: {', '.join(config.EFFECT_METHODS)}")
        if params is None:
            continue
        if params.get("method") not in config.EFFECT_METHODS[name]:
            raise SpecError(f"{where}: {name} method {params.get('method')!r} is not one of "
                            f"{', '.join(config.EFFECT_METHODS[name])}")
        bad = [k for k, v in params.items() if k != "method" and not (finite_number(v) and v >= 0)]
        if bad:
            raise SpecError(f"{where}: {name} parameters {bad} must be finite numbers >= 0")
    if not (spec.bodies or spec.emitters):
        raise SpecError(f"{where}: no fluid bodies and no emitters")
    room = float(np.prod(np.subtract(*container.bounds()[::-1])))  # its bounding box: an upper bound
    for i, body in enumerate(spec.bodies):
        if body.shape not in shapes.SHAPES and not Path(body.shape).is_file():
            raise SpecError(f"{where}: body {i} shape {body.shape!r} is neither a built-in shape "
                            f"({', '.join(shapes.SHAPES)}) nor an existing OBJ file")
        if not _finite_positive(body.scale):
            raise SpecError(f"{where}: body {i} scale must be positive and finite, got {body.scale!r}")
        volume = shapes.volume(body.shape, body.scale)  # cheap, before any lattice is sampled
        if volume > room:
            raise SpecError(f"{where}: body {i} does not fit: its volume, about {volume:.3g} m^3, exceeds the "
                            f"container's {room:.3g} m^3")
    r = spec.particle_radius
    estimate = sum(shapes.estimated_count(b.shape, b.scale, 2 * r) for b in spec.bodies)
    if estimate > shapes.ESTIMATE_SLACK * max_particles:
        raise SpecError(f"{where}: its bodies would hold about {estimate:.3g} particles, over the limit of "
                        f"{max_particles} (scene.max_particles): lower the bodies' scale")
    parts = spec.body_particles()
    for i, p in enumerate(parts):
        if len(p) == 0:
            raise SpecError(f"{where}: body {i} is too small to hold a particle at radius {r}")
        outside = int((~container.inside(p, margin=r * 0.5)).sum())
        if outside and not spec.allow_outside:
            raise SpecError(f"{where}: body {i} does not fit: {outside} of its {len(p)} particles lie outside "
                            f"the container {spec.container!r} or inside an obstacle")
    pos = np.concatenate([np.zeros((0, 3)), *parts])
    if len(pos) + emitted > max_particles:
        also, lower = (f" and {emitted} emitted", "the bodies' scale or the emitters' rate") if emitted else \
            ("", "the bodies' scale")
        raise SpecError(f"{where}: {len(pos)} particles in its bodies{also} exceed the limit of {max_particles} "
                        f"(scene.max_particles): lower {lower}, or raise scene.max_particles")
    owner = np.concatenate([np.zeros(0, int), *[np.full(len(p), i) for i, p in enumerate(parts)]])
    cell = np.floor(pos / (1.9 * r)).astype(np.int64)
    _, first_owner = np.unique(np.c_[cell, owner], axis=0, return_index=True)
    keys, counts = np.unique(cell[first_owner], axis=0, return_counts=True)
    if (counts > 1).any():
        raise SpecError(f"{where}: bodies overlap ({int((counts > 1).sum())} shared cells)")


def _validate_emitters(spec: SceneSpec, fluid_domain, max_particles: int) -> int:
    """Each emitter's settings, then how many particles the emitters add over the scene (returned): refused
    over max_particles from the layer counts, before any layer is built."""
    where = f"scene {spec.scene_id}"
    low, high = fluid_domain.bounds()
    extent = float(np.linalg.norm(np.subtract(high, low)))
    end = (spec.num_frames - 1) / spec.fps  # the last frame's time
    emitted = 0
    for i, e in enumerate(spec.emitters):
        if e.shape not in EMITTER_SHAPES:
            raise SpecError(f"{where}: emitter {i} shape {e.shape!r} is not one of {', '.join(EMITTER_SHAPES)}")
        numbers = {"size": e.size, "speed": e.speed, "start": e.start, "rate": e.rate, "stop": e.stop}
        bad = [k for k, v in numbers.items() if not (finite_number(v) or (v is None and k in ("rate", "stop")))]
        if bad:
            raise SpecError(f"{where}: emitter {i} {bad[0]} must be a finite number"
                            f"{' or null' if bad[0] in ('rate', 'stop') else ''}, got {numbers[bad[0]]!r}")
        if not (spec.particle_radius <= e.size <= extent and e.speed >= 0 and (e.rate is None or e.rate > 0)):
            raise SpecError(f"{where}: emitter {i} needs particle_radius <= size <= the container's extent "
                            f"({extent:.3g} m), speed >= 0 and rate > 0 or null (got size {e.size}, speed {e.speed}, "
                            f"rate {e.rate})")
        if e.rate is None and e.speed == 0:
            raise SpecError(f"{where}: emitter {i} has speed 0 and no rate: give it a rate (layers per second)")
        if not _finite_vector(e.direction) or np.linalg.norm(e.direction) == 0:
            raise SpecError(f"{where}: emitter {i} direction must be a non-zero 3-vector of finite numbers, "
                            f"got {e.direction!r}")
        _check_vector(where, f"emitter {i} position", e.position)
        if not 0 <= e.start <= end:
            raise SpecError(f"{where}: emitter {i} starts at {e.start} s, outside the scene's 0-{end:g} s "
                            f"(duration): it would emit nothing; start it earlier or lengthen the scene")
        if e.stop is not None and e.stop <= e.start:
            raise SpecError(f"{where}: emitter {i} stops at {e.stop} s, before it starts at {e.start} s")
        if not fluid_domain.inside(np.asarray([e.position], dtype=np.float64) + np.asarray(spec.offset))[0]:
            raise SpecError(f"{where}: emitter {i} at {e.position} lies outside the container")
        emitted += e.layers_until(spec.particle_radius, end) * e.layer_size(spec.particle_radius)
        if emitted > max_particles:
            raise SpecError(f"{where}: emitter {i} would bring the emitted particles to about {emitted:.3g} over "
                            f"the scene's {spec.duration:g} s, over the limit of {max_particles} "
                            f"(scene.max_particles): lower its rate, size or stop, or raise scene.max_particles")
    return emitted
