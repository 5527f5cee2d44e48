"""A quick look without another tool: PNG frames (one oblique view, particles coloured by speed,
the container's sharp edges drawn) and an animated GIF (matplotlib's Agg canvas, imageio)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.paths import atomic_file

SHARP_DEG = 25.0  # mesh edges between faces turning more than this are drawn


def sharp_edges(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Segments [k, 2, 3] of the edges where the surface bends (or ends): the outline of a container."""
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owner = np.tile(np.arange(len(faces)), 3)
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner = key[order], owner[order]
    same = (key[1:] == key[:-1]).all(1)
    pairs = np.nonzero(same)[0]
    bent = (n[owner[pairs]] * n[owner[pairs + 1]]).sum(1) < np.cos(np.radians(SHARP_DEG))
    single = np.ones(len(key), bool)
    single[pairs] = single[pairs + 1] = False
    drawn = np.concatenate([key[pairs[bent]], key[single]])
    return verts[drawn]


def view_bounds(spec) -> tuple[np.ndarray, np.ndarray]:
    """The container's box, from the removal floor (leaks show) up to a little above the fluid and nozzles."""
    scene_domain = spec.domain()
    low, high = (b.astype(np.float64) for b in scene_domain.bounds())
    pos, _ = spec.initial_state()
    tops = [*pos[:, 1], *(e.position[1] + spec.offset[1] for e in spec.emitters)]
    low[1] = scene_domain.removal_floor()
    high[1] = min(high[1], max(low[1] + 1.0, max(tops, default=high[1]) + 0.5))
    return low, high


class Renderer:
    def __init__(self, meshes: list[tuple[np.ndarray, np.ndarray]], bounds, speed_max: float, title: str):
        self.low, self.high = (np.asarray(b, dtype=np.float64) for b in bounds)
        self.edges = []
        for v, f in meshes:  # cut at the top of the view: mplot3d does not clip
            segments = sharp_edges(v, f)
            segments[..., 1] = np.minimum(segments[..., 1], self.high[1])
            self.edges.append(segments)
        self.speed_max, self.title = speed_max, title

    def png(self, path: Path, pos: np.ndarray, vel: np.ndarray, caption: str, highlight=None) -> Path:
        """One frame; `highlight` (a mask) draws those particles larger, in red (a failing case's culprits)."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        fig = Figure(figsize=(6, 6), dpi=90)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(projection="3d")
        for segments in self.edges:  # y is up: plot (x, z, y)
            ax.add_collection3d(Line3DCollection(segments[:, :, [0, 2, 1]], colors="0.4", linewidths=0.7))
        speed = np.linalg.norm(vel, axis=1)
        points = ax.scatter(pos[:, 0], pos[:, 2], pos[:, 1], c=speed, cmap="viridis", vmin=0, vmax=self.speed_max,
                            s=4, depthshade=False)
        if highlight is not None and highlight.any():
            ax.scatter(pos[highlight, 0], pos[highlight, 2], pos[highlight, 1], c="red", s=30, depthshade=False)
        ax.set_xlim(self.low[0], self.high[0])
        ax.set_ylim(self.low[2], self.high[2])
        ax.set_zlim(self.low[1], self.high[1])
        ax.set_box_aspect(tuple((self.high - self.low)[[0, 2, 1]]))
        ax.view_init(elev=22, azim=-58)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_zlabel("y (m)")
        fig.colorbar(points, ax=ax, shrink=0.6, label="speed (m/s)")
        ax.set_title(f"{self.title}\n{caption}", fontsize=9)
        with atomic_file(path) as tmp:
            fig.savefig(tmp)
        return path


def gif(frames: list[Path], path: Path, fps: float) -> Path:
    import imageio.v3 as iio

    images = [iio.imread(f) for f in frames]
    with atomic_file(path) as tmp:
        iio.imwrite(tmp, images, duration=1000.0 / fps, loop=0)
    return path
