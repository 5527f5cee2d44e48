"""Export and import LagrangeBench-style HDF5 (`lfcc data export` / `lfcc data import`).

Layout, as LagrangeBench reads it: <dir>/{train,valid,test}.h5, one group per trajectory
("00000", ...) with `position` [T, N, 3] (fluid then wall particles, walls repeated in
every frame) and `particle_type` [N] (0 fluid, 1 solid wall), plus metadata.json.
lfcc adds what that format lacks, so a round trip loses nothing: `lfcc_velocity`,
`lfcc_density`, `lfcc_boundary_normals` datasets and the scene attributes as JSON.
Import checks each file and trajectory before it enters the store (HDF5, datasets present,
shapes that agree, finite values, a size that fits in memory, dt > 0) and raises a
UserInputError naming the file, the trajectory and the problem. Only this module imports h5py.
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import h5py
import numpy as np

from pipeline.errors import UserInputError
from pipeline.paths import atomic_write_text, safe_name
from pipeline.store.zarr_store import STATIC, TRAJECTORIES, Store, StoreError

FLUID, WALL = 0, 1
SPLITS = ("train", "valid", "test")


def export_h5(store: Store, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written, meta = [], {"case": "lfcc", "dim": 3, "solver": "DFSPH (SPlisHSPlasH)", "periodic_boundary_conditions":
                         [False, False, False], "particle_types": {"fluid": FLUID, "solid_wall": WALL}}
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for split in SPLITS:
        scenes = store.scenes(split)
        if not scenes:
            continue
        path = out_dir / f"{split}.h5"
        tmp = path.with_suffix(".h5.tmp")
        with h5py.File(tmp, "w") as f:
            for k, sid in enumerate(scenes):
                g = store.open_scene(sid)
                pos, box = g["positions"][...], g["boundary_points"][...]
                frames = pos.shape[0]
                grp = f.create_group(f"{k:05d}")
                grp.create_dataset("position", data=np.concatenate([pos, np.broadcast_to(box, (frames,) + box.shape)],
                                                                   axis=1), compression="gzip")
                grp.create_dataset("particle_type", data=np.r_[np.full(pos.shape[1], FLUID),
                                                               np.full(len(box), WALL)].astype(np.int64))
                grp.create_dataset("lfcc_velocity", data=g["velocities"][...], compression="gzip")
                grp.create_dataset("lfcc_density", data=g["density"][...], compression="gzip")
                grp.create_dataset("lfcc_boundary_normals", data=g["boundary_normals"][...])
                grp.attrs["lfcc_scene_id"] = sid
                grp.attrs["lfcc_attrs"] = json.dumps(dict(g.attrs))
                lo, hi = np.minimum(lo, pos.min((0, 1))), np.maximum(hi, pos.max((0, 1)))
                meta["dt"] = 1.0 / float(g.attrs.get("fps", 50))
            meta[f"num_trajs_{split}"] = len(scenes)
        tmp.replace(path)
        written.append(path)
    meta["bounds"] = [[float(a), float(b)] for a, b in zip(lo, hi)] if np.isfinite(lo).all() else None
    atomic_write_text(out_dir / "metadata.json", json.dumps(meta, indent=1))
    return written


def _memory_bytes() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def read_metadata(in_dir: Path) -> dict:
    """metadata.json (optional) with a usable time step dt between frames (default 0.02 s)."""
    path = in_dir / "metadata.json"
    try:
        meta = json.loads(path.read_text()) if path.exists() else {}
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise UserInputError(f"{path}: not readable JSON ({err})") from None
    dt = meta.get("dt", 0.02) if isinstance(meta, dict) else None
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
        raise UserInputError(f"{path}: dt={dt!r} must be the time between frames in seconds, a finite number > 0")
    return {**meta, "dt": float(dt)}


def open_h5(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise UserInputError(f"{path}: not a readable HDF5 file ({err}); give LagrangeBench-style "
                             f"{{train,valid,test}}.h5 (as `lfcc data export` writes)") from None


def read_dataset(grp, name: str, where: str) -> np.ndarray:
    """One dataset of a trajectory, checked: present, fits in memory, readable, finite."""
    ds = grp.get(name)
    if not isinstance(ds, h5py.Dataset):
        raise UserInputError(f"{where}: no dataset {name!r}")
    size = ds.size * ds.dtype.itemsize
    if size > _memory_bytes() // 2:
        raise UserInputError(f"{where}: dataset {name!r} claims shape {ds.shape} ({size / 2**30:.1f} GiB), more "
                             f"than half this machine's memory")
    try:
        data = ds[...]
    except (OSError, ValueError, TypeError, MemoryError) as err:
        raise UserInputError(f"{where}: dataset {name!r} cannot be read ({type(err).__name__}: {err})") from None
    if data.dtype.kind not in "biuf":
        raise UserInputError(f"{where}: dataset {name!r} holds {data.dtype}, not numbers")
    if not np.isfinite(data).all():
        raise UserInputError(f"{where}: dataset {name!r} has non-finite values (NaN or inf)")
    return data


def check_trajectory(arrays: dict[str, np.ndarray], where: str) -> None:
    """The shapes a store scene needs: [T, N, 3] fluid trajectories, [T, N] density, [M, 3] walls."""
    pos = arrays["positions"]
    frames, particles = pos.shape[:2]
    expected = {"positions": (frames, particles, 3), "velocities": (frames, particles, 3),
                "density": (frames, particles), "boundary_points": (len(arrays["boundary_points"]), 3),
                "boundary_normals": arrays["boundary_points"].shape}
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise UserInputError(f"{where}: {name} has shape {arrays[name].shape}, expected {shape}")
    if particles < 1:
        raise UserInputError(f"{where}: no fluid particles (particle_type {FLUID}): nothing to import")


def read_trajectory(grp, dt: float, where: str) -> dict[str, np.ndarray]:
    """The store arrays of one LagrangeBench trajectory (fluid and wall particles split by particle_type)."""
    if not isinstance(grp, h5py.Group):
        raise UserInputError(f"{where}: not a trajectory group (a LagrangeBench file has one group per trajectory)")
    types = read_dataset(grp, "particle_type", where)
    pos_all = read_dataset(grp, "position", where).astype(np.float32)
    if pos_all.ndim != 3 or pos_all.shape[2] != 3 or len(pos_all) == 0 or types.shape != pos_all.shape[1:2]:
        raise UserInputError(f"{where}: position has shape {pos_all.shape} and particle_type {types.shape}; "
                             f"expected [T, N, 3] with T >= 1, and [N]")
    if not np.isin(types, (FLUID, WALL)).all():
        raise UserInputError(f"{where}: particle_type holds {sorted(set(np.unique(types)) - {FLUID, WALL})}; "
                             f"only {FLUID} (fluid) and {WALL} (wall) are known")
    fluid = types == FLUID
    pos, box = pos_all[:, fluid], pos_all[0, ~fluid]
    arrays = {"positions": pos, "boundary_points": box}
    if "lfcc_velocity" in grp:
        arrays["velocities"] = read_dataset(grp, "lfcc_velocity", where)
    else:  # LagrangeBench stores positions only: backward differences
        vel = np.zeros_like(pos)
        vel[1:] = (pos[1:] - pos[:-1]) / dt
        vel[0] = vel[1] if len(pos) > 1 else 0
        arrays["velocities"] = vel
    arrays["density"] = read_dataset(grp, "lfcc_density", where) if "lfcc_density" in grp else \
        np.zeros(pos.shape[:2], np.float32)
    if "lfcc_boundary_normals" in grp:
        arrays["boundary_normals"] = read_dataset(grp, "lfcc_boundary_normals", where)
    else:
        print(f"lfcc data import: {where} has no wall normals; they are stored as zeros", file=sys.stderr)
        arrays["boundary_normals"] = np.zeros_like(box)
    check_trajectory(arrays, where)
    return arrays


def read_attrs(grp, dt: float, where: str) -> dict:
    if "lfcc_attrs" not in grp.attrs:
        return {"fps": 1.0 / dt}
    try:
        attrs = json.loads(grp.attrs["lfcc_attrs"])
    except (TypeError, ValueError) as err:
        raise UserInputError(f"{where}: attribute lfcc_attrs is not JSON ({err})") from None
    if not isinstance(attrs, dict):
        raise UserInputError(f"{where}: attribute lfcc_attrs is not a JSON object")
    return attrs


def import_h5(in_dir: Path, store: Store, frames_per_chunk: int) -> int:
    """Every trajectory of <in_dir>/{train,valid,test}.h5 into the store; returns the count."""
    dt = read_metadata(in_dir)["dt"]
    count = 0
    for split in SPLITS:
        path = in_dir / f"{split}.h5"
        if not path.exists():
            continue
        with open_h5(path) as f:
            for name in sorted(f):
                grp = f[name]
                where = f"{path}, trajectory {name}"
                arrays = read_trajectory(grp, dt, where)
                attrs = read_attrs(grp, dt, where)
                attrs.pop("checksums", None)
                scene_id = safe_name(f"{path}/{name}: scene id (attribute lfcc_scene_id or the group name)",
                                     str(grp.attrs.get("lfcc_scene_id", f"{in_dir.name}-{split}-{name}")), StoreError)
                store.write_scene(scene_id, split, {k: arrays[k] for k in TRAJECTORIES + STATIC}, attrs,
                                  frames_per_chunk)
                count += 1
    return count
