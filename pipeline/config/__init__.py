"""Structured configs (dataclasses) of every stage, one module per config group, registered with Hydra's
ConfigStore: every default lives here, once, with its reason; the YAML files in conf/ are presets that change
some of them (each group's default option changes none: tests/config/test_config.py holds it to its schema).

Each stage's primary config in conf/ starts from `schema_<stage>` (stages.py), so an unknown key or a wrong
type fails at composition, and `validate` (registry.py: OmegaConf.to_object, which runs each dataclass's
__post_init__, checks.py) rejects out-of-range values, naming the key and what is allowed. Both happen before
any work, with exit code 2 (see cli.py). This package is the lowest layer above the ops: it imports no stage.
"""
from pipeline.errors import ConfigError
from pipeline.config.vocabulary import CONTAINERS, SHAPES, BOUNDARY_METHODS, EFFECT_METHODS
from pipeline.config.paths import PathsConfig
from pipeline.config.tracking import TrackingConfig
from pipeline.config.scene import (
    ViscosityConfig, SurfaceTensionConfig, VorticityConfig, DragConfig,
    EffectsConfig, SceneConfig)
from pipeline.config.solver import SolverConfig
from pipeline.config.dataset import DatasetConfig
from pipeline.config.model import ModelConfig
from pipeline.config.train import TrainConfig
from pipeline.config.eval import EvalConfig
from pipeline.config.rollout import EXPORT_FORMATS, SIMULATORS, CHECKS, Threshold, SuiteConfig, RolloutConfig
from pipeline.config.bench import BenchConfig
from pipeline.config.estimate import ESTIMATE_GRADIENTS, EstimateConfig
from pipeline.config.report import ScalingConfig, SweepConfig, ReportConfig
from pipeline.config.stages import (
    DataStageConfig, TrainStageConfig, EvalStageConfig, EstimateStageConfig,
    RolloutStageConfig, ReportStageConfig, BenchStageConfig, DemoStageConfig, SCHEMAS)
from pipeline.config.registry import register, running_command, validate

__all__ = [
    "ConfigError", "CONTAINERS", "SHAPES", "BOUNDARY_METHODS", "EFFECT_METHODS", "PathsConfig", "TrackingConfig",
    "ViscosityConfig", "SurfaceTensionConfig", "VorticityConfig", "DragConfig", "EffectsConfig", "SceneConfig",
    "SolverConfig", "DatasetConfig", "ModelConfig", "TrainConfig", "EvalConfig", "EXPORT_FORMATS", "SIMULATORS",
    "CHECKS", "Threshold", "SuiteConfig", "RolloutConfig", "BenchConfig", "ESTIMATE_GRADIENTS", "EstimateConfig",
    "ScalingConfig", "SweepConfig", "ReportConfig", "DataStageConfig", "TrainStageConfig", "EvalStageConfig",
    "EstimateStageConfig", "RolloutStageConfig", "ReportStageConfig", "BenchStageConfig", "DemoStageConfig",
    "SCHEMAS", "register", "running_command", "validate",
]
