"""The 10 box-like containers, generated in code as closed meshes (outward normals).

Reference frame (reference-notes §5): x, z in [-1, 1] m (the cylinder: radius 1.2), y in
[0, 4] m with y up; curved and bumpy floors dip to y = -0.36. Each container is a
floor height field h(x, z) inside a footprint (square or disc), walls, and a lid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.paths import atomic_write_text
from pipeline.scenes import shapes

TOP = 4.0


def _flat(x, z):
    return np.zeros_like(x)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


FLOORS: dict[str, Callable] = {
    "box": _flat,
    "box_small": _flat,
    "slanted_x": lambda x, z: 0.2 * (x + 1),
    "slanted_diagonal": lambda x, z: 0.1 * (x + z + 2),
    "curved_valley": lambda x, z: 0.36 * (x * x - 1),
    "bowl": lambda x, z: 0.36 * ((x * x + z * z) / 2 - 1),
    "bumpy": lambda x, z: 0.08 * np.sin(3 * math.pi * x) * np.cos(3 * math.pi * z),
    "waves": lambda x, z: 0.09 * (np.sin(2 * math.pi * x) - 1),
    "ramp_step": lambda x, z: 0.3 * _smoothstep((x + 0.25) / 0.5),
    "cylinder": _flat,
}
HALF_WIDTH = {"box_small": 0.75}
CYLINDER_RADIUS = 1.2


@dataclass(frozen=True)
class Container:
    name: str

    @property
    def round(self) -> bool:
        return self.name == "cylinder"

    @property
    def half_width(self) -> float:
        return CYLINDER_RADIUS if self.round else HALF_WIDTH.get(self.name, 1.0)

    def floor(self, x, z):
        return FLOORS[self.name](np.asarray(x, dtype=np.float64), np.asarray(z, dtype=np.float64))

    def inside(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points [n, 3] lie inside the container, at least `margin` from every wall."""
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        w = self.half_width - margin
        lateral = (x * x + z * z < w * w) if self.round else (np.abs(x) < w) & (np.abs(z) < w)
        return lateral & (y > self.floor(x, z) + margin) & (y < TOP - margin)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.half_width
        g = np.linspace(-w, w, 201)
        low = float(self.floor(*np.meshgrid(g, g)).min())
        return np.array([-w, low, -w]), np.array([w, TOP, w])

    @property
    def flat(self) -> bool:
        return FLOORS[self.name] is _flat

    def mesh(self, resolution: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Closed triangle mesh (vertices [n, 3], faces [m, 3]) with outward normals.

        The solver's boundary map costs time in proportion to the triangles: flat boxes
        get two triangles a side, curved floors a 24 x 24 grid (measured: ~2 s a scene).
        """
        if self.round:
            return _round_mesh(self, resolution or 24)
        return _square_mesh(self, resolution or (1 if self.flat else 24))


CONTAINERS = {name: Container(name) for name in FLOORS}


class MeshContainer:
    """A closed OBJ mesh with outward normals used as a container (a scene's `container` given as a path)."""

    def __init__(self, path: str):
        self.name = str(path)
        self.verts, self.faces = shapes.read_obj(Path(path))

    def inside(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return shapes.inside_mesh(self.verts, self.faces, np.asarray(p, dtype=np.float64), margin)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.verts.min(0), self.verts.max(0)

    def mesh(self, resolution: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.verts, self.faces


def fraction_outside(container: Container, points: np.ndarray, tolerance: float) -> float:
    """Share of points [..., 3] not inside the container, allowing `tolerance` past its walls."""
    flat = np.asarray(points).reshape(-1, 3)
    return float((~container.inside(flat, margin=-tolerance)).mean()) if len(flat) else 0.0


IMPORTED = "imported"  # the container of a scene imported from another project (lfcc data import)


@dataclass(frozen=True)
class WallBox:
    """An imported scene's container: the axis-aligned box of its wall particles (no mesh is known)."""
    low: tuple[float, float, float]
    high: tuple[float, float, float]
    name: str = IMPORTED

    def inside(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return ((p > np.asarray(self.low) + margin) & (p < np.asarray(self.high) - margin)).all(1)


def for_scene(spec: dict, boundary_points: np.ndarray) -> Container | WallBox:
    """A stored scene's container; an imported one's is the box its wall particles span."""
    if spec["container"] == IMPORTED:
        return WallBox(tuple(boundary_points.min(0).tolist()), tuple(boundary_points.max(0).tolist()))
    return get(spec["container"])


def get(name: str) -> Container | MeshContainer:
    """A built-in container by name, or a closed OBJ mesh by path."""
    if name in CONTAINERS:
        return CONTAINERS[name]
    if name.endswith(".obj") and Path(name).is_file():
        return MeshContainer(name)
    raise ValueError(f"unknown container {name!r}; choose one of: {', '.join(CONTAINERS)}, or the path of a "
                     f"closed OBJ mesh")


def _square_mesh(c: Container, n: int):
    w = c.half_width
    g = np.linspace(-w, w, n + 1)
    X, Z = np.meshgrid(g, g, indexing="ij")
    floor = np.stack([X, c.floor(X, Z), Z], -1).reshape(-1, 3)
    lid = np.stack([X, np.full_like(X, TOP), Z], -1).reshape(-1, 3)
    verts = np.concatenate([floor, lid])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    lid_off = (n + 1) ** 2
    faces = []
    a, b, cc, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    # outward by construction: floor faces point down, lid up, walls away from the axis
    faces += [np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)]
    faces += [np.stack([a, cc, b], 1) + lid_off, np.stack([a, d, cc], 1) + lid_off]
    # walls: each boundary edge of the floor grid joined to the lid above it
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    for k in range(len(ring)):
        i, j = ring[k], ring[(k + 1) % len(ring)]
        faces.append(np.array([[i, j + lid_off, j], [i, i + lid_off, j + lid_off]]))
    return verts, np.concatenate(faces)


def _round_mesh(c: Container, n: int):
    r = c.half_width
    rings = max(4, n // 4)
    sectors = 4 * n
    theta = np.linspace(0, 2 * math.pi, sectors, endpoint=False)
    verts = [np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, TOP, 0.0]])]
    for k in range(1, rings + 1):
        rr = r * k / rings
        ring = np.stack([rr * np.cos(theta), np.zeros(sectors), rr * np.sin(theta)], 1)
        ring[:, 1] = c.floor(ring[:, 0], ring[:, 2])
        verts.append(ring)
    floor_count = 2 + rings * sectors
    outer = verts[-1]
    verts.append(outer * np.array([1.0, 0.0, 1.0]) + np.array([0.0, TOP, 0.0]))
    verts = np.concatenate(verts)
    faces = []
    s = np.arange(sectors)
    s1 = (s + 1) % sectors
    first = 2
    faces.append(np.stack([np.zeros(sectors, int), first + s, first + s1], 1))
    for k in range(rings - 1):
        a, b = first + k * sectors, first + (k + 1) * sectors
        faces += [np.stack([a + s, b + s, b + s1], 1), np.stack([a + s, b + s1, a + s1], 1)]
    rim, lid = first + (rings - 1) * sectors, floor_count
    faces += [np.stack([rim + s, lid + s, lid + s1], 1), np.stack([rim + s, lid + s1, rim + s1], 1)]
    faces.append(np.stack([np.ones(sectors, int), lid + s1, lid + s], 1))
    return verts, np.concatenate(faces)


def write_obj(path, verts: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    atomic_write_text(Path(path), "\n".join(lines) + "\n")

