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
    .lfcc.lock                     held by the one process writing the store (pipeline.locks)

A scene becomes visible only by the final rename, so a killed writer leaves at most a
stale staging folder, which the next run removes and redoes; a rewrite swaps the new
version in with one atomic exchange, so a reader never finds the scene missing. Readers
for training and eval open scenes through `open_checked`, which checks the arrays against
the manifest and their checksums once. Only this package imports zarr.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import zarr

from pipeline import locks
from pipeline.errors import UserInputError
from pipeline.paths import atomic_write_text, read_json, rmtree_inside, safe_name, swap_in
from pipeline.versions import versions

FORMAT, VERSION = "lfcc.store", 1
TRAJECTORIES = ("positions", "velocities", "density")
STATIC = ("boundary_points", "boundary_normals")
SHARD_CHUNKS = 4  # chunks of frames per shard
READ_BY_MODELS = ("positions", "velocities", "boundary_points", "boundary_normals")  # what train and eval read
REBUILD = "rebuild it with `lfcc data` (`lfcc data verify` lists every problem)"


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


def checksum_problem(scene_id: str, name: str, data: np.ndarray, attrs) -> str | None:
    if checksum(data) != attrs.get("checksums", {}).get(name):
        return f"scene {scene_id}: array {name!r} does not match its checksum: the data changed after writing"
    return None


def expected_shapes(entry: dict) -> dict[str, tuple]:
    """The trajectory shapes a scene's manifest entry promises."""
    F, N = entry.get("frames"), entry.get("particles")
    return {"positions": (F, N, 3), "velocities": (F, N, 3), "density": (F, N)}


class Store:
    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._verified: set[str] = set()  # scenes open_checked has checked

    @property
    def manifest_path(self) -> Path:
        return self.path / "manifest.json"

    @property
    def staging(self) -> Path:
        return self.path / ".staging"

    @contextlib.contextmanager
    def writing(self) -> Iterator["Store"]:
        """Hold the store's lock: one writer at a time (InUseError naming the other one)."""
        if self.path.exists() and not self.path.is_dir():
            raise StoreError(f"{self.path} is a file, not a store folder: set dataset.store to a folder")
        with locks.exclusive(self.path, "store"):
            yield self

    def create(self, dataset: str, version: int) -> "Store":
        if not (self.path / "zarr.json").exists():
            root = zarr.open_group(self.path, mode="a", zarr_format=3)
            root.attrs.update({"format": FORMAT, "version": VERSION, "dataset": dataset, "dataset_version": version})
            root.require_group("scenes")
        if not self.manifest_path.exists():
            self._write_manifest({"format": FORMAT, "version": VERSION, "dataset": dataset,
                                  "dataset_version": version, "scenes": {}})
        rmtree_inside(self.staging, self.path)  # partial writes of a killed run
        return self

    @property
    def label(self) -> str:
        """<dataset>-v<version> as the store itself records it (a sweep's reference store has its own)."""
        m = self.manifest()
        return safe_name(f"{self.manifest_path}: dataset label", f"{m['dataset']}-v{m['dataset_version']}", StoreError)

    def manifest(self) -> dict:
        try:
            m = json.loads(self.manifest_path.read_text())
        except (FileNotFoundError, NotADirectoryError):
            raise StoreError(f"{self.path} is not an lfcc store (no manifest.json): build it with `lfcc data`") \
                from None
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise StoreError(f"{self.manifest_path} cannot be read as JSON ({type(err).__name__}: {err}); "
                             f"{REBUILD}") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT or not isinstance(m.get("scenes"), dict):
            raise StoreError(f"{self.manifest_path}: not an lfcc store manifest; {REBUILD}")
        return m

    def _write_manifest(self, m: dict) -> None:
        atomic_write_text(self.manifest_path, json.dumps(m, indent=1, sort_keys=True))

    def set_status(self, scene_id: str, entry: dict[str, Any]) -> None:
        m = self.manifest()
        m["scenes"][scene_id] = entry
        self._write_manifest(m)

    def scene_dir(self, scene_id: str) -> Path:
        return self.path / "scenes" / safe_name("scene id", scene_id, StoreError)

    def is_complete(self, scene_id: str) -> bool:
        entry = self.manifest()["scenes"].get(scene_id, {})
        return entry.get("status") == "complete" and (self.scene_dir(scene_id) / "zarr.json").exists()

    def scenes(self, split: str | None = None, status: str = "complete") -> list[str]:
        return sorted(sid for sid, e in self.manifest()["scenes"].items()
                      if e.get("status") == status and (split is None or e.get("split") == split))

    def write_scene(self, scene_id: str, split: str, arrays: dict[str, np.ndarray], attrs: dict[str, Any],
                    frames_per_chunk: int, manifest_extra: dict[str, Any] | None = None) -> None:
        """Write into .staging, then rename into scenes/: visible only when complete."""
        final = self.scene_dir(scene_id)  # checks the id before any path is built from it
        tmp = self.staging / scene_id
        rmtree_inside(tmp, self.path)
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
        swap_in(tmp, final, self.path)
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

    def other_radii(self, split: str, radius: float) -> list[float]:
        """The particle radii of the split's complete scenes (their specs') that differ from a network's `radius`:
        a network's filters and neighbour search are sized by it (an imported data set's is its dx / 2)."""
        specs = (self.open_scene(sid).attrs.get("spec") or {} for sid in self.scenes(split))
        radii = {float(spec["particle_radius"]) for spec in specs if "particle_radius" in spec}  # verify: the rest
        return sorted(r for r in radii if not math.isclose(r, radius, rel_tol=1e-6))

    def drop_scenes(self, keep: set[str]) -> None:
        """Remove every scene not in `keep` (manifest entry and folder)."""
        m = self.manifest()
        dropped = sorted(set(m["scenes"]) - keep)
        for sid in dropped:
            del m["scenes"][sid]
        self._write_manifest(m)  # first: a scene the manifest does not list is never read
        for sid in dropped:
            rmtree_inside(self.scene_dir(sid), self.path)

    def relabel(self, dataset: str, version: int) -> None:
        """Name the store for the data set it now holds (`lfcc data import dataset.replace=true`)."""
        m = self.manifest()
        m["dataset"], m["dataset_version"] = dataset, version
        self._write_manifest(m)
        root = zarr.open_group(self.path, mode="a", zarr_format=3)
        root.attrs.update({"dataset": dataset, "dataset_version": version})

    def fingerprint(self, scene_ids: list[str]) -> str:
        """What the scenes hold, in 16 hex digits: their ids, splits, sizes and array checksums. A training run
        records it, so resuming on data that changed under the same store path is caught."""
        entries = self.manifest()["scenes"]
        content = [[sid, entries[sid], dict(self.open_scene(sid).attrs).get("checksums")] for sid in scene_ids]
        return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]

    def read_array(self, group, scene_id: str, name: str) -> np.ndarray:
        """A whole array of a scene; StoreError naming it if it cannot be read."""
        try:
            return group[name][...]
        except Exception as err:  # noqa: BLE001 (a corrupted chunk or a missing file fails to decode)
            raise StoreError(f"scene {scene_id}: array {name!r} cannot be read (corrupted chunk or missing file: "
                             f"{type(err).__name__}: {err})") from None

    def open_checked(self, scene_id: str):
        """A complete scene for training or eval, its arrays checked once per Store against the manifest and
        their checksums (StoreError naming the scene and array otherwise)."""
        try:
            group = self.open_scene(scene_id)
            attrs = dict(group.attrs)
        except Exception as err:  # noqa: BLE001 (unreadable metadata)
            raise StoreError(f"scene {scene_id} of {self.path} cannot be opened ({type(err).__name__}: {err}); "
                             f"{REBUILD}") from None
        if scene_id in self._verified:
            return group
        shapes = expected_shapes(self.manifest()["scenes"].get(scene_id, {}))
        for name in READ_BY_MODELS:
            try:
                data = self.read_array(group, scene_id, name)
            except StoreError as err:
                raise StoreError(f"{err}; {REBUILD}") from None
            if name in shapes and data.shape != shapes[name]:
                raise StoreError(f"scene {scene_id}: {name} has shape {data.shape}, the manifest says "
                                 f"{shapes[name]}; {REBUILD}")
            problem = checksum_problem(scene_id, name, data, attrs)
            if problem:
                raise StoreError(f"{problem}; {REBUILD}")
        self._verified.add(scene_id)
        return group


def write_job(store: Store, spec, job: Path, result: dict, frames_per_chunk: int) -> None:
    """One finished ground-truth job (its .npy frames, spec and solver settings) into the store."""
    rebuild = f"delete {job} and rerun `lfcc data`: the scene is simulated again"
    solver, solver_scene = read_json(job / "solver.json", rebuild), read_json(job / "scene.json", rebuild)
    arrays = {name: np.load(job / f"{name}.npy") for name in TRAJECTORIES + STATIC}
    attrs = {"spec": json.loads(spec.to_json()), "solver": solver, "solver_scene": solver_scene,
             "gravity": solver_scene["Configuration"]["gravitation"],
             "effects": spec.active_effects(), "stats": result, "versions": versions(), "seed": spec.seed,
             "solver_threads": solver["threads"], "fps": spec.fps}
    store.write_scene(spec.scene_id, spec.split, arrays, attrs, frames_per_chunk, {"job_key": result.get("job_key")})
