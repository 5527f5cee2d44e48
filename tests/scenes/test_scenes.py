"""Scene sampling and spec validation (no solver needed)."""
import json

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from pipeline import config
from pipeline.groundtruth import effects as fx
from pipeline.paths import CONF_DIR
from pipeline.scenes import boundary, containers, sampling
from pipeline.scenes.spec import SceneSpec, SpecError, validate

config.register()


def data_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="data", overrides=["dataset=demo", "scene=demo", *overrides])


def sample(cfg, index=0):
    sid, split, seed, visc = sampling.dataset_plan(cfg.dataset)[index]
    return sampling.sample_scene(cfg.scene, sid, split, seed, cfg.dataset.duration, cfg.dataset.fps, visc)


def test_same_seed_same_scenes_other_seed_other_scenes():
    cfg = data_cfg()
    a = [sample(cfg, k).to_json() for k in range(4)]
    assert a == [sample(cfg, k).to_json() for k in range(4)]
    assert a != [sample(data_cfg("dataset.seed=7"), k).to_json() for k in range(4)]


def test_sampled_scenes_are_valid_and_bodies_inside_without_overlap():
    cfg = data_cfg("scene.bodies=[3,3]")
    for k in range(4):
        spec = sample(cfg, k)
        validate(spec)
        c = containers.get(spec.container)
        parts = spec.body_particles()
        for p in parts:
            assert c.inside(p, margin=spec.particle_radius).all()
        pos = np.concatenate(parts)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos)) * 9
        assert d.min() > 1.9 * spec.particle_radius


def test_every_container_is_a_closed_outward_mesh():
    for name, c in containers.CONTAINERS.items():
        v, f = c.mesh()
        edges = {}
        for t in f:
            for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
                edges[(a, b)] = edges.get((a, b), 0) + 1
        assert all(k == 1 and edges.get((b, a)) == 1 for (a, b), k in edges.items()), name
        tri = v[f]
        volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
        assert volume > 8.0, name  # outward orientation gives a positive volume
        lo, hi = c.bounds()
        assert hi[1] == 4.0 and lo[1] >= -0.36 - 1e-9


def surface_area(verts: np.ndarray, faces: np.ndarray) -> float:
    tri = verts[faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def test_boundary_particles_density_and_normals_point_into_the_fluid():
    c = containers.get("bowl")
    v, f = c.mesh()
    pts, nrm = boundary.sample_surface(v, f, 0.025, seed=1)
    assert len(pts) == boundary.target_count(surface_area(v, f), 0.025)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, rtol=1e-5)
    assert c.inside(pts + 0.05 * nrm).mean() > 0.99  # a step along the normal lands in the fluid


def test_effects_map_to_exactly_the_methods_asked_for():
    off = fx.material({"viscosity": None, "surface_tension": None, "vorticity": None, "drag": None}, 1000.0)
    assert all(off[k] == 0 for k in ("viscosityMethod", "surfaceTensionMethod", "vorticityMethod", "dragMethod"))
    on = fx.material({"viscosity": {"method": "weiler_2018", "coefficient": 0.02},
                      "surface_tension": {"method": "akinci_2013", "coefficient": 0.05}}, 1000.0)
    # 2.19 reads a method's parameters only from the block named after the method
    assert on["viscosityMethod"] == 6 and on["Weiler et al. 2018"] == {"viscosity": 0.02}
    assert on["surfaceTensionMethod"] == 2 and on["Akinci et al. 2013"] == {"surfaceTension": 0.05}
    assert on["vorticityMethod"] == 0 and on["dragMethod"] == 0 and "viscosity" not in on
    with pytest.raises(ValueError, match="ignore"):
        fx.check_material({**off, "viscosityTypo": 1})
    with pytest.raises(ValueError, match="valid viscosity method"):
        fx.check_material({**off, "viscosityMethod": 9})
    with pytest.raises(ValueError, match="is ignored: viscosityMethod is 0"):
        fx.check_material({**off, "Weiler et al. 2018": {"viscosity": 0.3}})
    with pytest.raises(ValueError, match="would ignore: viscoTypo"):
        fx.check_material({**on, "Weiler et al. 2018": {"viscoTypo": 0.3}})


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["bodies"][0].update(shape="/no/such/mesh.obj"), "neither a built-in shape .* nor an existing OBJ"),
    (lambda d: d["effects"].update(glitter={"method": "sparkle"}), "unknown effect 'glitter'"),
    (lambda d: d["effects"].update(viscosity={"method": "honey", "coefficient": 1}), "viscosity method 'honey'"),
    (lambda d: d.update(particle_radius=-0.025), "particle_radius must be positive"),
    (lambda d: d["bodies"][0].update(scale=9.0), "does not fit"),
    (lambda d: d.update(container="teapot"), "unknown container 'teapot'"),
    (lambda d: d.update(colour="blue"), "unknown scene spec keys: colour"),
])
def test_bad_specs_are_rejected_with_clear_messages(edit, message):
    d = json.loads(sample(data_cfg()).to_json())
    edit(d)
    with pytest.raises(SpecError, match=message):
        validate(SceneSpec.from_dict(d))


def test_scene_stage_rejects_bodies_that_cannot_fit():
    cfg = data_cfg("scene.scale=[3.0,3.0]")
    with pytest.raises(SpecError, match="fits container .* lower scene.scale"):
        sample(cfg)


def test_user_obj_shapes_are_volume_sampled_like_the_built_in_ones(tmp_path):
    from pipeline.scenes import shapes

    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    hull = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6),
            (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    obj = tmp_path / "cube.obj"
    containers.write_obj(obj, corners, np.array(hull))
    rot = shapes.random_rotation(np.random.default_rng(0))
    ours = shapes.sample_body(str(obj), 0.47, rot, 0.05)
    builtin = shapes.sample_body("cube", 0.47, rot, 0.05)
    assert len(ours) == len(builtin) > 500
    np.testing.assert_allclose(np.sort(ours, axis=0), np.sort(builtin, axis=0))
