"""OBJ bodies (pipeline/scenes/shapes.py): open, flipped or unreadable meshes named, before sampling."""
import numpy as np
import pytest

from conftest import run_lfcc
from pipeline.errors import SpecError
from pipeline.scenes import containers, shapes


CUBE_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])


CUBE_FACES = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6),
              (0, 6, 4), (1, 5, 7), (1, 7, 3)]


@pytest.mark.parametrize("faces, message", [
    (CUBE_FACES[:-1], "not closed: 3 edges belong to one face only"),
    (CUBE_FACES[:-1] + [CUBE_FACES[-1][::-1]], "not consistently oriented: 3 edges run the same way"),
    (CUBE_FACES + [(0, 1, 7)], "shared by more than two faces"),
])
def test_open_or_flipped_obj_bodies_are_refused(tmp_path, faces, message):
    obj = tmp_path / "cube.obj"
    containers.write_obj(obj, CUBE_CORNERS, np.array(faces))
    with pytest.raises(SpecError, match=f"OBJ file .*cube.obj: .*{message}"):
        shapes.sample_body(str(obj), 0.3, np.eye(3), 0.05)


def test_closed_obj_cube_holds_the_cubes_particles(tmp_path):
    obj = tmp_path / "cube.obj"
    containers.write_obj(obj, CUBE_CORNERS, np.array(CUBE_FACES))
    assert len(shapes.sample_body(str(obj), 0.3, np.eye(3), 0.05)) == len(shapes.sample_body("cube", 0.3,
                                                                                              np.eye(3), 0.05)) == 216


@pytest.mark.parametrize("text, message", [
    (None, "cannot be read"),
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "line 3: a face needs 3 or more vertices defined before it"),
    ("v 0 0 nan\n", "line 1: a vertex needs 3 finite coordinates"),
    ("# nothing\n", "no vertices or faces"),
])
def test_unreadable_obj_files_are_named(tmp_path, text, message):
    obj = tmp_path / "body.obj"
    if text is not None:
        obj.write_text(text)
    with pytest.raises(SpecError, match=f"OBJ file .*body.obj.*{message}"):
        shapes.read_obj(obj)


def test_scenes_with_an_open_obj_body_exit_2(tmp_path):
    obj = tmp_path / "open.obj"
    containers.write_obj(obj, CUBE_CORNERS, np.array(CUBE_FACES[:-1]))
    r = run_lfcc("scenes", "dataset=demo", "scene=demo", f"scene.obj_files=[{obj}]", "scene.shapes=[]",
                 "tracking=off", root=tmp_path / "out")
    assert r.returncode == 2 and "open.obj: not closed" in r.stderr and "Traceback" not in r.stderr
