"""Structured configs (dataclasses) of every stage, registered with Hydra's ConfigStore: every default
lives here, once, with its reason; the YAML files in conf/ are presets that change some of them
(each group's default.yaml changes none: tests/test_config.py holds it to its schema).

Each stage's primary config in conf/ starts from `schema_<stage>`, so an unknown key
or a wrong type fails at composition, and `validate` (OmegaConf.to_object, which runs
each dataclass's __post_init__) rejects out-of-range values, naming the key and what
is allowed. Both happen before any work, with exit code 2 (see cli.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from pipeline.errors import ConfigError
from pipeline.groundtruth import effects, splishsplash
from pipeline.paths import safe_name
from pipeline.scenes import containers, shapes

# the names config values may take, from the modules that implement them
CONTAINERS = tuple(containers.CONTAINERS)
SHAPES = shapes.SHAPES
BOUNDARY_METHODS = tuple(splishsplash.BOUNDARY_METHODS)
EFFECT_METHODS = {effect: tuple(methods) for effect, (_, methods, _) in effects.EFFECTS.items()}


def _choice(key: str, value: Any, allowed) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; choose one of: {', '.join(map(str, allowed))}")


def _positive(key: str, value: float, strict: bool = True) -> None:
    if not math.isfinite(value) or value < 0 or (strict and value == 0):  # NaN passes no comparison
        raise ConfigError(f"{key}={value!r} must be a finite number {'> 0' if strict else '>= 0'}")


def _range(key: str, pair: list, low: float | None = None) -> None:
    if (len(pair) != 2 or not all(map(math.isfinite, pair)) or pair[0] > pair[1]
            or (low is not None and pair[0] < low)):
        bound = f" with low >= {low}" if low is not None else ""
        raise ConfigError(f"{key}={list(pair)!r} must be [low, high] of finite numbers with low <= high{bound}")


@dataclass
class PathsConfig:
    root: str = "${oc.env:LFCC_ROOT,./lfcc-out}"
    scenes: str = "${.root}/scenes"
    groundtruth: str = "${.root}/groundtruth"
    dataset: str = "${.root}/dataset"
    checkpoints: str = "${.root}/checkpoints"
    eval: str = "${.root}/eval"
    reports: str = "${.root}/reports"
    rollouts: str = "${.root}/rollouts"
    estimates: str = "${.root}/estimates"
    mlruns: str = "${.root}/mlruns"
    runs: str = "${.root}/runs"


@dataclass
class TrackingConfig:
    enabled: bool = True
    # None: $MLFLOW_TRACKING_URI if set, else sqlite:///<paths.root>/mlflow.db
    uri: Optional[str] = None
    experiment: str = "lfcc"
    run_name: Optional[str] = None
    metric_batch: int = 200

    def __post_init__(self) -> None:
        _positive("tracking.metric_batch", self.metric_batch)
        if self.run_name is not None:  # names the checkpoint and eval folders
            safe_name("tracking.run_name", self.run_name, ConfigError)


@dataclass
class ViscosityConfig:
    method: str = "weiler_2018"
    coefficient: list[float] = field(default_factory=lambda: [0.01, 0.01])  # sampled uniformly
    boundary_coefficient: Optional[float] = 0.0  # Weiler 2018's viscosityBoundary; null for other methods
    # the implicit solvers' (Bender-Koschier 2017, Weiler 2018) iteration cap and tolerance; null: the solver's
    max_iterations: Optional[int] = None
    max_error: Optional[float] = None

    def __post_init__(self) -> None:
        _choice("scene.effects.viscosity.method", self.method, EFFECT_METHODS["viscosity"])
        _range("scene.effects.viscosity.coefficient", self.coefficient, low=0.0)


@dataclass
class SurfaceTensionConfig:
    method: str = "akinci_2013"
    coefficient: float = 0.05

    def __post_init__(self) -> None:
        _choice("scene.effects.surface_tension.method", self.method, EFFECT_METHODS["surface_tension"])
        _positive("scene.effects.surface_tension.coefficient", self.coefficient, strict=False)


@dataclass
class VorticityConfig:
    method: str = "vorticity_confinement"
    coefficient: float = 0.01

    def __post_init__(self) -> None:
        _choice("scene.effects.vorticity.method", self.method, EFFECT_METHODS["vorticity"])
        _positive("scene.effects.vorticity.coefficient", self.coefficient, strict=False)


@dataclass
class DragConfig:
    method: str = "macklin_2014"
    coefficient: float = 0.01

    def __post_init__(self) -> None:
        _choice("scene.effects.drag.method", self.method, EFFECT_METHODS["drag"])
        _positive("scene.effects.drag.coefficient", self.coefficient, strict=False)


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
    effects: EffectsConfig = field(default_factory=EffectsConfig)

    def __post_init__(self) -> None:
        for c in self.containers:
            _choice("scene.containers", c, CONTAINERS)
        for s in self.shapes:
            _choice("scene.shapes", s, SHAPES)
        if not self.containers:
            raise ConfigError("scene.containers must name at least one container")
        if not (self.shapes or self.obj_files):
            raise ConfigError("scene.shapes and scene.obj_files are both empty: give at least one fluid shape")
        _range("scene.bodies", self.bodies, low=1)
        _range("scene.scale", self.scale, low=1e-3)
        _positive("scene.velocity_xz", self.velocity_xz, strict=False)
        _positive("scene.velocity_y", self.velocity_y, strict=False)
        _positive("scene.particle_radius", self.particle_radius)
        _positive("scene.density", self.density)
        _positive("scene.max_particles", self.max_particles)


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
        _choice("solver.time_step", self.time_step, ("cfl", "fixed"))
        _choice("solver.boundary", self.boundary, BOUNDARY_METHODS)
        for key in ("dt", "cfl_max_dt", "cfl_factor", "max_error", "max_error_v", "timeout_s", "rest_volume"):
            _positive(f"solver.{key}", getattr(self, key))
        if self.rest_volume > 1.5:
            raise ConfigError(f"solver.rest_volume={self.rest_volume} must be in (0, 1.5] (0.8: the paper's data)")
        _positive("solver.max_iterations", self.max_iterations)
        _positive("solver.max_iterations_v", self.max_iterations_v)
        _positive("solver.threads", self.threads)
        _positive("solver.max_energy_gain", self.max_energy_gain, strict=False)
        _positive("solver.max_outside_fraction", self.max_outside_fraction, strict=False)
        if self.max_outside_fraction > 1:
            raise ConfigError(f"solver.max_outside_fraction={self.max_outside_fraction} must be a fraction in [0, 1]")
        if len(self.map_resolution) != 3 or min(self.map_resolution) < 4:
            raise ConfigError(f"solver.map_resolution={self.map_resolution} must be three ints >= 4")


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
    export_pad: bool = False  # pad every trajectory to one particle count (type -1)
    export_walls: str = "all"  # all | reachable: only wall particles within a neighbour radius of the fluid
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
            _positive(f"dataset.{key}", getattr(self, key), strict=False)
        if self.num_train + self.num_valid + self.num_test + len(self.viscosity_sweep) == 0:
            raise ConfigError("dataset has no scenes: set num_train, num_valid or num_test > 0")
        _positive("dataset.duration", self.duration)
        _positive("dataset.fps", self.fps)
        if round(self.duration * self.fps) < 2:  # training windows and eval's n+2 need frames n, n+1, n+2
            raise ConfigError(f"dataset.duration={self.duration} at dataset.fps={self.fps} gives "
                              f"{round(self.duration * self.fps) + 1} frames a scene, fewer than the 3 a training "
                              f"window needs: set dataset.duration >= {2 / self.fps:g}")
        _positive("dataset.frames_per_chunk", self.frames_per_chunk)
        _choice("dataset.export_walls", self.export_walls, ("all", "reachable"))
        _positive("dataset.workers", self.workers)
        _positive("dataset.parts", self.parts)
        if not 0 <= self.part < self.parts:
            raise ConfigError(f"dataset.part={self.part} must be in [0, dataset.parts={self.parts})")


@dataclass
class ModelConfig:
    """The network's shape: CConvNet takes it; its convolution keys (kernel_size ... normalize) are ConvOptions'
    fields and ContinuousConv's arguments, by name, with ConvOptions' defaults (tests/test_config.py holds them
    equal: this module imports no torch)."""

    name: str = "cconv"  # cconv | pcnn
    kernel_size: list[int] = field(default_factory=lambda: [4, 4, 4])
    channels: list[int] = field(default_factory=lambda: [32, 64, 64, 3])
    particle_radius: float = 0.025
    radius_scale: float = 1.5  # filter extent = radius_scale * 6 * particle_radius
    interpolation: str = "linear"
    mapping: str = "ball_to_cube_volume_preserving"
    align_corners: bool = True
    window: str = "poly6"
    normalize: bool = False
    use_viscosity: bool = False
    pcnn_hidden: int = 32
    # How inference runs, not what was learned (RUNTIME_KEYS: a checkpoint's stored values give way to the
    # command line's). bf16: the convolutions' GEMMs on bf16 operands, fp32 accumulation (fp32 where the CPU
    # has no native bf16); training refuses it. chunk_queries > 0: a frame of more fluid particles than that
    # runs search, geometry and convolution per chunk of that many, so its pairs never all exist at once
    # (large frames; the same bits as the whole frame); 0: always the whole frame.
    precision: str = "fp32"  # fp32 | bf16
    chunk_queries: int = 0

    def __post_init__(self) -> None:
        from pipeline.ops.options import INTERPOLATIONS, MAPPINGS, WINDOWS

        _choice("model.name", self.name, ("cconv", "pcnn"))
        _choice("model.precision", self.precision, ("fp32", "bf16"))
        if self.chunk_queries < 0:
            raise ConfigError(f"model.chunk_queries={self.chunk_queries} must be >= 0 (0: no chunking)")
        _choice("model.interpolation", self.interpolation, INTERPOLATIONS)
        _choice("model.mapping", self.mapping, MAPPINGS)
        _choice("model.window", self.window, WINDOWS)
        if len(self.kernel_size) != 3 or min(self.kernel_size) < 1:
            raise ConfigError(f"model.kernel_size={self.kernel_size} must be three ints >= 1")
        if len(self.channels) != 4 or min(self.channels) < 1 or self.channels[-1] != 3:
            raise ConfigError(f"model.channels={self.channels} must be four widths >= 1 ending in 3")
        _positive("model.particle_radius", self.particle_radius)
        _positive("model.radius_scale", self.radius_scale)

    RUNTIME_KEYS = ("precision", "chunk_queries")

    @property
    def extent(self) -> float:
        """Filter ball diameter: 1.5 * 6 * r = 0.225 m for the paper's network."""
        return self.radius_scale * 6 * self.particle_radius


@dataclass
class TrainConfig:
    iterations: int = 50000
    batch_size: int = 16
    lr: float = 1e-3
    adam_eps: float = 1e-6
    lr_schedule: str = "reference"  # reference (ends 3.125e-5) | paper (one more halving, 1.56e-5)
    loss_gamma: float = 0.5
    neighbor_scale: float = 40.0
    naive_loss: bool = False
    position_gradients: bool = True
    checkpoint_every: int = 1000
    validate_every: int = 1000
    shuffle_buffer: int = 512
    seed: int = 0
    device: str = "cpu"
    # processes loading batches while the main one trains (0: it loads them itself); any number gives the
    # same windows in the same order, so a run resumes with another
    num_workers: int = 0
    # a rerun finding last.pt: auto (resume if the config differs only in keys safe to change, else refuse),
    # changed (resume with the new values), never (move the old files aside and start afresh)
    resume: str = "auto"

    def __post_init__(self) -> None:
        _choice("train.lr_schedule", self.lr_schedule, ("reference", "paper"))
        _choice("train.resume", self.resume, ("auto", "changed", "never"))
        for key in ("iterations", "batch_size", "lr", "adam_eps", "loss_gamma", "neighbor_scale",
                    "checkpoint_every", "validate_every", "shuffle_buffer"):
            _positive(f"train.{key}", getattr(self, key))
        _positive("train.num_workers", self.num_workers, strict=False)


@dataclass
class EvalConfig:
    checkpoint: Optional[str] = None  # a checkpoint path or runs:/<mlflow run id>
    split: str = "test"
    init_stride: int = 5
    horizons: list[int] = field(default_factory=lambda: [1, 5, 10, 20, 50, 100])
    restart_horizons: list[int] = field(default_factory=list)  # rollouts from the Table 1 starts: errors at f+h
    sequence_end_frames: int = 10
    timing_repeats: int = 5
    max_scenes: Optional[int] = None
    device: str = "${train.device}"  # cpu, cuda or cuda:N; by default where the model trained

    def __post_init__(self) -> None:
        _choice("eval.split", self.split, ("train", "valid", "test"))
        _positive("eval.init_stride", self.init_stride)
        _positive("eval.timing_repeats", self.timing_repeats)
        if not self.horizons or min(self.horizons) < 1:
            raise ConfigError(f"eval.horizons={list(self.horizons)} must list rollout frames >= 1")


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
        if not self.scenes:
            raise ConfigError("rollout.suite.scenes is empty: name at least one scene")
        for s in self.simulators:
            _choice("rollout.suite.simulators", s, SIMULATORS)
        for name in self.thresholds:
            _choice("rollout.suite.thresholds", name, CHECKS)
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
            _positive("rollout.suite.max_frames", self.max_frames)
        _positive("rollout.suite.density_every", self.density_every)


@dataclass
class RolloutConfig:
    # null: the checkpoint this config's training wrote; a path; runs:/<mlflow run id>; dlf:<DLF weights file>
    checkpoint: Optional[str] = None
    scene: Optional[str] = None  # a SceneSpec JSON, or the name of a preset in conf/rollout/scenes/
    frames: Optional[int] = None  # steps after frame 0; None: the scene's duration
    export: list[str] = field(default_factory=list)  # npz, ply, vtk
    npz_layout: str = "run"  # run (one file, particles by id) | frame (one file per frame)
    render: bool = False
    render_every: int = 1  # every k-th frame is drawn
    gif_fps: float = 25.0
    domain_box: Optional[list[list[float]]] = None  # [[x, y, z] low, [x, y, z] high]: particles outside removed
    max_speed: Optional[float] = None  # clamp (m/s), off by default
    max_correction: Optional[float] = None  # clamp of the network's correction (m per step), off by default
    boundary_guard: bool = False  # particles that cross a wall are put back inside (counted per frame), off by default
    # a viscosity model's input nu set at test time (Fig. 6): one value, or one per fluid body; None: the scene's
    viscosity: Optional[list[float]] = None
    suite: Optional[SuiteConfig] = None

    def __post_init__(self) -> None:
        for f in self.export:
            _choice("rollout.export", f, EXPORT_FORMATS)
        _choice("rollout.npz_layout", self.npz_layout, ("run", "frame"))
        _positive("rollout.render_every", self.render_every)
        _positive("rollout.gif_fps", self.gif_fps)
        if self.frames is not None:
            _positive("rollout.frames", self.frames)
        for key in ("max_speed", "max_correction"):
            if getattr(self, key) is not None:
                _positive(f"rollout.{key}", getattr(self, key))
        if self.viscosity is not None and (not self.viscosity or min(self.viscosity) < 0):
            raise ConfigError(f"rollout.viscosity={self.viscosity} must list one value >= 0, or one per fluid body")
        box = self.domain_box
        if box is not None and not (len(box) == 2 and all(len(c) == 3 for c in box)
                                    and all(lo < hi for lo, hi in zip(*box))):
            raise ConfigError(f"rollout.domain_box={box} must be [[x, y, z] low, [x, y, z] high] with low < high")


@dataclass
class BenchConfig:
    target: str = "ops"  # ops | groundtruth | train
    sizes: list[int] = field(default_factory=lambda: [2000, 8000, 20000])
    repeats: int = 5
    warmup: int = 1
    with_open3d: bool = True
    with_reference: bool = True
    # target=train, the data loader: training iterations on dataset.store's train windows per batch size
    # and worker count, timed after `warmup` iterations ([] skips this part)
    loader_batches: list[int] = field(default_factory=lambda: [1, 4, 16])
    loader_workers: list[int] = field(default_factory=lambda: [0, 2])
    loader_iterations: int = 20
    device: str = "cpu"  # where the loader part trains (cuda: pinned memory)
    # the ops bench's scale table: one forward frame per size and precision, each in a fresh process (its
    # peak RSS), chunked by chunk_queries above that many fluid particles; [] leaves the table out
    scale_sizes: list[int] = field(default_factory=lambda: [10000, 100000, 1000000])
    scale_repeats: int = 2
    chunk_queries: int = 65536
    output: str = "${paths.reports}/bench"

    def __post_init__(self) -> None:
        _choice("bench.target", self.target, ("ops", "groundtruth", "train"))
        _positive("bench.repeats", self.repeats)
        _positive("bench.scale_repeats", self.scale_repeats)
        if not self.sizes or min(self.sizes) < 1:
            raise ConfigError("bench.sizes must list positive particle counts")
        if self.loader_batches and min(self.loader_batches) < 1:
            raise ConfigError(f"bench.loader_batches={list(self.loader_batches)} must list batch sizes >= 1 "
                              f"(or be [] to skip the data loader part)")
        if not self.loader_workers or min(self.loader_workers) < 0:
            raise ConfigError(f"bench.loader_workers={list(self.loader_workers)} must list worker counts >= 0")
        _positive("bench.loader_iterations", self.loader_iterations)
        if self.scale_sizes and min(self.scale_sizes) < 1:
            raise ConfigError("bench.scale_sizes must list positive particle counts (or be [] for no scale table)")
        if self.chunk_queries < 0:
            raise ConfigError(f"bench.chunk_queries={self.chunk_queries} must be >= 0 (0: no chunking)")


@dataclass
class _Common:
    paths: PathsConfig = field(default_factory=PathsConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)


@dataclass
class DataStageConfig(_Common):
    scene: SceneConfig = field(default_factory=SceneConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)


@dataclass
class TrainStageConfig(_Common):
    scene: SceneConfig = field(default_factory=SceneConfig)  # the distribution the data came from
    solver: SolverConfig = field(default_factory=SolverConfig)  # how it was simulated (dataset presets pick it)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass
class EvalStageConfig(TrainStageConfig):
    eval: EvalConfig = field(default_factory=EvalConfig)


ESTIMATE_GRADIENTS = ("positions", "features")


@dataclass
class EstimateConfig:
    """`lfcc estimate`: viscosity by gradient descent through a trained network (the paper's Table 3)."""

    # null: the checkpoint this config's training wrote; a path; runs:/<mlflow run id>
    checkpoint: Optional[str] = None
    split: str = "test"
    scenes: Optional[list[str]] = None  # scene ids of the store; None: every scene of the split
    starts: int = 10  # random initial values per scene (the paper: 10); 0: the loss surface only
    seed: int = 0
    bounds: list[float] = field(default_factory=lambda: [0.0, 0.5])  # nu = low + (high - low) sigmoid(theta)
    init_range: list[float] = field(default_factory=lambda: [0.01, 0.3])  # initial values, uniform
    window: int = 3  # learned steps per window, each compared with ground truth (docs/estimate.md: why 3)
    start_frames: list[int] = field(default_factory=lambda: [0, 10, 20])  # window starts: the motion early on
    iterations: int = 10  # L-BFGS iterations (strong-Wolfe line search) on theta
    lr: float = 1.0
    # positions: through the convolutions' geometry as well (our op has those gradients); features:
    # through the input features only (the reference's op); each listed mode is run and reported
    gradients: list[str] = field(default_factory=lambda: ["positions", "features"])
    surface_points: int = 11  # the loss on a grid of nu over bounds, per scene (0: none)
    device: str = "cpu"

    def __post_init__(self) -> None:
        _choice("estimate.split", self.split, ("train", "valid", "test"))
        if not self.gradients:
            raise ConfigError("estimate.gradients must list at least one of: positions, features")
        for g in self.gradients:
            _choice("estimate.gradients", g, ESTIMATE_GRADIENTS)
        for key in ("window", "iterations"):
            _positive(f"estimate.{key}", getattr(self, key))
        _positive("estimate.starts", self.starts, strict=False)
        if self.starts == 0 and self.surface_points == 0:
            raise ConfigError("estimate.starts=0 and estimate.surface_points=0: nothing to compute; set either > 0")
        _positive("estimate.lr", self.lr)
        _positive("estimate.surface_points", self.surface_points, strict=False)
        _range("estimate.bounds", self.bounds, low=0.0)
        _range("estimate.init_range", self.init_range)
        lo, hi = self.bounds
        if not lo < hi or not lo < self.init_range[0] <= self.init_range[1] < hi:
            raise ConfigError(f"estimate.init_range={list(self.init_range)} must lie strictly inside "
                              f"estimate.bounds={list(self.bounds)} (the sigmoid reaches the bounds only at infinity)")
        if not self.start_frames or min(self.start_frames) < 0:
            raise ConfigError(f"estimate.start_frames={list(self.start_frames)} must list frame indices >= 0")
        _choice("estimate.device", self.device.split(":")[0], ("cpu", "cuda"))


@dataclass
class EstimateStageConfig(TrainStageConfig):
    estimate: EstimateConfig = field(default_factory=EstimateConfig)


@dataclass
class RolloutStageConfig(TrainStageConfig):
    rollout: RolloutConfig = field(default_factory=RolloutConfig)


@dataclass
class ScalingConfig:
    """`report.sweep.scaling`: time per frame against fluid particle count, one cube of fluid in one container."""

    particles: list[int] = field(default_factory=lambda: [1000, 4000, 16000, 32000])
    container: str = "box"
    frames: int = 6  # 50 Hz frames simulated per DFSPH run (the first, with the boundary map, not timed)
    repeats: int = 2  # runs per size and setting: the time is their median
    learned_threads: int = 2

    def __post_init__(self) -> None:
        _choice("report.sweep.scaling.container", self.container, CONTAINERS)
        if len(self.particles) < 2 or min(self.particles) < 8:
            raise ConfigError("report.sweep.scaling.particles must list at least two counts >= 8")
        if self.frames < 3:
            raise ConfigError(f"report.sweep.scaling.frames={self.frames} must be >= 3 (one untimed, two timed)")
        _positive("report.sweep.scaling.repeats", self.repeats)
        _positive("report.sweep.scaling.learned_threads", self.learned_threads)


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
        _positive("report.sweep.max_scenes", self.max_scenes)
        _positive("report.sweep.repeats", self.repeats)
        safe_name("report.sweep.name", self.name, ConfigError)  # it and each label name folders
        for label in [*self.learned, *self.solver]:
            safe_name("report.sweep label", label, ConfigError)
        _positive("report.sweep.init_stride", self.init_stride)
        if self.particles is not None:
            _range("report.sweep.particles", self.particles, low=1)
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
        _choice("report.split", self.split, ("train", "valid", "test"))


@dataclass
class ReportStageConfig(_Common):
    scene: SceneConfig = field(default_factory=SceneConfig)  # the distribution and solver the dataset
    solver: SolverConfig = field(default_factory=SolverConfig)  # preset chose (a sweep runs on it)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)  # the store a sweep runs on
    report: ReportConfig = field(default_factory=ReportConfig)


@dataclass
class BenchStageConfig(DataStageConfig):
    model: ModelConfig = field(default_factory=ModelConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)


@dataclass
class DemoStageConfig(EvalStageConfig):
    report: ReportConfig = field(default_factory=ReportConfig)
    # the models the demo trains and evaluates (conf/experiment/ names)
    experiments: list[str] = field(default_factory=lambda: ["default"])


SCHEMAS = {
    "data": DataStageConfig,
    "train": TrainStageConfig,
    "eval": EvalStageConfig,
    "report": ReportStageConfig,
    "rollout": RolloutStageConfig,
    "estimate": EstimateStageConfig,
    "bench": BenchStageConfig,
    "demo": DemoStageConfig,
}


def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """A nested config container as {"dotted.key": leaf value}."""
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def register() -> None:
    cs = ConfigStore.instance()
    for name, schema in SCHEMAS.items():
        cs.store(name=f"schema_{name}", node=schema)


def _reject_unknown_keys(node: DictConfig, path: str = "") -> None:
    """`+key=value` can add keys a schema lacks; reject them as a misspelling would be."""
    schema = OmegaConf.get_type(node)
    fields = getattr(schema, "__dataclass_fields__", None)
    for key in node.keys():
        full = f"{path}{key}"
        if fields is not None and key not in fields and key != "hydra":
            raise ConfigError(f"unknown key {full!r}; {schema.__name__} accepts: {', '.join(fields)}")
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_none():
            _reject_unknown_keys(child, f"{full}.")


def validate(cfg: DictConfig):
    """The config as dataclass objects; raises ConfigError for unknown keys and out-of-range values."""
    _reject_unknown_keys(cfg)
    return OmegaConf.to_object(cfg)
