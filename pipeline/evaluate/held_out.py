"""Which test scenes a model has seen: a scene's seed comes from its data set's dataset.seed and its index over
all splits, so two data sets of one seed share scenes (a seed-0 test set's first test scenes are paper_cpu's
first training scenes, run for another duration), and scores on them are not held out."""
from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from pipeline.model.checkpoint import TrainedModel
from pipeline.scenes.sampling import dataset_plan
from pipeline.store.zarr_store import Store, StoreError


def scene_seeds(store: Store, scene_ids: list[str]) -> dict[str, int | None]:
    """Each scene's stored seed (None for an imported scene, which has none)."""
    return {sid: store.open_scene(sid).attrs.get("seed") for sid in scene_ids}


def training_seeds(tm: TrainedModel) -> set[int] | None:
    """The seeds of the scenes the model trained on: read from its training store where that is still there
    (what it read, whatever the config says), else drawn as that config's plan draws them; None where neither
    can say (the published weights, trained elsewhere; an imported store, whose scenes carry no seed)."""
    dataset = tm.config.get("dataset")
    if not isinstance(dataset, dict):
        return None
    if dataset.get("store") and Path(dataset["store"]).exists():
        try:
            store = Store(dataset["store"])
            return set(scene_seeds(store, store.scenes("train")).values()) - {None} or None
        except StoreError:
            pass
    if "seed" not in dataset:
        return None
    return {seed for _, split, seed, _ in dataset_plan(OmegaConf.create(dataset)) if split == "train"}


def trained_on(tm: TrainedModel, store: Store, scene_ids: list[str]) -> list[str] | None:
    """The scenes among scene_ids drawn from the seed of one of the model's training scenes; None where that
    cannot be known (no training seeds, or test scenes with no seed)."""
    seeds = training_seeds(tm)
    if seeds is None:
        return None
    tested = scene_seeds(store, scene_ids)
    if all(seed is None for seed in tested.values()):
        return None
    return [sid for sid, seed in tested.items() if seed in seeds]


def held_out_tag(seen: list[str] | None) -> str:
    """MLflow's lfcc.held_out: true, false, or unknown."""
    return "unknown" if seen is None else str(not seen).lower()


def held_out_warning(seen: list[str], label: str) -> str:
    return (f"warning: {len(seen)} of these scenes ({', '.join(seen[:3])}{' ...' if len(seen) > 3 else ''}) were "
            f"drawn from the seed of a scene {label} trained on (the same scene wherever the scene settings match, "
            "run for this duration), so they are not held out: evaluate on scenes of another dataset.seed "
            "(for models trained on paper_cpu: dataset=paper_test16)")
