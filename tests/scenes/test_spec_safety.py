"""Scene specs (pipeline/scenes/spec.py): every value checked before any work, names that climb out, and what
a spec would allocate (bodies, emitted particles, boundary samples) bounded before it is."""
import copy
import math
import re
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from conftest import composed, demo_spec, preset
from pipeline.errors import SpecError, UserInputError
from pipeline.paths import job_dir
from pipeline.rollout import emitters
from pipeline.scenes.spec import SceneSpec, validate

NAN, INF = math.nan, math.inf


def with_body(d: dict) -> dict:
    """The emitter-and-obstacle preset with a small fluid body beside the obstacle."""
    body = {"shape": "cube", "scale": 0.2, "rotation": np.eye(3).tolist(), "position": [-0.6, 1.2, -0.6],
            "velocity": [0.0, 0.0, 0.0]}
    return {**copy.deepcopy(d), "bodies": [body]}


def changed(d: dict, path: str, value) -> dict:
    """d with the value at a dotted path (list indices as numbers) replaced."""
    d = copy.deepcopy(d)
    *parents, last = [int(k) if k.isdigit() else k for k in path.split(".")]
    node = d
    for k in parents:
        node = node[k]
    node[last] = value
    return d


BASE = with_body(preset("emitter_obstacle"))


def test_specs_with_a_climbing_scene_id_are_refused_on_load_and_validation():
    with pytest.raises(SpecError, match="scene_id '../../victim' is not a safe name"):
        SceneSpec.from_dict(demo_spec(scene_id="../../victim"))
    spec = SceneSpec.from_dict(demo_spec())
    spec.scene_id = "../../victim"
    with pytest.raises(SpecError, match="scene_id"):
        validate(spec)
    with pytest.raises(UserInputError, match="scene id"):
        job_dir(composed("data"), "../../victim")


def test_spec_missing_a_field_is_named(tmp_path):
    d = demo_spec()
    del d["duration"]
    with pytest.raises(SpecError, match="lacks duration"):
        SceneSpec.from_dict(d)


@pytest.mark.parametrize("change, message", [
    ({"duration": math.inf}, "duration must be positive and finite"),
    ({"fps": math.nan}, "fps must be positive and finite"),
])
def test_spec_with_non_finite_timing_is_refused(change, message):
    with pytest.raises(SpecError, match=message):
        validate(SceneSpec.from_dict(demo_spec(**change)))


def test_huge_bodies_are_refused_before_their_lattice_is_allocated():
    d = demo_spec()
    d["bodies"][0]["scale"] = 30.0  # its lattice alone would be ~30 GB
    tracemalloc.start()
    try:
        with pytest.raises(SpecError, match=r"body 0 does not fit: its volume, about .* m\^3, exceeds the "
                                            r"container's 16 m\^3"):
            validate(SceneSpec.from_dict(d), max_particles=60000)
        d["bodies"][0]["scale"] = 1.5  # fits the box, but holds thousands of particles
        with pytest.raises(SpecError, match=r"about [0-9.e+]+ particles, over the limit of 1000"):
            validate(SceneSpec.from_dict(d), max_particles=1000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2 ** 20


def test_the_base_scene_is_valid_and_its_emitted_count_is_what_the_nozzles_emit():
    spec = SceneSpec.from_dict(BASE)
    validate(spec)
    e, r = spec.emitters[0], spec.particle_radius
    end = (spec.num_frames - 1) / spec.fps
    pos, _ = emitters.Nozzles(spec.emitters, r, spec.offset).due(end)
    assert len(pos) == e.layers_until(r, end) * e.layer_size(r) == 1500  # 60 layers of 5 x 5: every 25 ms to 1.5 s


@pytest.mark.parametrize("shape", ["disc", "square"])
def test_the_layer_size_matches_the_lattice_it_counts(shape):
    r, spacing = 0.025, 0.05
    for size in np.linspace(0.025, 0.6, 40):
        e = SceneSpec.from_dict(changed(BASE, "emitters.0.shape", shape)).emitters[0]
        e.size = float(size)
        k = math.floor(size / spacing + 1e-9)
        i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1))  # the lattice as it was built before
        inside = (i * i + j * j) * spacing ** 2 <= size ** 2 * (1 + 1e-9) if shape == "disc" else np.ones_like(i)
        assert e.layer_size(r) == int(inside.sum()) == len(emitters.layer_offsets(e, r))


SPEC_CASES = {
    "body position NaN": ("bodies.0.position", [NAN, 1.0, 0.0], r"body 0 position must be \[x, y, z\] of finite"),
    "body velocity inf": ("bodies.0.velocity", [0.0, INF, 0.0], "body 0 velocity must be"),
    "body rotation scaled": ("bodies.0.rotation", [[3, 0, 0], [0, 1, 0], [0, 0, 1]], "body 0 rotation must be a 3x3"),
    "obstacle scale NaN": ("obstacles.0.scale", NAN, "obstacle 0 scale must be positive and finite"),
    "obstacle rotation NaN": ("obstacles.0.rotation", [[NAN, 0, 0], [0, 1, 0], [0, 0, 1]], "obstacle 0 rotation"),
    "obstacle position string": ("obstacles.0.position", "middle", "obstacle 0 position must be"),
    "emitter direction NaN": ("emitters.0.direction", [0.0, NAN, 0.0], "emitter 0 direction must be a non-zero"),
    "emitter start NaN": ("emitters.0.start", NAN, "emitter 0 start must be a finite number, got nan"),
    "emitter rate inf": ("emitters.0.rate", INF, "emitter 0 rate must be a finite number or null, got inf"),
    "emitter size string": ("emitters.0.size", "big", "emitter 0 size must be a finite number"),
    "emitter speed NaN": ("emitters.0.speed", NAN, "emitter 0 speed must be a finite number"),
    "emitter position NaN": ("emitters.0.position", [NAN, 1.6, 0.0], "emitter 0 position must be"),
    "emitter of 1 km": ("emitters.0.size", 1000.0, r"emitter 0 needs particle_radius <= size <= the container's"),
    "emitter after the end": ("emitters.0.start", 5.0, "emitter 0 starts at 5.0 s, outside the scene's 0-3 s"),
    "emitter before the start": ("emitters.0.start", -1.0, "emitter 0 starts at -1.0 s, outside"),
    "offset NaN": ("offset", [0.0, NAN, 0.0], "offset must be"),
    "effect coefficient inf": ("effects", {"viscosity": {"method": "standard", "viscosity": INF}},
                               r"viscosity parameters \['viscosity'\] must be finite numbers >= 0"),
}


@pytest.mark.parametrize("case", SPEC_CASES)
def test_bad_scene_values_are_refused_naming_the_field_before_any_allocation(case):
    path, value, words = SPEC_CASES[case]
    spec = SceneSpec.from_dict(changed(BASE, path, value))
    refused_before_allocating(lambda: validate(spec), f"scene emitter_obstacle: {words}")


def refused_before_allocating(call, match: str) -> None:
    """call() raises SpecError matching match, having allocated under 50 MiB on the way."""
    tracemalloc.start()
    try:
        with pytest.raises(SpecError, match=match):
            call()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50 * 2 ** 20


def test_emitted_particles_count_against_max_particles_before_any_is_made():
    spec = SceneSpec.from_dict(changed(BASE, "emitters.0.rate", 1e9))
    refused_before_allocating(lambda: validate(spec, max_particles=60000),
                              r"emitter 0 would bring the emitted particles to about 3.75e\+10 over the scene's 3 s, "
                              r"over the limit of 60000 \(scene.max_particles\): lower its rate, size or stop, or "
                              r"raise scene.max_particles")
    with pytest.raises(SpecError, match="over the limit of 1000 .scene.max_particles"):
        validate(SceneSpec.from_dict(BASE), max_particles=1000)  # 1500 emitted


def test_bodies_and_emitted_particles_are_counted_together():
    spec = SceneSpec.from_dict(BASE)
    bodies = sum(len(p) for p in spec.body_particles())
    validate(spec, max_particles=bodies + 1500)
    with pytest.raises(SpecError, match=f"{bodies} particles in its bodies and 1500 emitted exceed the limit of "
                                        f"{bodies + 1499} .scene.max_particles.: lower the bodies' scale or the "
                                        f"emitters' rate, or raise scene.max_particles"):
        validate(spec, max_particles=bodies + 1499)


def cube_obj(path: Path, half: float) -> Path:
    """A closed, outward-oriented cube mesh of side 2 * half, standing on y = 0."""
    v = [(x, y, z) for x in (-half, half) for y in (0, 2 * half) for z in (-half, half)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(f"f {a + 1} {b + 1} {c + 1}\n"
                                                                           for a, b, c in faces))
    return path


def test_boundary_samples_of_a_huge_container_are_refused_before_sampling(tmp_path):
    spec = SceneSpec.from_dict({**BASE, "container": str(cube_obj(tmp_path / "km.obj", 500.0)), "obstacles": []})
    refused_before_allocating(lambda: validate(spec),
                              r"about 5\.81e\+09 boundary particles \(surface area / particle spacing\^2\), over "
                              r"the limit of 10000000 \(scene.max_boundary_particles\).*raise "
                              r"scene.max_boundary_particles")


def test_the_boundary_estimate_is_what_sampling_returns():
    spec = SceneSpec.from_dict(BASE)
    scene_domain = spec.domain()
    estimate = scene_domain.boundary_count(spec.particle_radius)
    points, _ = scene_domain.boundary_particles(spec.particle_radius, spec.seed)
    assert 0.95 * estimate <= len(points) <= estimate
    with pytest.raises(SpecError, match=re.escape(f"about {estimate:.3g} boundary particles")):
        validate(spec, max_boundary_particles=estimate - 1)


def test_boundary_samples_of_a_huge_obstacle_are_refused_before_sampling():
    spec = SceneSpec.from_dict(changed(BASE, "obstacles.0.scale", 2000.0))
    refused_before_allocating(lambda: validate(spec), r"boundary particles \(surface area / particle spacing\^2\), "
                                                      r"over the limit of 10000000 \(scene.max_boundary_particles\)")
