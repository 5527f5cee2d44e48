"""eval: the evaluation protocol."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from pipeline.config.checks import choice, positive
from pipeline.errors import ConfigError


@dataclass
class EvalConfig:
    # null: this config's training run; a checkpoint path; a shipped model's name (models/); runs:/<mlflow run
    # id>; dlf:<DLF weights file>
    checkpoint: Optional[str] = None
    split: str = "test"
    init_stride: int = 5
    horizons: list[int] = field(default_factory=lambda: [1, 5, 10, 20, 50, 100])
    restart_horizons: list[int] = field(default_factory=list)  # rollouts from the Table 1 starts: errors at f+h
    sequence_end_frames: int = 10
    timing_repeats: int = 5
    max_scenes: Optional[int] = None
    device: str = "${train.device}"  # cpu, cuda or cuda:N; by default where the model trained

    def __post_init__(self) -> None:
        choice("eval.split", self.split, ("train", "valid", "test"))
        positive("eval.init_stride", self.init_stride)
        positive("eval.timing_repeats", self.timing_repeats)
        if not self.horizons or min(self.horizons) < 1:
            raise ConfigError(f"eval.horizons={list(self.horizons)} must list rollout frames >= 1")
