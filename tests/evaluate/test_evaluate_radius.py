"""`lfcc eval` refuses a model sized for another particle radius than the scenes' (an imported data set's dx / 2)."""
import numpy as np
import pytest

from pipeline.evaluate.stage import EvalInputError, check_radius
from pipeline.model.checkpoint import TrainedModel
from pipeline.store.zarr_store import Store


def store_of_radius(path, radius: float) -> Store:
    store = Store(path).create("imported", 1)
    arrays = {"positions": np.zeros((4, 2, 3)), "velocities": np.zeros((4, 2, 3)), "density": np.zeros((4, 2)),
              "boundary_points": np.ones((3, 3)), "boundary_normals": np.ones((3, 3))}
    spec = {"container": "imported", "particle_radius": radius, "duration": 0.06, "fps": 50}
    store.write_scene("imported-0", "test", arrays, {"fps": 50, "gravity": [0, -9.81, 0], "spec": spec}, 4)
    return store


def model_of_radius(radius: float) -> TrainedModel:
    return TrainedModel(None, "default", None, 10, {"model": {"particle_radius": radius}})


def test_a_model_of_another_radius_is_refused_naming_the_key(tmp_path):
    store = store_of_radius(tmp_path / "s.zarr", 0.02)
    with pytest.raises(EvalInputError, match=r"trained with model.particle_radius=0.025.* particle radius 0.02: "
                                             r"evaluate a model trained on them .*model.particle_radius=0.02"):
        check_radius(model_of_radius(0.025), store, "test")


def test_a_model_of_the_scenes_radius_is_evaluated(tmp_path):
    store = store_of_radius(tmp_path / "s.zarr", 0.02)
    check_radius(model_of_radius(0.02), store, "test")
    assert Store(tmp_path / "s.zarr").other_radii("test", 0.02) == []
