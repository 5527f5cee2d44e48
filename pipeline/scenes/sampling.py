"""Scene sampling: the same seed gives the same scenes.

Bodies are placed one by one at the lowest free position of a random (x, z) column
of the container's free space (eroded by one particle radius), never overlapping.
"""
from __future__ import annotations

import numpy as np

from pipeline.scenes import containers, shapes
from pipeline.scenes.spec import Body, SceneSpec, SpecError

PLACEMENT_TRIES = 60


def _keys(cells: np.ndarray) -> np.ndarray:
    c = cells + (1 << 20)
    return (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]


def _occupied_keys(points: np.ndarray, cell: float) -> np.ndarray:
    base = np.floor(points / cell).astype(np.int64)
    offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return np.unique(_keys((base[:, None, :] + offsets[None]).reshape(-1, 3)))


def place_body(local: np.ndarray, container: containers.Container, occupied: np.ndarray, radius: float,
               rng: np.random.Generator) -> np.ndarray | None:
    """Centre for a body (particles `local` about its centre), or None if no column fits it."""
    lo, hi = container.bounds()
    half = np.abs(local).max(0) + radius
    cell = 2 * radius
    low, high = lo[[0, 2]] + half[[0, 2]], hi[[0, 2]] - half[[0, 2]]
    if (low > high).any():
        return None  # wider than the container
    for _ in range(PLACEMENT_TRIES):
        x, z = rng.uniform(low, high)
        for y in np.arange(lo[1] + half[1], hi[1] - half[1], cell):
            pts = local + np.array([x, y, z])
            if not container.inside(pts, margin=radius).all():
                continue
            if len(occupied) and np.isin(_keys(np.floor(pts / cell).astype(np.int64)), occupied).any():
                continue
            return np.array([x, y, z])
    return None


BODY_DRAWS = 10


def _draw_and_place(scene_cfg, choices, container, occupied, budget: int, rng):
    """A random body that fits the free space and the particle budget: (Body, its particles) or None."""
    r = scene_cfg.particle_radius
    for _ in range(BODY_DRAWS):
        shape = str(rng.choice(choices))
        scale = float(rng.uniform(*scene_cfg.scale))
        rotation = shapes.random_rotation(rng)
        local = shapes.sample_body(shape, scale, rotation, 2 * r)
        if len(local) == 0 or len(local) > budget:
            continue
        centre = place_body(local, container, occupied, r, rng)
        if centre is None:
            continue
        vxz = rng.uniform(-scene_cfg.velocity_xz, scene_cfg.velocity_xz, size=2)
        vy = rng.uniform(-scene_cfg.velocity_y, scene_cfg.velocity_y)
        velocity = [float(vxz[0]), float(vy), float(vxz[1])]
        return Body(shape, scale, rotation.tolist(), centre.tolist(), velocity), local + centre
    return None


def sample_scene(scene_cfg, scene_id: str, split: str, seed: int, duration: float, fps: int,
                 viscosity: float | None = None) -> SceneSpec:
    rng = np.random.default_rng(seed)
    container = containers.get(str(rng.choice(list(scene_cfg.containers))))
    lo_b, hi_b = scene_cfg.bodies
    r = scene_cfg.particle_radius
    choices = list(scene_cfg.shapes) + list(scene_cfg.obj_files)
    bodies, occupied, total = [], np.zeros(0, dtype=np.int64), 0
    for _ in range(int(rng.integers(lo_b, hi_b + 1))):
        placed = _draw_and_place(scene_cfg, choices, container, occupied, scene_cfg.max_particles - total, rng)
        if placed is None:
            if not bodies:
                raise SpecError(f"scene {scene_id}: no {'/'.join(choices)} body of scale {list(scene_cfg.scale)} "
                                f"fits container {container.name!r} within scene.max_particles="
                                f"{scene_cfg.max_particles}; lower scene.scale")
            break
        body, particles = placed
        bodies.append(body)
        total += len(particles)
        occupied = np.union1d(occupied, _occupied_keys(particles, 2 * r))
    effects = {}
    for name in ("viscosity", "surface_tension", "vorticity", "drag"):
        e = scene_cfg.effects[name]
        if e is None:
            effects[name] = None
            continue
        params = {k: v for k, v in e.items() if k != "coefficient" and v is not None}
        coef = e.coefficient
        if isinstance(coef, (int, float)):
            params["coefficient"] = float(coef)
        else:  # a [low, high] range
            params["coefficient"] = float(rng.uniform(coef[0], coef[1])) if coef[1] > coef[0] else float(coef[0])
        effects[name] = params
    if viscosity is not None:
        if effects.get("viscosity") is None:
            raise SpecError("a viscosity sweep needs scene.effects.viscosity to be set")
        effects["viscosity"]["coefficient"] = float(viscosity)
    return SceneSpec(scene_id, split, seed, container.name, bodies, r, float(scene_cfg.density), float(duration),
                     int(fps), effects)


def dataset_plan(dataset_cfg) -> list[tuple[str, str, int, float | None]]:
    """(scene_id, split, seed, viscosity override) for every scene of the dataset, in order."""
    d = dataset_cfg
    plan, index = [], 0
    for split, count in (("train", d.num_train), ("valid", d.num_valid), ("test", d.num_test)):
        for k in range(count):
            plan.append((f"{d.name}-{split}-{k:05d}", split, _scene_seed(d.seed, index), None))
            index += 1
    for k, visc in enumerate(d.viscosity_sweep):  # one scene, differing only in viscosity
        plan.append((f"{d.name}-test-sweep-{k:02d}", "test", _scene_seed(d.seed, 10 ** 6), float(visc)))
    return plan


def _scene_seed(dataset_seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(dataset_seed), int(index)]).generate_state(1)[0])
