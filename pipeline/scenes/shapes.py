"""Fluid body shapes, volume-sampled on a lattice of spacing 2 r (unit size before scaling).

cube (edge 1), sphere (radius 0.5), torus (radii 0.4 / 0.2), cone and cylinder
(radius 0.5, height 1), all centred at the origin; or a closed OBJ mesh (path).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pipeline.errors import SpecError

SHAPES = ("cube", "sphere", "torus", "cone", "cylinder")
# a lattice holds its volume over a cell, give or take a surface layer: over this many times the
# limit, a body is refused before its lattice is allocated (at scale 30 that lattice is gigabytes)
ESTIMATE_SLACK = 1.5
UNIT_VOLUME = {"cube": 1.0, "sphere": math.pi / 6, "torus": 2 * math.pi ** 2 * 0.4 * 0.2 ** 2,
               "cone": math.pi * 0.25 / 3, "cylinder": math.pi * 0.25}
# three unrelated ray directions: a point on a mesh's edge seen by one ray is not on an edge for the others
VOTE_RAYS = ((1.0, 1e-4, 2e-4), (0.2113, 0.9258, -0.3133), (-0.6143, 0.3301, 0.7165))


def _inside_unit(shape: str, p: np.ndarray) -> np.ndarray:
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    if shape == "cube":
        return np.abs(p).max(1) <= 0.5
    if shape == "sphere":
        return (p * p).sum(1) <= 0.25
    if shape == "torus":
        return (np.sqrt(x * x + z * z) - 0.4) ** 2 + y * y <= 0.04
    if shape == "cone":  # apex up
        return (np.abs(y) <= 0.5) & (np.sqrt(x * x + z * z) <= 0.5 * (0.5 - y))
    if shape == "cylinder":
        return (np.abs(y) <= 0.5) & (x * x + z * z <= 0.25)
    raise ValueError(f"unknown shape {shape!r}; choose one of: {', '.join(SHAPES)} or an OBJ file")


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles (polygons fanned) of a closed, consistently oriented OBJ mesh, else SpecError."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise SpecError(f"OBJ file {path}: cannot be read ({err.strerror if isinstance(err, OSError) else err})") \
            from None
    verts, faces = [], []
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        try:
            if parts and parts[0] == "v":
                verts.append([float(v) for v in parts[1:4]])
                if len(verts[-1]) != 3 or not all(map(math.isfinite, verts[-1])):
                    raise ValueError("a vertex needs 3 finite coordinates")
            elif parts and parts[0] == "f":
                idx = [int(v.split("/")[0]) for v in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                if len(idx) < 3 or not all(0 <= i < len(verts) for i in idx):
                    raise ValueError("a face needs 3 or more vertices defined before it")
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
        except ValueError as err:
            raise SpecError(f"OBJ file {path}, line {number}: {err}") from None
    if not verts or not faces:
        raise SpecError(f"OBJ file {path}: no vertices or faces: not a usable OBJ mesh")
    faces = np.asarray(faces, dtype=np.int64)
    _check_closed(path, faces)
    return np.asarray(verts), faces


def _check_closed(path: Path, faces: np.ndarray) -> None:
    """Every edge in exactly two faces, once in each direction: else "inside" is not defined."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected, per_edge = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    problems = []
    if (per_edge == 1).any():
        problems.append(f"not closed: {int((per_edge == 1).sum())} edges belong to one face only (a missing face?)")
    if (per_edge > 2).any():
        problems.append(f"{int((per_edge > 2).sum())} edges are shared by more than two faces")
    _, same_direction = np.unique(directed, axis=0, return_counts=True)
    if (same_direction > 1).any():
        problems.append(f"not consistently oriented: {int((same_direction > 1).sum())} edges run the same way in "
                        f"two faces (flip those faces)")
    if problems:
        raise SpecError(f"OBJ file {path}: {'; '.join(problems)}: a fluid body must be a closed, consistently "
                        f"oriented mesh")


def _inside_mesh(verts: np.ndarray, faces: np.ndarray, p: np.ndarray, d=(1.0, 1e-4, 2e-4)) -> np.ndarray:
    """Ray parity along d (by default +x, slightly tilted to avoid edge-on hits)."""
    d = np.asarray(d, dtype=np.float64)
    tri = verts[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    h = np.cross(d, e2)
    a = (e1 * h).sum(1)
    ok = np.abs(a) > 1e-12
    e1, e2, h, a, t0 = e1[ok], e2[ok], h[ok], a[ok], tri[ok, 0]
    hits = np.zeros(len(p), dtype=np.int64)
    for start in range(0, len(p), 2048):
        s = p[start:start + 2048, None, :] - t0[None]
        u = (s * h[None]).sum(-1) / a
        q = np.cross(s, e1[None])
        v = (q * d).sum(-1) / a
        t = (q * e2[None]).sum(-1) / a
        hits[start:start + 2048] = ((u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)).sum(1)
    return hits % 2 == 1


def distance_to_mesh(verts: np.ndarray, faces: np.ndarray, p: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Each point's distance to the mesh surface: to a face's plane where it projects inside the face,
    else to the nearest edge (the closest point of a triangle is on one or the other)."""
    tri = verts[faces]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    edges = [(a, b), (b, c), (c, a)]
    out = np.empty(len(p))
    for start in range(0, len(p), chunk):
        q = p[start:start + chunk, None, :]
        height = ((q - a) * n).sum(-1)
        foot = q - height[..., None] * n
        inside = np.ones(height.shape, dtype=bool)
        best = np.full(height.shape, np.inf)
        for e0, e1 in edges:
            d = e1 - e0
            inside &= (np.cross(d, foot - e0) * n).sum(-1) >= 0
            t = np.clip(((q - e0) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
            best = np.minimum(best, np.linalg.norm(q - (e0 + t[..., None] * d), axis=-1))
        out[start:start + chunk] = np.where(inside, np.abs(height), best).min(1)
    return out


def inside_mesh(verts: np.ndarray, faces: np.ndarray, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Inside a closed mesh (a majority of three rays' parities) at least `margin` from its surface (a
    negative margin: up to -margin outside)."""
    inside = sum(_inside_mesh(verts, faces, p, d) for d in VOTE_RAYS) >= 2
    if margin == 0:
        return inside
    near = np.zeros(len(p), dtype=bool)
    check = inside if margin > 0 else ~inside  # the distance is needed only where it can change the answer
    near[check] = distance_to_mesh(verts, faces, p[check]) < abs(margin)
    return inside & ~near if margin > 0 else inside | near


def unit_extent(shape: str) -> float:
    """Half-size of the unit shape's bounding box (OBJ meshes: their own)."""
    if shape in SHAPES:
        return 0.6 if shape == "torus" else 0.5
    verts, _ = read_obj(Path(shape))
    return float(np.abs(verts - verts.mean(0)).max())


def volume(shape: str, scale: float) -> float:
    """The scaled shape's volume (m^3); an OBJ mesh's from its triangles (it is closed and oriented)."""
    if shape in SHAPES:
        return UNIT_VOLUME[shape] * scale ** 3
    verts, faces = read_obj(Path(shape))
    tri = verts[faces]
    return abs(float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum())) / 6 * scale ** 3


def estimated_count(shape: str, scale: float, spacing: float) -> float:
    """About how many lattice points the body holds (its volume over a lattice cell), before sampling it."""
    return volume(shape, scale) / spacing ** 3


def sample_body(shape: str, scale: float, rotation: np.ndarray, spacing: float) -> np.ndarray:
    """Lattice points inside the scaled, rotated shape, relative to its centre."""
    reach = unit_extent(shape) * scale * 1.75
    g = np.arange(-reach, reach + 1e-9, spacing)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    local = grid @ rotation / scale  # rotation^T applied to row vectors: world -> body frame
    if shape in SHAPES:
        inside = _inside_unit(shape, local)
    else:
        verts, faces = read_obj(Path(shape))
        inside = _inside_mesh(verts - verts.mean(0), faces, local)
    return grid[inside]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
