"""`lfcc data`: scenes -> ground truth -> store -> verify, as one parent MLflow run."""
from __future__ import annotations

from pipeline import tracking
from pipeline.errors import StageFailed
from pipeline.groundtruth import stage as groundtruth
from pipeline.scenes import stage as scenes
from pipeline.store import stage as store_stage


def run(cfg):
    with tracking.stage_run(cfg, "data"):
        scenes.run(cfg)
        results = groundtruth.execute(cfg)
        store = store_stage.execute(cfg)
        failed = [s for s, r in results.items() if r["status"] != "ok"]
        if not failed:
            store_stage.verify(cfg)
    if failed:
        raise StageFailed(f"{len(failed)} scene(s) failed: {', '.join(failed)}; the others are in {store.path}")
    return store
