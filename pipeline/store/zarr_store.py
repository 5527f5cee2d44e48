"""The zarr v3 store: one group per scene under scenes/, a manifest, atomic scene writes.

Layout (docs/store-format.md):
  <name>-v<version>.zarr/
    zarr.json                      root group (attrs: format, dataset, version)
    manifest.json                  scenes, their split and status (written atomically)
    scenes/<scene_id>/             one group per complete scene
      positions, velocities [F, N, 3] float32; density [F, N] float32 (sharded over frames)
      boundary_points, boundary_normals [M, 3] float32
      attrs: spec, solver, solver_scene, effects, stats, versions, seed, solver_threads, fps, gravity, checksums
    .staging/<scene_id>/           a scene being written; moved into scenes/ when complete

A scene becomes visible only by the final rename, so a killed writer leaves at most a
stale staging folder, which the next run removes and redoes. Only this package imports zarr.
"""
from __future__ import annotations

from pipeline.errors import UserInputError

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from pipeline.paths import atomic_write_text

FORMAT, VERSION = "lfcc.store", 1
TRAJECTORIES = ("positions", "velocities", "density")
STATIC = ("boundary_points", "boundary_normals")
SHARD_CHUNKS = 4  # chunks of frames per shard


class StoreError(UserInputError):
    """A store that is missing, malformed or not what the caller asked for."""


def step_constants(attrs, scene_id: str) -> tuple[float, tuple[float, ...]]:
    """A scene's frame interval (1 / fps) and gravity vector, the constants the learned step integrates with.

    Stores sharded before the `gravity` attribute existed have it in the solver scene they record."""
    gravity = attrs.get("gravity") or attrs.get("solver_scene", {}).get("Configuration", {}).get("gravitation")
    if not attrs.get("fps") or gravity is None:
        raise StoreError(f"scene {scene_id} records no fps or gravity attribute, which train and eval step with: "
                         "rebuild it with `lfcc shard` or re-import it with `lfcc data import`")
    return 1.0 / float(attrs["fps"]), tuple(float(g) for g in gravity)


def checksum(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


class Store:
    def __init__(self, path: Path | str):
        self.path = Path(path)

    @property
    def manifest_path(self) -> Path:
        return self.path / "manifest.json"

    @property
    def staging(self) -> Path:
        return self.path / ".staging"

    def create(self, dataset: str, version: int) -> "Store":
        if not (self.path / "zarr.json").exists():
            root = zarr.open_group(self.path, mode="a", zarr_format=3)
            root.attrs.update({"format": FORMAT, "version": VERSION, "dataset": dataset, "dataset_version": version})
            root.require_group("scenes")
        if not self.manifest_path.exists():
            self._write_manifest({"format": FORMAT, "version": VERSION, "dataset": dataset,
                                  "dataset_version": version, "scenes": {}})
        shutil.rmtree(self.staging, ignore_errors=True)  # partial writes of a killed run
        return self

    @property
    def label(self) -> str:
        """<dataset>-v<version> as the store itself records it (a sweep's reference store has its own)."""
        m = self.manifest()
        return f"{m['dataset']}-v{m['dataset_version']}"

    def manifest(self) -> dict:
        try:
            m = json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            raise StoreError(f"{self.path} is not an lfcc store (no manifest.json): build it with `lfcc data`") \
                from None
        if m.get("format") != FORMAT:
            raise StoreError(f"{self.manifest_path}: not an lfcc store manifest")
        return m

    def _write_manifest(self, m: dict) -> None:
        atomic_write_text(self.manifest_path, json.dumps(m, indent=1, sort_keys=True))

    def set_status(self, scene_id: str, entry: dict[str, Any]) -> None:
        m = self.manifest()
        m["scenes"][scene_id] = entry
        self._write_manifest(m)

    def scene_dir(self, scene_id: str) -> Path:
        return self.path / "scenes" / scene_id

    def is_complete(self, scene_id: str) -> bool:
        entry = self.manifest()["scenes"].get(scene_id, {})
        return entry.get("status") == "complete" and (self.scene_dir(scene_id) / "zarr.json").exists()

    def scenes(self, split: str | None = None, status: str = "complete") -> list[str]:
        return sorted(sid for sid, e in self.manifest()["scenes"].items()
                      if e.get("status") == status and (split is None or e.get("split") == split))

    def write_scene(self, scene_id: str, split: str, arrays: dict[str, np.ndarray], attrs: dict[str, Any],
                    frames_per_chunk: int, manifest_extra: dict[str, Any] | None = None) -> None:
        """Write into .staging, then rename into scenes/: visible only when complete."""
        tmp = self.staging / scene_id
        shutil.rmtree(tmp, ignore_errors=True)
        group = zarr.open_group(tmp, mode="w", zarr_format=3)
        sums = {}
        for name in TRAJECTORIES:
            data = np.asarray(arrays[name], dtype=np.float32)
            per_chunk = max(1, min(frames_per_chunk, data.shape[0]))
            per_shard = per_chunk * min(SHARD_CHUNKS, -(-data.shape[0] // per_chunk))
            chunk, shard = (per_chunk,) + data.shape[1:], (per_shard,) + data.shape[1:]
            arr = group.create_array(name, shape=data.shape, chunks=chunk, shards=shard, dtype="float32")
            for start in range(0, data.shape[0], shard[0]):  # a shard's worth of frames per write
                arr[start:start + shard[0]] = data[start:start + shard[0]]
            sums[name] = checksum(data)
        for name in STATIC:
            data = np.asarray(arrays[name], dtype=np.float32)
            group.create_array(name, data=data)
            sums[name] = checksum(data)
        group.attrs.update({**attrs, "checksums": sums})
        final = self.scene_dir(scene_id)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        try:
            self.staging.rmdir()
        except OSError:  # another scene is being staged
            pass
        self.set_status(scene_id, {"split": split, "status": "complete", "frames": int(arrays["positions"].shape[0]),
                                   "particles": int(arrays["positions"].shape[1]),
                                   "boundary_particles": int(arrays["boundary_points"].shape[0]),
                                   **(manifest_extra or {})})

    def open_scene(self, scene_id: str):
        return zarr.open_group(self.scene_dir(scene_id), mode="r", zarr_format=3)

    def read(self, scene_id: str, name: str, frames: slice | None = None) -> np.ndarray:
        arr = self.open_scene(scene_id)[name]
        return arr[frames] if frames is not None else arr[...]
