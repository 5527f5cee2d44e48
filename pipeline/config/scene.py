"""scene: the distribution scenes are sampled from, and the effects a scene calls for."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from pipeline.config.checks import choice, in_range, positive
from pipeline.config.vocabulary import CONTAINERS, EFFECT_METHODS, SHAPES
from pipeline.errors import ConfigError


@dataclass
class ViscosityConfig:
    method: str = "weiler_2018"
    coefficient: list[float] = field(default_factory=lambda: [0.01, 0.01])  # sampled uniformly
    boundary_coefficient: Optional[float] = 0.0  # Weiler 2018's viscosityBoundary; null for other methods
    # the implicit solvers' (Bender-Koschier 2017, Weiler 2018) iteration cap and tolerance; null: the solver's
    max_iterations: Optional[int] = None
    max_error: Optional[float] = None

    def __post_init__(self) -> None:
        choice("scene.effects.viscosity.method", self.method, EFFECT_METHODS["viscosity"])
        in_range("scene.effects.viscosity.coefficient", self.coefficient, low=0.0)


@dataclass
class SurfaceTensionConfig:
    method: str = "akinci_2013"
    coefficient: float = 0.05

    def __post_init__(self) -> None:
        choice("scene.effects.surface_tension.method", self.method, EFFECT_METHODS["surface_tension"])
        positive("scene.effects.surface_tension.coefficient", self.coefficient, strict=False)


@dataclass
class VorticityConfig:
    method: str = "vorticity_confinement"
    coefficient: float = 0.01

    def __post_init__(self) -> None:
        choice("scene.effects.vorticity.method", self.method, EFFECT_METHODS["vorticity"])
        positive("scene.effects.vorticity.coefficient", self.coefficient, strict=False)


@dataclass
class DragConfig:
    method: str = "macklin_2014"
    coefficient: float = 0.01

    def __post_init__(self) -> None:
        choice("scene.effects.drag.method", self.method, EFFECT_METHODS["drag"])
        positive("scene.effects.drag.coefficient", self.coefficient, strict=False)


@dataclass
class EffectsConfig:
    """Absent (null) means off: the solver gets method 0 for it."""

    viscosity: Optional[ViscosityConfig] = field(default_factory=ViscosityConfig)
    surface_tension: Optional[SurfaceTensionConfig] = None
    vorticity: Optional[VorticityConfig] = None
    drag: Optional[DragConfig] = None


@dataclass
class SceneConfig:
    """The distribution scenes are sampled from."""

    containers: list[str] = field(default_factory=lambda: list(CONTAINERS))
    shapes: list[str] = field(default_factory=lambda: list(SHAPES))
    obj_files: list[str] = field(default_factory=list)
    bodies: list[int] = field(default_factory=lambda: [1, 3])
    scale: list[float] = field(default_factory=lambda: [0.5, 1.5])
    velocity_xz: float = 2.0
    velocity_y: float = 0.5
    particle_radius: float = 0.025
    density: float = 1000.0
    max_particles: int = 60000
    # boundary samples of a scene's container and obstacles (1.9 area / (pi r^2)): a 1 km mesh asked for 173 GiB
    max_boundary_particles: int = 1000000
    effects: EffectsConfig = field(default_factory=EffectsConfig)

    def __post_init__(self) -> None:
        for c in self.containers:
            choice("scene.containers", c, CONTAINERS)
        for s in self.shapes:
            choice("scene.shapes", s, SHAPES)
        if not self.containers:
            raise ConfigError("scene.containers must name at least one container")
        if not (self.shapes or self.obj_files):
            raise ConfigError("scene.shapes and scene.obj_files are both empty: give at least one fluid shape")
        in_range("scene.bodies", self.bodies, low=1)
        in_range("scene.scale", self.scale, low=1e-3)
        positive("scene.velocity_xz", self.velocity_xz, strict=False)
        positive("scene.velocity_y", self.velocity_y, strict=False)
        positive("scene.particle_radius", self.particle_radius)
        positive("scene.density", self.density)
        positive("scene.max_particles", self.max_particles)
        positive("scene.max_boundary_particles", self.max_boundary_particles)
