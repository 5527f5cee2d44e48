"""`lfcc demo` (make demo): the whole pipeline on the small demo preset, one parent MLflow run.

Data (scenes, ground truth, store), then for each of demo's experiments a training and
an evaluation run, then the report's Table 1 and Table 2 from those runs.
"""
from __future__ import annotations

from omegaconf import OmegaConf

from pipeline import config, data, tables, tracking
from pipeline.evaluate import stage as evaluate
from pipeline.report import stage as report
from pipeline.store.zarr_store import Store
from pipeline.train import stage as train_stage


def store_table(store: Store) -> str:
    m = store.manifest()["scenes"]
    return tables.markdown(["scene", "split", "status", "frames", "fluid particles", "boundary particles"],
                           [[sid, e["split"], e["status"], e.get("frames"), e.get("particles"),
                             e.get("boundary_particles")] for sid, e in sorted(m.items())])


def experiment_config(experiment: str):
    """demo's config with one experiment applied, as `lfcc demo +experiment=<name>` would compose it."""
    from hydra import compose

    command = config.running_command()
    user = command[0] if command else []
    cfg = compose(config_name="demo", overrides=[*user, f"+experiment={experiment}"])
    config.validate(cfg)
    return cfg


def run(cfg):
    with tracking.stage_run(cfg, "demo"):
        store = data.run(cfg)
        print(f"\nDemo store {store.path}:\n{store_table(store)}\n")
        for name in cfg.experiments:
            print(f"\n== demo: experiment {name}: train, then eval ==")
            variant = experiment_config(name)
            train_stage.run(variant)
            evaluate.run(variant)
        report_cfg = OmegaConf.merge(cfg, {"report": {"dataset": f"{cfg.dataset.name}-v{cfg.dataset.version}"}})
        print("\n== demo: report ==")
        return report.run(report_cfg)
