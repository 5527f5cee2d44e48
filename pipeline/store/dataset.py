"""Training windows from the store: frames (n, n+1, n+2) of one scene plus its boundary.

An IterableDataset, safe with DataLoader workers: each worker opens the store itself,
takes every num_workers-th window, reads them in scene order (chunk-friendly) into a
shuffle buffer, and yields from it at random. Samples are rotated about y by a
random angle (positions, velocities, boundary points, normals and gravity alike). Each sample
carries its scene's frame interval `dt` and `gravity`, which the step integrates with.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.errors import UserInputError
from pipeline.scenes.spec import viscosity_coefficient
from pipeline.store.zarr_store import Store, StoreError, step_constants


@dataclass
class Window:
    scene_id: str
    frame: int  # n: the window is frames n, n+1, n+2


def rotation_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=np.float32)


class WindowDataset(torch.utils.data.IterableDataset):
    def __init__(self, store_path, split: str, window: int = 3, rotate: bool = True, shuffle_buffer: int = 512,
                 seed: int = 0, shard: tuple[int, int] = (0, 1)):
        self.store_path, self.split, self.window = str(store_path), split, window
        self.rotate, self.shuffle_buffer, self.seed = rotate, shuffle_buffer, seed
        self.epoch = 0
        manifest = Store(self.store_path).manifest()["scenes"]
        self.scene_ids = Store(self.store_path).scenes(split)
        if not self.scene_ids:
            raise StoreError(f"{self.store_path} has no complete scenes in split {split!r}: build the store with "
                             f"`lfcc data` (dataset.num_{split} > 0) or point dataset.store at one that has them")
        windows = [Window(sid, n) for sid in self.scene_ids
                   for n in range(manifest[sid]["frames"] - window + 1)]
        self.windows = windows[shard[0]::shard[1]]  # (rank, world size) under torchrun
        if not self.windows:  # else a training loop waits forever for its first sample
            longest = max(manifest[sid]["frames"] for sid in self.scene_ids)
            raise UserInputError(f"{self.store_path}: no {split} windows: a window takes {window} frames "
                                 f"(n, n+1, n+2), its {len(self.scene_ids)} scenes have at most {longest}; "
                                 f"rebuild the store with a longer dataset.duration (at least {window - 1} frame "
                                 f"intervals, e.g. dataset.duration=1.0)")

    def __len__(self) -> int:
        return len(self.windows)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    @functools.cached_property
    def _store(self) -> Store:  # opened lazily, once per worker process
        return Store(self.store_path)

    @functools.lru_cache(maxsize=8)
    def _scene(self, scene_id: str) -> dict:
        g = self._store.open_checked(scene_id)
        dt, gravity = step_constants(g.attrs, scene_id)
        return {"group": g, "box": g["boundary_points"][...], "normals": g["boundary_normals"][...],
                "viscosity": viscosity_coefficient(g.attrs["spec"]), "dt": dt,
                "gravity": np.asarray(gravity, dtype=np.float32)}

    def sample(self, w: Window, rng: np.random.Generator | None = None) -> dict:
        s = self._scene(w.scene_id)
        frames = slice(w.frame, w.frame + self.window)
        pos = s["group"]["positions"][frames]
        vel = s["group"]["velocities"][frames]
        box, normals, gravity = s["box"], s["normals"], s["gravity"]
        if self.rotate and rng is not None:
            R = rotation_y(float(rng.uniform(0, 2 * math.pi)))
            pos, vel, box, normals, gravity = pos @ R.T, vel @ R.T, box @ R.T, normals @ R.T, gravity @ R.T
        item = {f"pos{k}": torch.from_numpy(np.ascontiguousarray(pos[k])) for k in range(self.window)}
        item |= {f"vel{k}": torch.from_numpy(np.ascontiguousarray(vel[k])) for k in range(self.window)}
        item |= {"box": torch.from_numpy(np.ascontiguousarray(box)),
                 "box_normals": torch.from_numpy(np.ascontiguousarray(normals)),
                 "viscosity": torch.tensor(s["viscosity"], dtype=torch.float32),
                 "dt": s["dt"], "gravity": torch.from_numpy(np.ascontiguousarray(gravity)),
                 "scene_id": w.scene_id, "frame": w.frame}
        return item

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info else (0, 1)
        rng = np.random.default_rng([self.seed, self.epoch, wid])
        mine = self.windows[wid::nworkers]
        buffer: list[Window] = []
        for w in mine:
            buffer.append(w)
            if len(buffer) >= self.shuffle_buffer:
                yield self.sample(buffer.pop(int(rng.integers(len(buffer)))), rng)
        while buffer:
            yield self.sample(buffer.pop(int(rng.integers(len(buffer)))), rng)

