"""estimate: viscosity by backpropagation (Table 3)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from pipeline.config.checks import choice, in_range, positive
from pipeline.errors import ConfigError

ESTIMATE_GRADIENTS = ("positions", "features")


@dataclass
class EstimateConfig:
    """`lfcc estimate`: viscosity by gradient descent through a trained network (the paper's Table 3)."""

    # null: the checkpoint this config's training wrote; a path; a shipped model's name; runs:/<mlflow run id>
    checkpoint: Optional[str] = None
    split: str = "test"
    scenes: Optional[list[str]] = None  # scene ids of the store; None: every scene of the split
    starts: int = 10  # random initial values per scene (the paper: 10); 0: the loss surface only
    seed: int = 0
    bounds: list[float] = field(default_factory=lambda: [0.0, 0.5])  # nu = low + (high - low) sigmoid(theta)
    init_range: list[float] = field(default_factory=lambda: [0.01, 0.3])  # initial values, uniform
    steps: int = 3  # learned steps from each start frame, each compared with ground truth (docs/estimate.md: why 3)
    start_frames: list[int] = field(default_factory=lambda: [0, 10, 20])  # the motion early on
    iterations: int = 10  # L-BFGS iterations (strong-Wolfe line search) on theta
    lr: float = 1.0
    # positions: through the convolutions' geometry as well (our op has those gradients); features:
    # through the input features only (the reference's op); each listed mode is run and reported
    gradients: list[str] = field(default_factory=lambda: ["positions", "features"])
    surface_points: int = 11  # the loss on a grid of nu over bounds, per scene (0: none)
    device: str = "cpu"

    def __post_init__(self) -> None:
        choice("estimate.split", self.split, ("train", "valid", "test"))
        if not self.gradients:
            raise ConfigError("estimate.gradients must list at least one of: positions, features")
        for g in self.gradients:
            choice("estimate.gradients", g, ESTIMATE_GRADIENTS)
        for key in ("steps", "iterations"):
            positive(f"estimate.{key}", getattr(self, key))
        positive("estimate.starts", self.starts, strict=False)
        if self.starts == 0 and self.surface_points == 0:
            raise ConfigError("estimate.starts=0 and estimate.surface_points=0: nothing to compute; set either > 0")
        positive("estimate.lr", self.lr)
        positive("estimate.surface_points", self.surface_points, strict=False)
        in_range("estimate.bounds", self.bounds, low=0.0)
        in_range("estimate.init_range", self.init_range)
        lo, hi = self.bounds
        if not lo < hi or not lo < self.init_range[0] <= self.init_range[1] < hi:
            raise ConfigError(f"estimate.init_range={list(self.init_range)} must lie strictly inside "
                              f"estimate.bounds={list(self.bounds)} (the sigmoid reaches the bounds only at infinity)")
        if not self.start_frames or min(self.start_frames) < 0:
            raise ConfigError(f"estimate.start_frames={list(self.start_frames)} must list frame indices >= 0")
        choice("estimate.device", self.device.split(":")[0], ("cpu", "cuda"))
