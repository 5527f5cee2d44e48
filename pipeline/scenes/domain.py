"""Where a scene's fluid may be: its container (built-in or OBJ), moved by the scene's offset, less its obstacles.

`inside(p, margin)` and `bounds()` match a container's, so `containers.fraction_outside`
works on a domain too. The network's boundary particles are the container's surface
samples (normals into the fluid) plus each obstacle's (normals out of the obstacle).
"""
from __future__ import annotations

import numpy as np

from pipeline.scenes import boundary, containers, shapes

REMOVAL_DEPTH = 0.05  # particles this far (a fraction of the container's height) below its floor are gone


class Domain:
    def __init__(self, container, offset=(0.0, 0.0, 0.0), obstacles: list[tuple[np.ndarray, np.ndarray]] = ()):
        self.container = container
        self.offset = np.asarray(offset, dtype=np.float64)
        self.obstacles = list(obstacles)  # (vertices in world coordinates, faces)

    def inside(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """In the container and out of every obstacle, at least `margin` from both (negative: a tolerance)."""
        p = np.asarray(p, dtype=np.float64)
        ok = self.container.inside(p - self.offset, margin)
        for verts, faces in self.obstacles:
            ok &= ~shapes.inside_mesh(verts, faces, p, -margin)
        return ok

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        low, high = self.container.bounds()
        return low + self.offset, high + self.offset

    def removal_floor(self) -> float:
        """The reference's rule: below the container's lowest point by 5 % of its height."""
        low, high = self.bounds()
        return float(low[1] - REMOVAL_DEPTH * (high[1] - low[1]))

    def container_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        verts, faces = self.container.mesh()
        return verts + self.offset, faces

    def meshes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The container's mesh, then the obstacles' (for drawing)."""
        return [self.container_mesh(), *self.obstacles]

    def boundary_count(self, radius: float) -> int:
        """How many boundary particles boundary_particles returns, from the meshes' areas (validation bounds it)."""
        return sum(boundary.surface_count(verts, faces, radius) for verts, faces in self.meshes())

    def boundary_particles(self, radius: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        sets = [boundary.sample_surface(*self.container_mesh(), radius, seed)]
        for k, (verts, faces) in enumerate(self.obstacles):
            points, normals = boundary.sample_surface(verts, faces, radius, seed + 1 + k)
            sets.append((points, -normals))  # the fluid is outside an obstacle
        return np.concatenate([p for p, _ in sets]), np.concatenate([n for _, n in sets])


def obstacle_mesh(path: str, scale: float, rotation, position) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = shapes.read_obj(path)
    centred = (verts - verts.mean(0)) * scale
    return centred @ np.asarray(rotation, dtype=np.float64).T + np.asarray(position, dtype=np.float64), faces


def of(container: str, offset=(0.0, 0.0, 0.0), obstacles=()) -> Domain:
    """A domain from a container name or OBJ path and (path, scale, rotation, position) obstacles."""
    placed = [obstacle_mesh(path, scale, rot, np.asarray(pos) + np.asarray(offset)) for path, scale, rot, pos in
              obstacles]
    return Domain(containers.get(container), offset, placed)
