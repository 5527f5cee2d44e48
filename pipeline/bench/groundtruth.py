"""`lfcc bench bench.target=groundtruth`: what each solver effect costs (pipeline.groundtruth.effect_costs)
on the dataset's first scene, sampled from the configured distribution."""
from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from pipeline import tracking
from pipeline.groundtruth.effect_costs import effect_costs, markdown
from pipeline.scenes import sampling
from pipeline.timing import machine, write_results

def run(cfg) -> Path:
    out = Path(cfg.bench.output)
    with tracking.stage_run(cfg, "bench-groundtruth") as tr:
        sid, split, seed, _ = sampling.dataset_plan(cfg.dataset)[0]
        base = sampling.sample_scene(cfg.scene, sid, split, seed, cfg.dataset.duration, cfg.dataset.fps)
        rows = effect_costs(base, OmegaConf.to_container(cfg.solver, resolve=True), out)
        for k, r in enumerate(rows):
            if r["wall_s_per_sim_s"]:
                tr.log_metric(f"cost_{r['effect']}_{r['method']}", r["wall_s_per_sim_s"])
        return write_results(out, "groundtruth", {**machine(), "rows": rows}, markdown(rows), tr)
