"""report: tables, sweeps and scaling."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from pipeline.config.checks import choice, in_range, positive
from pipeline.config.solver import SolverConfig
from pipeline.config.vocabulary import CONTAINERS
from pipeline.errors import ConfigError
from pipeline.paths import safe_name


@dataclass
class ScalingConfig:
    """`report.sweep.scaling`: time per frame against fluid particle count, one cube of fluid in one container."""

    particles: list[int] = field(default_factory=lambda: [1000, 4000, 16000, 32000])
    container: str = "box"
    frames: int = 6  # 50 Hz frames simulated per DFSPH run (the first, with the boundary map, not timed)
    repeats: int = 2  # runs per size and setting: the time is their median
    learned_threads: int = 2

    def __post_init__(self) -> None:
        choice("report.sweep.scaling.container", self.container, CONTAINERS)
        if len(self.particles) < 2 or min(self.particles) < 8:
            raise ConfigError("report.sweep.scaling.particles must list at least two counts >= 8")
        if self.frames < 3:
            raise ConfigError(f"report.sweep.scaling.frames={self.frames} must be >= 3 (one untimed, two timed)")
        positive("report.sweep.scaling.repeats", self.repeats)
        positive("report.sweep.scaling.learned_threads", self.learned_threads)


@dataclass
class SweepConfig:
    """`lfcc report +sweep=accuracy_cost`: error against time per frame, learned models and DFSPH settings."""

    name: str = "accuracy_cost"
    # lfcc train overrides for every learned point (e.g. [train=demo] or [train.iterations=5000])
    train_overrides: list[str] = field(default_factory=list)
    # label -> lfcc train/eval overrides of one learned model
    learned: dict[str, list[str]] = field(default_factory=dict)
    # label -> solver settings changed from the data set's own (SolverConfig keys)
    solver: dict[str, dict[str, Any]] = field(default_factory=dict)
    # the tight-tolerance run every point is compared with
    reference: dict[str, Any] = field(default_factory=lambda: {"time_step": "fixed", "dt": 0.0005,
                                                               "max_error": 0.01, "max_error_v": 0.01})
    max_scenes: int = 1
    particles: Optional[list[int]] = None  # [low, high]: only test scenes with that many fluid particles
    init_stride: int = 5  # restarts from every init_stride-th reference frame (eval's Table 1 protocol)
    horizons: list[int] = field(default_factory=lambda: [5, 10, 20])  # restart rollouts: errors at n+h
    repeats: int = 3  # DFSPH runs per setting and scene: the time is their median
    effects: bool = True
    scaling: Optional[ScalingConfig] = None

    def __post_init__(self) -> None:
        positive("report.sweep.max_scenes", self.max_scenes)
        positive("report.sweep.repeats", self.repeats)
        safe_name("report.sweep.name", self.name, ConfigError)  # it and each label name folders
        for label in [*self.learned, *self.solver]:
            safe_name("report.sweep label", label, ConfigError)
        positive("report.sweep.init_stride", self.init_stride)
        if self.particles is not None:
            in_range("report.sweep.particles", self.particles, low=1)
        if not self.horizons or min(self.horizons) < 1:
            raise ConfigError(f"report.sweep.horizons={list(self.horizons)} must list frame counts >= 1")
        for label, changes in {"reference": self.reference, **self.solver}.items():
            unknown = set(changes) - set(SolverConfig.__dataclass_fields__)
            if unknown:
                raise ConfigError(f"report.sweep.solver.{label}: unknown solver keys {sorted(unknown)}; "
                                  f"SolverConfig accepts: {', '.join(SolverConfig.__dataclass_fields__)}")
            SolverConfig(**changes)  # range checks, naming the key


@dataclass
class ReportConfig:
    dataset: Optional[str] = None  # "<name>-v<version>" of the evaluated runs; None: that of the newest eval
    split: str = "test"
    sweep: Optional[SweepConfig] = None

    def __post_init__(self) -> None:
        choice("report.split", self.split, ("train", "valid", "test"))
