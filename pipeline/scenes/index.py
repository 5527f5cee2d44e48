"""A data set's scene specs on disk: one JSON file per scene and index.json, written by `lfcc scenes`
and read by the stages that simulate and shard them."""
from __future__ import annotations

import json
from pathlib import Path

from pipeline.paths import atomic_write_text, read_json, safe_name, scenes_dir
from pipeline.scenes.spec import SceneSpec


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
    index = read_json(path, "rerun `lfcc scenes` (or `lfcc data`) with the same dataset to rebuild it")
    return [SceneSpec.load(path.parent / safe_name(f"{path}: scene file", e["file"])) for e in index["scenes"]]
