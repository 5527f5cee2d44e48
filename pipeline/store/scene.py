"""A stored scene read whole for evaluation, estimation and sweeps: its trajectories, boundary, material,
container and the frame interval and gravity its step integrates with."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.scenes import containers
from pipeline.scenes.spec import viscosity_coefficient
from pipeline.store.zarr_store import Store, step_constants


@dataclass
class Scene:
    scene_id: str
    positions: np.ndarray  # [F, N, 3]
    velocities: np.ndarray  # [F, N, 3]
    box: torch.Tensor  # boundary points [B, 3]
    box_normals: torch.Tensor
    viscosity: float
    container: containers.Container | containers.WallBox
    particle_radius: float
    dt: float  # the store's frame interval and gravity: what the step integrates with
    gravity: tuple[float, ...]

    @property
    def num_frames(self) -> int:
        return len(self.positions)

    def state(self, frame: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.from_numpy(self.positions[frame]).to(device), torch.from_numpy(self.velocities[frame]).to(device))


def load_scene(store: Store, scene_id: str, device) -> Scene:
    g = store.open_checked(scene_id)
    spec, box = g.attrs["spec"], g["boundary_points"][...]
    return Scene(scene_id, g["positions"][...], g["velocities"][...], torch.from_numpy(box).to(device),
                 torch.from_numpy(g["boundary_normals"][...]).to(device), viscosity_coefficient(spec),
                 containers.for_scene(spec, box), float(spec["particle_radius"]), *step_constants(g.attrs, scene_id))
