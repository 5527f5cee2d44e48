"""SceneSpec: a validated, versioned JSON document holding everything needed to rerun a scene."""
from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from pipeline import config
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
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def validate(spec: SceneSpec, max_particles: int = 10 ** 7) -> None:
    """Everything the solver would silently ignore or crash on, checked in Python first."""
    safe_name("scene spec scene_id", spec.scene_id, SpecError)
    where = f"scene {spec.scene_id}"
    if not _finite_positive(spec.particle_radius):
        raise SpecError(f"{where}: particle_radius must be positive and finite, got {spec.particle_radius!r}")
    for key in ("density", "duration", "fps"):
        if not _finite_positive(getattr(spec, key)):
            raise SpecError(f"{where}: {key} must be positive and finite, got {getattr(spec, key)!r}")
    try:
        container = spec.domain()
    except (ValueError, OSError) as err:
        raise SpecError(f"{where}: {err}") from None
    _validate_emitters(spec, container)
    for name, params in spec.effects.items():
        if name not in config.EFFECT_METHODS:
            raise SpecError(f"{where}: unknown effect {name!r}; known effects: {', '.join(config.EFFECT_METHODS)}")
        if params is None:
            continue
        if params.get("method") not in config.EFFECT_METHODS[name]:
            raise SpecError(f"{where}: {name} method {params.get('method')!r} is not one of "
                            f"{', '.join(config.EFFECT_METHODS[name])}")
        bad = [k for k, v in params.items() if k != "method" and not (isinstance(v, (int, float)) and v >= 0)]
        if bad:
            raise SpecError(f"{where}: {name} parameters {bad} must be numbers >= 0")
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
    if len(pos) > max_particles:
        raise SpecError(f"{where}: {len(pos)} particles exceed the limit of {max_particles} (scene.max_particles)")
    owner = np.concatenate([np.zeros(0, int), *[np.full(len(p), i) for i, p in enumerate(parts)]])
    cell = np.floor(pos / (1.9 * r)).astype(np.int64)
    _, first_owner = np.unique(np.c_[cell, owner], axis=0, return_index=True)
    keys, counts = np.unique(cell[first_owner], axis=0, return_counts=True)
    if (counts > 1).any():
        raise SpecError(f"{where}: bodies overlap ({int((counts > 1).sum())} shared cells)")


def _validate_emitters(spec: SceneSpec, fluid_domain) -> None:
    where = f"scene {spec.scene_id}"
    for i, e in enumerate(spec.emitters):
        if e.shape not in EMITTER_SHAPES:
            raise SpecError(f"{where}: emitter {i} shape {e.shape!r} is not one of {', '.join(EMITTER_SHAPES)}")
        if not (e.size >= spec.particle_radius and e.speed >= 0 and (e.rate is None or e.rate > 0)):
            raise SpecError(f"{where}: emitter {i} needs size >= particle_radius, speed >= 0 and rate > 0 or null "
                            f"(got size {e.size}, speed {e.speed}, rate {e.rate})")
        if e.rate is None and e.speed == 0:
            raise SpecError(f"{where}: emitter {i} has speed 0 and no rate: give it a rate (layers per second)")
        if len(e.direction) != 3 or np.linalg.norm(e.direction) == 0:
            raise SpecError(f"{where}: emitter {i} direction must be a non-zero 3-vector, got {e.direction}")
        if e.stop is not None and e.stop <= e.start:
            raise SpecError(f"{where}: emitter {i} stops at {e.stop} s, before it starts at {e.start} s")
        if not fluid_domain.inside(np.asarray([e.position], dtype=np.float64) + np.asarray(spec.offset))[0]:
            raise SpecError(f"{where}: emitter {i} at {e.position} lies outside the container")
