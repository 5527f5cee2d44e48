"""`lfcc bench`: dispatch on bench.target."""
from __future__ import annotations

import importlib


def run(cfg):
    module = {"ops": "pipeline.bench.ops", "groundtruth": "pipeline.bench.groundtruth",
              "train": "pipeline.bench.train"}[cfg.bench.target]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError:
        print(f"lfcc bench: bench.target={cfg.bench.target} is not built yet (issue #5)")
        raise SystemExit(3) from None
    return mod.run(cfg)
