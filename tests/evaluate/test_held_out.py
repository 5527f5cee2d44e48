"""`lfcc eval` names the test scenes that share a seed with a scene the model trained on (not held out)."""
from conftest import tiny_arrays

from pipeline.evaluate.held_out import held_out_tag, held_out_warning, trained_on
from pipeline.model.checkpoint import TrainedModel
from pipeline.scenes.sampling import dataset_plan
from pipeline.store.zarr_store import Store
from omegaconf import OmegaConf

TRAINED_ON = {"name": "small", "seed": 0, "num_train": 3, "num_valid": 1, "num_test": 1, "viscosity_sweep": []}


def store_of_seeds(path, seeds: dict[str, int | None], split: str = "test") -> Store:
    store = Store(path).create("tested", 1)
    for sid, seed in seeds.items():
        attrs = {"fps": 50, "gravity": [0, -9.81, 0]} | ({} if seed is None else {"seed": seed})
        store.write_scene(sid, split, tiny_arrays(4), attrs, 4)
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
    assert "dataset.seed" in held_out_warning(seen, "default") and held_out_tag(seen) == "false"


def test_the_training_store_says_what_the_model_read_over_its_config(tmp_path):
    """Trained on a store built under dataset.seed=5 while the stored config says 0: the store's seeds count."""
    built = plan_seeds({**TRAINED_ON, "seed": 5})
    train_store = store_of_seeds(tmp_path / "train.zarr", {f"t{k}": s for k, s in enumerate(built["train"])}, "train")
    model = TrainedModel(None, "default", None, 10, {"model": {}, "dataset": {**TRAINED_ON,
                                                                              "store": str(train_store.path)}})
    store = store_of_seeds(tmp_path / "s.zarr", {"seed5": built["train"][1], "seed0": plan_seeds(TRAINED_ON)["train"][1]})
    assert trained_on(model, store, ["seed5", "seed0"]) == ["seed5"]


def test_another_dataset_seed_and_the_published_weights_are_held_out(tmp_path):
    other = plan_seeds({**TRAINED_ON, "seed": 16, "num_train": 0, "num_valid": 0, "num_test": 2})["test"]
    store = store_of_seeds(tmp_path / "s.zarr", {"a": other[0], "b": other[1]})
    assert trained_on(TrainedModel(None, "default", None, 10, {"model": {}, "dataset": TRAINED_ON}), store,
                      ["a", "b"]) == []
    assert held_out_tag([]) == "true"


def test_unknown_where_no_seed_can_say():
    """The published weights (trained elsewhere) and test scenes with no seed (imported): neither held out nor not."""
    published = TrainedModel(None, "published", None, 10, {"model": {}})
    assert trained_on(published, None, ["a"]) is None and held_out_tag(None) == "unknown"


def test_imported_test_scenes_are_unknown(tmp_path):
    store = store_of_seeds(tmp_path / "s.zarr", {"imported-0": None})
    model = TrainedModel(None, "default", None, 10, {"model": {}, "dataset": TRAINED_ON})
    assert trained_on(model, store, ["imported-0"]) is None
