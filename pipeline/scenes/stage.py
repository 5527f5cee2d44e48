"""`lfcc scenes`: sample and validate the dataset's scene specs (JSON), one file per scene."""
from __future__ import annotations

from pathlib import Path

from pipeline import tracking
from pipeline.scenes import sampling
from pipeline.scenes.index import write_specs
from pipeline.scenes.spec import SceneSpec, validate


def sample_all(cfg) -> list[SceneSpec]:
    d = cfg.dataset
    specs = []
    for scene_id, split, seed, viscosity in sampling.dataset_plan(d):
        spec = sampling.sample_scene(cfg.scene, scene_id, split, seed, d.duration, d.fps, viscosity)
        validate(spec, cfg.scene.max_particles, cfg.scene.max_boundary_particles)
        specs.append(spec)
    return specs


def run(cfg) -> Path:
    with tracking.stage_run(cfg, "scenes") as tr:
        specs = sample_all(cfg)
        index = write_specs(cfg, specs)
        for k, s in enumerate(specs):
            tr.log_metric("scene_particles", sum(len(p) for p in s.body_particles()), step=k)
            tr.log_metric("scene_bodies", len(s.bodies), step=k)
        tr.log_artifact(index.parent, "scenes")
    print(f"lfcc scenes: {len(specs)} scene specs in {index.parent}")
    return index
