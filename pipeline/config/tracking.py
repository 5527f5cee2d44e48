"""tracking: MLflow."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from pipeline.config.checks import positive
from pipeline.errors import ConfigError
from pipeline.paths import safe_name


@dataclass
class TrackingConfig:
    enabled: bool = True
    # None: $MLFLOW_TRACKING_URI if set, else sqlite:///<paths.root>/mlflow.db
    uri: Optional[str] = None
    experiment: str = "lfcc"
    run_name: Optional[str] = None
    metric_batch: int = 200

    def __post_init__(self) -> None:
        positive("tracking.metric_batch", self.metric_batch)
        if self.run_name is not None:  # names the checkpoint and eval folders
            safe_name("tracking.run_name", self.run_name, ConfigError)
