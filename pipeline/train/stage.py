"""`lfcc train`: stage 4. One process at a time trains a run (a lock on its folder); rank 0 of a
torchrun job tracks it in MLflow, the other ranks train untracked."""
from __future__ import annotations

import os
from pathlib import Path

from pipeline import locks, tracking
from pipeline.paths import model_dir
from pipeline.train.loop import train


def run(cfg) -> Path:
    rank = int(os.environ.get("RANK", "0"))
    if rank == 0:
        with locks.exclusive(model_dir(cfg), "training run"), tracking.stage_run(cfg, "train") as r:
            final = train(cfg, r)
    else:
        final = train(cfg, tracking.Run(None, 1))
    if rank == 0:
        print(f"lfcc train: model at {final}")
    return final
