"""`lfcc data verify`: check a store and name every problem found."""
from __future__ import annotations

import numpy as np

from pipeline.config.checks import finite_number
from pipeline.scenes import containers
from pipeline.store.zarr_store import (STATIC, TRAJECTORIES, Store, StoreError, checksum_problem, expected_shapes,
                                       step_constants)

MAX_OUTSIDE = 0.01  # fraction of particles allowed outside the container (solver leakage)
SPEC_KEYS = ("container", "particle_radius", "duration", "fps")  # what train and eval read of a scene's spec


def unreadable_for_training(attrs: dict, scene_id: str, frames: int) -> list[str]:
    """What train or eval would fail on: a missing spec or spec key, an unknown container, no fps or gravity."""
    where = f"scene {scene_id}"
    spec = attrs.get("spec")
    if not isinstance(spec, dict):
        return [f"{where}: no scene spec attribute, which train and eval read: re-import it with `lfcc data import`"]
    problems = [f"{where}: its spec lacks {k!r}, which train and eval read" for k in SPEC_KEYS if k not in spec]
    problems += [f"{where}: its spec's {k} is {spec[k]!r}, not a positive finite number: rebuild or re-import it"
                 for k in SPEC_KEYS[1:] if k in spec and not (finite_number(spec[k]) and spec[k] > 0)]
    if spec.get("container", containers.IMPORTED) != containers.IMPORTED:
        try:
            containers.get(spec["container"])
        except ValueError as err:
            problems.append(f"{where}: {err}")
    try:
        step_constants(attrs, scene_id)
    except StoreError as err:
        problems.append(str(err))
    if frames < 3:
        problems.append(f"{where}: {frames} frames; a training clip needs 3")
    return problems


def verify_scene(store: Store, scene_id: str, entry: dict) -> list[str]:
    problems = []
    where = f"scene {scene_id}"
    try:
        group = store.open_scene(scene_id)
        attrs = dict(group.attrs)
    except Exception as err:  # noqa: BLE001 (any unreadable metadata is a finding)
        return [f"{where}: unreadable group: {err}"]
    data = {}
    for name in TRAJECTORIES + STATIC:
        try:
            data[name] = store.read_array(group, scene_id, name)
        except StoreError as err:
            problems.append(str(err))
            continue
        mismatch = checksum_problem(scene_id, name, data[name], attrs)
        if mismatch:
            problems.append(mismatch)
        if not np.isfinite(data[name]).all():
            problems.append(f"{where}: array {name!r} has non-finite values")
    if problems:
        return problems
    F = entry.get("frames")
    for name, shape in expected_shapes(entry).items():
        if data[name].shape != shape:
            problems.append(f"{where}: {name} has shape {data[name].shape}, the manifest says {shape}")
    unreadable = unreadable_for_training(attrs, scene_id, data["positions"].shape[0])
    if unreadable:
        return problems + unreadable
    spec = attrs["spec"]
    if F != int(round(spec["duration"] * spec["fps"])) + 1:
        problems.append(f"{where}: {F} frames, but {spec['duration']} s at {spec['fps']} Hz needs "
                        f"{int(round(spec['duration'] * spec['fps'])) + 1}")
    if data["boundary_points"].shape != data["boundary_normals"].shape:
        problems.append(f"{where}: boundary points and normals differ in shape")
    if spec["container"] != containers.IMPORTED:  # an imported scene's walls are all lfcc knows of its container
        c = containers.get(spec["container"])
        r = spec["particle_radius"]
        out = (~c.inside(data["positions"].reshape(-1, 3), margin=-2 * r)).reshape(data["positions"].shape[:2])
        worst = float(out.mean(1).max())
        if worst > MAX_OUTSIDE:
            problems.append(f"{where}: up to {100 * worst:.1f} % of the particles lie outside container "
                            f"{spec['container']!r} (allowed {100 * MAX_OUTSIDE:.0f} %)")
    return problems


def verify_store(store: Store) -> tuple[list[str], int]:
    """(problems, number of complete scenes checked)."""
    try:
        manifest = store.manifest()
    except StoreError as err:
        return [str(err)], 0
    problems, checked = [], 0
    for scene_id, entry in sorted(manifest["scenes"].items()):
        if entry.get("status") != "complete":
            problems.append(f"scene {scene_id}: {entry.get('status')}: {entry.get('error', 'not in the store')}")
            continue
        checked += 1
        if not store.scene_dir(scene_id).exists():
            problems.append(f"scene {scene_id}: listed complete in the manifest but missing on disk")
            continue
        problems += verify_scene(store, scene_id, entry)
    on_disk = {p.name for p in (store.path / "scenes").iterdir() if p.is_dir()} if (store.path / "scenes").exists() \
        else set()
    for extra in sorted(on_disk - set(manifest["scenes"])):
        problems.append(f"scene {extra}: on disk but not in the manifest")
    if not manifest["scenes"]:
        problems.append(f"{store.path}: the manifest lists no scenes")
    return problems, checked
