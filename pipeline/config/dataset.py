"""dataset: a data set's scenes, splits and store."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.checks import choice, positive
from pipeline.errors import ConfigError
from pipeline.paths import safe_name


@dataclass
class DatasetConfig:
    name: str = "default"
    version: int = 1
    seed: int = 0
    num_train: int = 20
    num_valid: int = 2
    num_test: int = 4
    duration: float = 3.0  # simulated seconds per scene
    fps: int = 50
    store: str = "${paths.dataset}/${.name}-v${.version}.zarr"
    interchange: str = "${paths.root}/interchange/${.name}"  # LagrangeBench-style HDF5 (data export / import)
    # the defaults are what LagrangeBench 0.0.1 runs on with its own defaults (docs/store-format.md): its
    # jaxmd_vmap neighbour lists need one particle count, and its default GNS on all ~40k walls of a scene
    # did not fit 23 GB
    export_pad: bool = True  # pad every trajectory to one particle count (type -1)
    export_walls: str = "reachable"  # reachable: only wall particles within a neighbour radius of the fluid | all
    replace: bool = False  # data import into a store that holds scenes replaces them (else it is refused)
    frames_per_chunk: int = 16
    # test scenes that share one scene and differ only in viscosity (dataset=viscosity)
    viscosity_sweep: list[float] = field(default_factory=list)
    workers: int = 2  # scenes simulated at once, each in its own process
    # this job runs the scenes with index % parts == part (multirun: dataset.part=0,1,2 dataset.parts=3)
    part: int = 0
    parts: int = 1

    def __post_init__(self) -> None:
        safe_name("dataset.name", self.name, ConfigError)  # names folders under the root
        for key in ("num_train", "num_valid", "num_test"):
            positive(f"dataset.{key}", getattr(self, key), strict=False)
        if self.num_train + self.num_valid + self.num_test + len(self.viscosity_sweep) == 0:
            raise ConfigError("dataset has no scenes: set num_train, num_valid or num_test > 0")
        positive("dataset.duration", self.duration)
        positive("dataset.fps", self.fps)
        if round(self.duration * self.fps) < 2:  # training clips and eval's n+2 need frames n, n+1, n+2
            raise ConfigError(f"dataset.duration={self.duration} at dataset.fps={self.fps} gives "
                              f"{round(self.duration * self.fps) + 1} frames a scene, fewer than the 3 a training "
                              f"clip needs: set dataset.duration >= {2 / self.fps:g}")
        positive("dataset.frames_per_chunk", self.frames_per_chunk)
        choice("dataset.export_walls", self.export_walls, ("all", "reachable"))
        positive("dataset.workers", self.workers)
        positive("dataset.parts", self.parts)
        if not 0 <= self.part < self.parts:
            raise ConfigError(f"dataset.part={self.part} must be in [0, dataset.parts={self.parts})")
