"""Export and import LagrangeBench-style HDF5 (`lfcc data export` / `lfcc data import`).

Layout, as LagrangeBench reads it: <dir>/{train,valid,test}.h5, one group per trajectory
("00000", ...) with `position` [T, N, 3] (fluid then wall particles, walls repeated in
every frame) and `particle_type` [N] (0 fluid, 1 solid wall), plus metadata.json.
lfcc adds what that format lacks, so a round trip loses nothing: `lfcc_velocity`,
`lfcc_density`, `lfcc_boundary_normals` datasets and the scene attributes as JSON.
Only this module imports h5py.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np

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


def import_h5(in_dir: Path, store: Store, frames_per_chunk: int) -> int:
    """Every trajectory of <in_dir>/{train,valid,test}.h5 into the store; returns the count."""
    meta = json.loads((in_dir / "metadata.json").read_text()) if (in_dir / "metadata.json").exists() else {}
    dt = float(meta.get("dt", 0.02))
    count = 0
    for split in SPLITS:
        path = in_dir / f"{split}.h5"
        if not path.exists():
            continue
        with h5py.File(path, "r") as f:
            for name in sorted(f):
                grp = f[name]
                types = grp["particle_type"][...]
                pos_all = grp["position"][...].astype(np.float32)
                fluid = types == FLUID
                pos, box = pos_all[:, fluid], pos_all[0, ~fluid]
                arrays = {"positions": pos, "boundary_points": box}
                if "lfcc_velocity" in grp:
                    arrays["velocities"] = grp["lfcc_velocity"][...]
                else:  # LagrangeBench stores positions only: backward differences
                    vel = np.zeros_like(pos)
                    vel[1:] = (pos[1:] - pos[:-1]) / dt
                    vel[0] = vel[1] if len(pos) > 1 else 0
                    arrays["velocities"] = vel
                arrays["density"] = grp["lfcc_density"][...] if "lfcc_density" in grp else \
                    np.zeros(pos.shape[:2], np.float32)
                if "lfcc_boundary_normals" in grp:
                    arrays["boundary_normals"] = grp["lfcc_boundary_normals"][...]
                else:
                    print(f"lfcc data import: {path.name}/{name} has no wall normals; they are stored as zeros",
                          file=sys.stderr)
                    arrays["boundary_normals"] = np.zeros_like(box)
                attrs = json.loads(grp.attrs["lfcc_attrs"]) if "lfcc_attrs" in grp.attrs else {"fps": 1.0 / dt}
                attrs.pop("checksums", None)
                scene_id = safe_name(f"{path}/{name}: scene id (attribute lfcc_scene_id or the group name)",
                                     str(grp.attrs.get("lfcc_scene_id", f"{in_dir.name}-{split}-{name}")), StoreError)
                store.write_scene(scene_id, split, {k: arrays[k] for k in TRAJECTORIES + STATIC}, attrs,
                                  frames_per_chunk)
                count += 1
    return count
