"""Which test scenes a model has seen: a scene's seed comes from its data set's dataset.seed and its index over
all splits, so two data sets of one seed share scenes (a seed-0 test set's first test scenes are paper_cpu's
first training scenes, run for another duration), and scores on them are not held out."""
from __future__ import annotations

from omegaconf import OmegaConf

from pipeline.model.checkpoint import TrainedModel
from pipeline.scenes.sampling import dataset_plan
from pipeline.store.zarr_store import Store


def trained_on(tm: TrainedModel, store: Store, scene_ids: list[str]) -> list[str]:
    """The scenes among scene_ids drawn from the seed of one of the model's training scenes (none for the
    published weights, trained elsewhere)."""
    dataset = tm.config.get("dataset")
    if not isinstance(dataset, dict) or "seed" not in dataset:
        return []
    seeds = {seed for _, split, seed, _ in dataset_plan(OmegaConf.create(dataset)) if split == "train"}
    return [sid for sid in scene_ids if store.open_scene(sid).attrs.get("seed") in seeds]


def held_out_warning(seen: list[str], label: str) -> str:
    return (f"warning: {len(seen)} of these scenes ({', '.join(seen[:3])}{' ...' if len(seen) > 3 else ''}) share the "
            f"seed of a scene {label} trained on, so they are not held out: build test scenes under another "
            "dataset.seed (dataset=paper_test16 is the 16-s set held out from paper_cpu)")
