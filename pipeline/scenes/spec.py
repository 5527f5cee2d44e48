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
from pipeline.scenes import containers, shapes

FORMAT, VERSION = "lfcc.scene", 1
EFFECTS = {"viscosity": config.VISCOSITY_METHODS, "surface_tension": config.SURFACE_TENSION_METHODS,
           "vorticity": config.VORTICITY_METHODS, "drag": config.DRAG_METHODS}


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

    @property
    def num_frames(self) -> int:
        return int(round(self.duration * self.fps)) + 1

    def body_particles(self) -> list[np.ndarray]:
        return [b.particles(2 * self.particle_radius) for b in self.bodies]

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of all fluid particles, bodies in order."""
        parts = self.body_particles()
        pos = np.concatenate(parts)
        vel = np.concatenate([np.tile(np.asarray(b.velocity), (len(p), 1)) for b, p in zip(self.bodies, parts)])
        return pos, vel

    def active_effects(self) -> dict[str, dict[str, Any]]:
        return {k: v for k, v in self.effects.items() if v is not None}

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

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
            bodies = [Body(**b) for b in d["bodies"]]
            return cls(**{**d, "bodies": bodies})
        except (TypeError, KeyError) as err:
            raise SpecError(f"malformed scene spec {d['scene_id']!r}: {err}") from None

    @classmethod
    def load(cls, path: Path) -> "SceneSpec":
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise SpecError(f"{path}: cannot read scene spec: {err}") from None
        return cls.from_dict(d)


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
        container = containers.get(spec.container)
    except ValueError as err:
        raise SpecError(f"{where}: {err}") from None
    for name, params in spec.effects.items():
        if name not in EFFECTS:
            raise SpecError(f"{where}: unknown effect {name!r}; known effects: {', '.join(EFFECTS)}")
        if params is None:
            continue
        if params.get("method") not in EFFECTS[name]:
            raise SpecError(f"{where}: {name} method {params.get('method')!r} is not one of "
                            f"{', '.join(EFFECTS[name])}")
        bad = [k for k, v in params.items() if k != "method" and not (isinstance(v, (int, float)) and v >= 0)]
        if bad:
            raise SpecError(f"{where}: {name} parameters {bad} must be numbers >= 0")
    if not spec.bodies:
        raise SpecError(f"{where}: no fluid bodies")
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
        if outside:
            raise SpecError(f"{where}: body {i} does not fit: {outside} of its {len(p)} particles lie outside "
                            f"the container {spec.container!r}")
    pos = np.concatenate(parts)
    if len(pos) > max_particles:
        raise SpecError(f"{where}: {len(pos)} particles exceed the limit of {max_particles} (scene.max_particles)")
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
    cell = np.floor(pos / (1.9 * r)).astype(np.int64)
    _, first_owner = np.unique(np.c_[cell, owner], axis=0, return_index=True)
    keys, counts = np.unique(cell[first_owner], axis=0, return_counts=True)
    if (counts > 1).any():
        raise SpecError(f"{where}: bodies overlap ({int((counts > 1).sum())} shared cells)")
