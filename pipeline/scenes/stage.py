"""`lfcc scenes`: sample and validate the dataset's scene specs (JSON), one file per scene."""
from __future__ import annotations

import json
from pathlib import Path

from pipeline import tracking
from pipeline.paths import Paths, atomic_write_text, safe_name
from pipeline.scenes import sampling
from pipeline.scenes.spec import SceneSpec, validate


def scenes_dir(cfg) -> Path:
    return Paths.from_config(cfg.paths).scenes / cfg.dataset.name


def sample_all(cfg) -> list[SceneSpec]:
    d = cfg.dataset
    specs = []
    for scene_id, split, seed, viscosity in sampling.dataset_plan(d):
        spec = sampling.sample_scene(cfg.scene, scene_id, split, seed, d.duration, d.fps, viscosity)
        validate(spec, cfg.scene.max_particles)
        specs.append(spec)
    return specs


def write_specs(cfg, specs: list[SceneSpec]) -> Path:
    out = scenes_dir(cfg)
    for spec in specs:
        path = out / f"{spec.scene_id}.json"
        if not path.exists() or path.read_text() != spec.to_json():
            spec.save(path)
    index = {"dataset": cfg.dataset.name, "seed": cfg.dataset.seed,
             "scenes": [{"scene_id": s.scene_id, "split": s.split, "file": f"{s.scene_id}.json"} for s in specs]}
    atomic_write_text(out / "index.json", json.dumps(index, indent=1))
    return out / "index.json"


def load_index(cfg) -> list[SceneSpec]:
    path = scenes_dir(cfg) / "index.json"
    if not path.exists():
        raise FileNotFoundError(f"no scene specs at {path}: run `lfcc scenes` (or `lfcc data`) with the same "
                                f"dataset first")
    index = json.loads(path.read_text())
    return [SceneSpec.load(path.parent / safe_name(f"{path}: scene file", e["file"])) for e in index["scenes"]]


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
