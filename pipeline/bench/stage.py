"""`lfcc bench`: dispatch on bench.target."""
from __future__ import annotations

import importlib


def run(cfg):
    module = {"ops": "pipeline.bench.ops", "groundtruth": "pipeline.bench.groundtruth",
              "train": "pipeline.bench.train"}[cfg.bench.target]
    mod = importlib.import_module(module)
    return mod.run(cfg)
