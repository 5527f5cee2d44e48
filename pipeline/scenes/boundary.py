"""Static particles for the network: the container surface, Poisson-disk sampled.

About 1.9 * area / (pi r^2) points (reference-notes §5) with unit normals pointing into the
fluid. Candidates are drawn area-weighted, thinned to a minimum spacing by a
vectorised maximal independent set (Luby), then trimmed to the target count.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from pipeline.ops import radius_search

DENSITY_FACTOR = 1.9


def target_count(area: float, radius: float) -> int:
    return int(round(DENSITY_FACTOR * area / (math.pi * radius * radius)))


def _face_cross(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = verts[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def surface_count(verts: np.ndarray, faces: np.ndarray, radius: float) -> int:
    """How many points sample_surface keeps on this mesh, from its area alone (nothing is drawn)."""
    return target_count(float(0.5 * np.linalg.norm(_face_cross(verts, faces), axis=1).sum()), radius)


def sample_surface(verts: np.ndarray, faces: np.ndarray, radius: float, seed: int):
    rng = np.random.default_rng(seed)
    tri = verts[faces]
    cross = _face_cross(verts, faces)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    target = target_count(float(area.sum()), radius)
    face = rng.choice(len(faces), size=4 * target, p=area / area.sum())
    u, v = rng.random(len(face)), rng.random(len(face))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[face]
    cand = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    keep = _spaced_subset(cand, 0.85 * radius, rng)  # dense enough to exceed the target, then trimmed
    if len(keep) > target:
        keep = np.sort(rng.choice(keep, size=target, replace=False))
    normals = -cross[face[keep]] / (2 * area[face[keep], None])  # meshes are outward: flip into the fluid
    return cand[keep].astype(np.float32), normals.astype(np.float32)


def _spaced_subset(points: np.ndarray, min_dist: float, rng) -> np.ndarray:
    """Indices of a maximal subset with no two points closer than min_dist."""
    p = torch.from_numpy(points)
    nb = radius_search(p, p, min_dist, ignore_query_point=True)
    row, col = nb.rows, nb.index
    prio = torch.from_numpy(rng.permutation(len(points)).astype(np.int64))
    alive = torch.ones(len(points), dtype=torch.bool)
    chosen = torch.zeros(len(points), dtype=torch.bool)
    while bool(alive.any()):
        live_pair = alive[row] & alive[col]
        best = torch.full((len(points),), -1, dtype=torch.int64)
        best.scatter_reduce_(0, row[live_pair], prio[col[live_pair]], reduce="amax")
        pick = alive & (prio > best)
        chosen |= pick
        blocked = torch.zeros_like(alive)
        blocked[col[pick[row]]] = True
        alive &= ~(pick | blocked)
    return torch.nonzero(chosen).squeeze(1).numpy()
