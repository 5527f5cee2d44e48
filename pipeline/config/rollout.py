"""rollout: the learned simulator on a scene spec, and the stability suite."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from pipeline.config.checks import choice, positive
from pipeline.errors import ConfigError
from pipeline.paths import safe_name

EXPORT_FORMATS = ("npz", "ply", "vtk")


SIMULATORS = ("learned", "groundtruth")


# the suite's checks (rollout.suite.thresholds keys); a non-finite value always fails
CHECKS = ("left_total", "leaving_frame", "speed_factor", "energy_growth", "compression_mean", "rest_drift_mm",
          "rest_speed")


@dataclass
class Threshold:
    value: float
    reason: str


@dataclass
class SuiteConfig:
    """`lfcc rollout +suite=stability`: the hard cases on a learned model and on the DFSPH ground truth."""

    name: str = "stability"
    scenes: list[str] = field(default_factory=list)  # preset names (conf/rollout/scenes/) or SceneSpec paths
    at_rest: list[str] = field(default_factory=list)  # scenes that must stay at rest (the rest_* checks)
    simulators: list[str] = field(default_factory=lambda: list(SIMULATORS))
    max_frames: Optional[int] = None  # cap every scene's frames (a quick run); None: each spec's duration
    density_every: int = 5
    thresholds: dict[str, Threshold] = field(default_factory=dict)
    # [moved scene, its twin] pairs: the moved scene's positions less its offset against the twin's, frame by frame
    twins: list[list[str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        safe_name("rollout.suite.name", self.name, ConfigError)  # it names the suite's output folder
        if not self.scenes:
            raise ConfigError("rollout.suite.scenes is empty: name at least one scene")
        for s in self.simulators:
            choice("rollout.suite.simulators", s, SIMULATORS)
        for name in self.thresholds:
            choice("rollout.suite.thresholds", name, CHECKS)
        missing = set(self.at_rest) - set(self.scenes)
        if missing:
            raise ConfigError(f"rollout.suite.at_rest names scenes not in rollout.suite.scenes: {sorted(missing)}")
        if any(len(pair) != 2 for pair in self.twins):
            raise ConfigError(f"rollout.suite.twins={self.twins} must list [moved scene, its twin] pairs")
        missing = {s for pair in self.twins for s in pair} - set(self.scenes)
        if missing:
            raise ConfigError(f"rollout.suite.twins names scenes not in rollout.suite.scenes: {sorted(missing)}; "
                              f"add them or set rollout.suite.twins=[]")
        if self.max_frames is not None:
            positive("rollout.suite.max_frames", self.max_frames)
        positive("rollout.suite.density_every", self.density_every)


@dataclass
class RolloutConfig:
    # null: the checkpoint this config's training wrote; a path; a shipped model's name; runs:/<mlflow run id>;
    # dlf:<DLF weights file>
    checkpoint: Optional[str] = None
    scene: Optional[str] = None  # a SceneSpec JSON, or the name of a preset in conf/rollout/scenes/
    device: str = "${train.device}"  # cpu, cuda or cuda:N; by default where the model trained
    frames: Optional[int] = None  # steps after frame 0; None: the scene's duration
    export: list[str] = field(default_factory=list)  # npz, ply, vtk
    npz_layout: str = "run"  # run (one file, particles by id) | frame (one file per frame)
    render: bool = False
    render_every: int = 1  # every k-th frame is drawn
    viewer: bool = False  # viewer.html: the rollout in a browser (three.js inlined; nothing fetched)
    gif_fps: float = 25.0
    domain_box: Optional[list[list[float]]] = None  # [[x, y, z] low, [x, y, z] high]: particles outside removed
    max_speed: Optional[float] = None  # clamp (m/s), off by default
    max_correction: Optional[float] = None  # clamp of the network's correction (m per step), off by default
    boundary_guard: bool = False  # particles that cross a wall are put back inside (counted per frame), off by default
    # sub-stepping, off (None) by default: a frame is split into k learned steps of dt / k when its fastest
    # particle would move more than this fraction of the filter radius in one (k the fewest that keep it under,
    # at most max_substeps); needs a model that takes its time step as an input (model.time_step_input)
    substep_fraction: Optional[float] = None
    max_substeps: int = 4
    # a viscosity model's input nu set at test time (Fig. 6): one value, or one per fluid body; None: the scene's
    viscosity: Optional[list[float]] = None
    suite: Optional[SuiteConfig] = None

    def __post_init__(self) -> None:
        for f in self.export:
            choice("rollout.export", f, EXPORT_FORMATS)
        choice("rollout.npz_layout", self.npz_layout, ("run", "frame"))
        positive("rollout.render_every", self.render_every)
        positive("rollout.gif_fps", self.gif_fps)
        if self.frames is not None:
            positive("rollout.frames", self.frames)
        positive("rollout.max_substeps", self.max_substeps)
        for key in ("max_speed", "max_correction", "substep_fraction"):
            if getattr(self, key) is not None:
                positive(f"rollout.{key}", getattr(self, key))
        if self.viscosity is not None:
            if not self.viscosity:
                raise ConfigError("rollout.viscosity=[] must list one value >= 0, or one per fluid body")
            for nu in self.viscosity:
                positive("rollout.viscosity", nu, strict=False)
        box = self.domain_box
        if box is not None and not (len(box) == 2 and all(len(c) == 3 for c in box)
                                    and all(lo < hi for lo, hi in zip(*box))):
            raise ConfigError(f"rollout.domain_box={box} must be [[x, y, z] low, [x, y, z] high] with low < high")
