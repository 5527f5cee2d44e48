"""`lfcc eval` names the test scenes that share a seed with a scene the model trained on (not held out)."""
import numpy as np

from pipeline.evaluate.held_out import held_out_warning, trained_on
from pipeline.model.checkpoint import TrainedModel
from pipeline.scenes.sampling import dataset_plan
from pipeline.store.zarr_store import Store
from omegaconf import OmegaConf

TRAINED_ON = {"name": "small", "seed": 0, "num_train": 3, "num_valid": 1, "num_test": 1, "viscosity_sweep": []}


def store_of_seeds(path, seeds: dict[str, int]) -> Store:
    store = Store(path).create("tested", 1)
    arrays = {"positions": np.zeros((4, 2, 3)), "velocities": np.zeros((4, 2, 3)), "density": np.zeros((4, 2)),
              "boundary_points": np.ones((3, 3)), "boundary_normals": np.ones((3, 3))}
    for sid, seed in seeds.items():
        store.write_scene(sid, "test", arrays, {"fps": 50, "gravity": [0, -9.81, 0], "seed": seed}, 4)
    return store


def plan_seeds(dataset: dict) -> dict[str, int]:
    return {split: [seed for _, s, seed, _ in dataset_plan(OmegaConf.create(dataset)) if s == split]
            for split in ("train", "valid", "test")}


def test_a_test_scene_drawn_from_a_training_seed_is_named(tmp_path):
    seeds = plan_seeds(TRAINED_ON)
    # a seed-0 test set of 16-s scenes starts at index 0: its scenes are the training set's first ones
    longer = plan_seeds({**TRAINED_ON, "name": "longer", "num_train": 0, "num_valid": 0, "num_test": 2})["test"]
    assert longer == seeds["train"][:2]
    store = store_of_seeds(tmp_path / "s.zarr", {"longer-0": longer[0], "longer-1": longer[1],
                                                 "own-test": seeds["test"][0], "valid": seeds["valid"][0]})
    model = TrainedModel(None, "default", None, 10, {"model": {}, "dataset": TRAINED_ON})
    seen = trained_on(model, store, store.scenes("test"))
    assert seen == ["longer-0", "longer-1"]
    assert "2 of these scenes (longer-0, longer-1)" in held_out_warning(seen, "default")
    assert "dataset.seed" in held_out_warning(seen, "default")


def test_another_dataset_seed_and_the_published_weights_are_held_out(tmp_path):
    other = plan_seeds({**TRAINED_ON, "seed": 16, "num_train": 0, "num_valid": 0, "num_test": 2})["test"]
    store = store_of_seeds(tmp_path / "s.zarr", {"a": other[0], "b": other[1]})
    assert trained_on(TrainedModel(None, "default", None, 10, {"model": {}, "dataset": TRAINED_ON}), store,
                      ["a", "b"]) == []
    published = TrainedModel(None, "published", None, 10, {"model": {}})
    assert trained_on(published, store, ["a", "b"]) == []
