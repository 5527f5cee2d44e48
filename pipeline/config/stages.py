"""Each stage's whole config (schema_<stage> in Hydra's ConfigStore): the groups it composes."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config.bench import BenchConfig
from pipeline.config.dataset import DatasetConfig
from pipeline.config.estimate import EstimateConfig
from pipeline.config.eval import EvalConfig
from pipeline.config.model import ModelConfig
from pipeline.config.paths import PathsConfig
from pipeline.config.report import ReportConfig
from pipeline.config.rollout import RolloutConfig
from pipeline.config.scene import SceneConfig
from pipeline.config.solver import SolverConfig
from pipeline.config.tracking import TrackingConfig
from pipeline.config.train import TrainConfig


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


@dataclass
class EstimateStageConfig(TrainStageConfig):
    estimate: EstimateConfig = field(default_factory=EstimateConfig)


@dataclass
class RolloutStageConfig(TrainStageConfig):
    rollout: RolloutConfig = field(default_factory=RolloutConfig)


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
