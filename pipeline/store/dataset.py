"""Training clips from the store: a clip is frames (n, n+1, n+2) of one scene plus its boundary, or at a
frame stride s, frames (n, n+s, n+2s), whose step is s frame intervals.

A map-style dataset whose keys are (clip index, rotation angle): `order(epoch)` lists an
epoch's keys in the order training takes them (clips read in scene order, chunk-friendly,
into a shuffle buffer and drawn from it at random, each with a random angle about y), from
(seed, epoch) alone, so a DataLoader's workers only load what the main process names and any
number of workers gives the same samples in the same order. Each process (each worker) opens
the store itself. Samples are rotated about y (positions, velocities, boundary points, normals
and gravity alike). Each sample carries its step's interval `dt` (the scene's frame interval times the
clip's stride) and `gravity`, which the step integrates with.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.errors import UserInputError
from pipeline.scenes.spec import viscosity_coefficient
from pipeline.store.zarr_store import Store, StoreError, step_constants


@dataclass
class Clip:
    scene_id: str
    frame: int  # n, its first: a clip of 3 is frames n, n+1, n+2
    stride: int = 1  # frames between its steps: n, n+s, n+2s


Key = tuple[int, float | None]  # (index into ClipDataset.clips, angle about y or None: not rotated)
SCENES_KEPT = 8  # scenes whose static arrays a process keeps: a shuffle buffer spans a few scenes at a time


def rotation_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=np.float32)


class ClipDataset(torch.utils.data.Dataset):
    def __init__(self, store_path, split: str, frames: int = 3, rotate: bool = True, shuffle_buffer: int = 512,
                 seed: int = 0, shard: tuple[int, int] = (0, 1), strides: tuple[int, ...] = (1,)):
        self.store_path, self.split, self.frames = str(store_path), split, frames
        self.rotate, self.shuffle_buffer, self.seed = rotate, shuffle_buffer, seed
        self._handles: tuple[int, Store, dict] | None = None  # (process id, its store, its open scenes)
        manifest = Store(self.store_path).manifest()["scenes"]
        self.scene_ids = Store(self.store_path).scenes(split)
        if not self.scene_ids:
            raise StoreError(f"{self.store_path} has no complete scenes in split {split!r}: build the store with "
                             f"`lfcc data` (dataset.num_{split} > 0) or point dataset.store at one that has them")
        self.particles = {sid: int(manifest[sid]["particles"]) for sid in self.scene_ids}
        clips = [Clip(sid, n, s) for sid in self.scene_ids for s in strides
                 for n in range(manifest[sid]["frames"] - (frames - 1) * s)]
        self.clips = clips[shard[0]::shard[1]]  # (rank, world size) under torchrun
        if not self.clips:  # else a training loop waits forever for its first sample
            longest = max(manifest[sid]["frames"] for sid in self.scene_ids)
            span = (frames - 1) * min(strides)
            raise UserInputError(f"{self.store_path}: no {split} clips: a clip spans {span + 1} frames "
                                 f"(n to n+{span}), its {len(self.scene_ids)} scenes have at most {longest}; "
                                 f"rebuild the store with a longer dataset.duration (at least {span} frame "
                                 f"intervals, e.g. dataset.duration=1.0)")

    def __len__(self) -> int:
        return len(self.clips)

    def fingerprint(self) -> str:
        """The split's content (Store.fingerprint)."""
        return Store(self.store_path).fingerprint(self.scene_ids)

    def mean_particles(self) -> float:
        """Fluid particles per clip, averaged over the clips."""
        return sum(self.particles[c.scene_id] for c in self.clips) / len(self.clips)

    def spread(self, count: int) -> list[int]:
        """Indices of up to `count` clips evenly spaced over the split (every scene, start to end)."""
        n = len(self.clips)
        return sorted({k * n // min(count, n) for k in range(min(count, n))})

    def order(self, epoch: int) -> list[Key]:
        """The epoch's keys in training order; the same in every process for the same (seed, epoch)."""
        # [seed, epoch, 0]: the stream the single-process reader drew (0 was its worker id), so
        # checkpoints written before the DataLoader resume on the same clips
        rng = np.random.default_rng([self.seed, epoch, 0])
        keys: list[Key] = []
        buffer: list[int] = []

        def draw() -> None:  # a clip from the buffer, then its angle: the order of the draws is the stream
            i = buffer.pop(int(rng.integers(len(buffer))))
            keys.append((i, float(rng.uniform(0, 2 * math.pi)) if self.rotate else None))

        for i in range(len(self.clips)):
            buffer.append(i)
            if len(buffer) >= self.shuffle_buffer:
                draw()
        while buffer:
            draw()
        return keys

    def __getitem__(self, key: Key) -> dict:
        index, angle = key
        return self.sample(self.clips[index], angle)

    def __iter__(self):
        """The first epoch's samples in training order, loaded in this process (validation, checks)."""
        return (self[key] for key in self.order(0))

    def __getstate__(self) -> dict:  # a worker started by spawn opens its own handles
        return {**self.__dict__, "_handles": None}

    def _open(self) -> tuple[Store, dict]:
        """This process's store and open scenes: zarr handles are opened lazily in each process (each
        DataLoader worker), never shared with the process that forked it."""
        if self._handles is None or self._handles[0] != os.getpid():
            self._handles = (os.getpid(), Store(self.store_path), {})
        return self._handles[1], self._handles[2]

    def _scene(self, scene_id: str) -> dict:
        store, scenes = self._open()
        if scene_id not in scenes:
            if len(scenes) >= SCENES_KEPT:
                del scenes[next(iter(scenes))]  # the scene opened first
            g = store.open_checked(scene_id)
            dt, gravity = step_constants(g.attrs, scene_id)
            scenes[scene_id] = {"group": g, "box": g["boundary_points"][...], "normals": g["boundary_normals"][...],
                                "viscosity": viscosity_coefficient(g.attrs["spec"]), "dt": dt,
                                "gravity": np.asarray(gravity, dtype=np.float32)}
        return scenes[scene_id]

    def sample(self, clip: Clip, angle: float | None = None) -> dict:
        """The clip's frames, rotated about y by angle (None: as stored)."""
        s = self._scene(clip.scene_id)
        span = slice(clip.frame, clip.frame + (self.frames - 1) * clip.stride + 1, clip.stride)
        pos = s["group"]["positions"][span]
        vel = s["group"]["velocities"][span]
        box, normals, gravity = s["box"], s["normals"], s["gravity"]
        if angle is not None:
            R = rotation_y(angle)
            pos, vel, box, normals, gravity = pos @ R.T, vel @ R.T, box @ R.T, normals @ R.T, gravity @ R.T
        item = {f"pos{k}": torch.from_numpy(np.ascontiguousarray(pos[k])) for k in range(self.frames)}
        item |= {f"vel{k}": torch.from_numpy(np.ascontiguousarray(vel[k])) for k in range(self.frames)}
        item |= {"box": torch.from_numpy(np.ascontiguousarray(box)),
                 "box_normals": torch.from_numpy(np.ascontiguousarray(normals)),
                 "viscosity": torch.tensor(s["viscosity"], dtype=torch.float32),
                 "dt": s["dt"] * clip.stride, "gravity": torch.from_numpy(np.ascontiguousarray(gravity)),
                 "scene_id": clip.scene_id, "frame": clip.frame}
        return item
