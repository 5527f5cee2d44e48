"""solver: DFSPH settings (conf/solver/*.yaml are the presets)."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.checks import choice, positive
from pipeline.config.vocabulary import BOUNDARY_METHODS
from pipeline.errors import ConfigError


@dataclass
class SolverConfig:
    """DFSPH settings; see conf/solver/*.yaml for the presets."""

    time_step: str = "cfl"  # cfl | fixed
    dt: float = 0.001  # fixed step, or the first step under CFL
    cfl_max_dt: float = 0.005
    cfl_factor: float = 0.5
    max_error: float = 0.01  # percent (0.05 under CFL 5 ms blew up a demo scene: conf/solver/default.yaml)
    max_error_v: float = 0.1  # percent
    max_iterations: int = 100
    max_iterations_v: int = 100
    boundary: str = "nogina_sellan_2026"
    map_resolution: list[int] = field(default_factory=lambda: [20, 40, 20])  # boundary map cells (x, y, z)
    # particle volume as a fraction of (2r)^3: 1.0 is SPlisHSPlasH 2.19; 0.8 the 2019 SPlisHSPlasH that
    # made the paper's data (its rest state packs 1/0.8 more particles per volume; docs/ground-truth.md)
    rest_volume: float = 1.0
    threads: int = 1  # bit-reproducible only with 1
    timeout_s: float = 1800.0
    # a scene fails ground truth (never becomes training data) when a frame has more than this
    # fraction of its particles over 2 radii outside the container (as `lfcc data verify` counts) ...
    max_outside_fraction: float = 0.01
    # ... or kinetic + potential energy this fraction above frame 0's (no scene has a source of energy)
    max_energy_gain: float = 1.0

    def __post_init__(self) -> None:
        choice("solver.time_step", self.time_step, ("cfl", "fixed"))
        choice("solver.boundary", self.boundary, BOUNDARY_METHODS)
        for key in ("dt", "cfl_max_dt", "cfl_factor", "max_error", "max_error_v", "timeout_s", "rest_volume"):
            positive(f"solver.{key}", getattr(self, key))
        if self.rest_volume > 1.5:
            raise ConfigError(f"solver.rest_volume={self.rest_volume} must be in (0, 1.5] (0.8: the paper's data)")
        positive("solver.max_iterations", self.max_iterations)
        positive("solver.max_iterations_v", self.max_iterations_v)
        positive("solver.threads", self.threads)
        positive("solver.max_energy_gain", self.max_energy_gain, strict=False)
        positive("solver.max_outside_fraction", self.max_outside_fraction, strict=False)
        if self.max_outside_fraction > 1:
            raise ConfigError(f"solver.max_outside_fraction={self.max_outside_fraction} must be a fraction in [0, 1]")
        if len(self.map_resolution) != 3 or min(self.map_resolution) < 4:
            raise ConfigError(f"solver.map_resolution={self.map_resolution} must be three ints >= 4")
