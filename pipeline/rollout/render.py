"""A quick look without another tool: PNG frames and an animated GIF, drawn in numpy and written by Pillow.

A picture is two orthographic views side by side, the side (x right, y up, seen from +z) and the top
(x right, z down, seen from +y). Particles are splatted as shaded discs of their radius through a depth
buffer and coloured by speed on a scale from the data (`speed_scale`); the container's sharp edges are
drawn behind the fluid, every obstacle's surface samples take part in the depth test as dim points (fluid
behind an obstacle is hidden by it) and its sharp edges are drawn on top. A frame of 525 particles,
drawn and written, costs 37 ms CPU against 276 ms for the matplotlib 3D scatter it replaced
(docs/performance.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.paths import atomic_file
from pipeline.rollout.simulate import Frame
from pipeline.scenes.boundary import sample_surface

SHARP_DEG = 25.0  # mesh edges between faces turning more than this are drawn
PANEL_PX = 360  # the longest side of the view box, in pixels
MARGIN, HEADER, BAR_W = 16, 40, 56  # pixels: around the panels, the caption above them, the colour bar's column
SPEED_QUANTILE = 99.0  # of the speeds drawn: the top of the colour scale (a few fast outliers do not wash it out)
MIN_SPEED_SCALE = 0.1  # m/s: a scene at rest still gets a scale
BACKGROUND, CONTAINER, OBSTACLE, OBSTACLE_EDGE, TEXT = (255, 255, 255), (120, 120, 120), (200, 185, 170), \
    (120, 70, 30), (20, 20, 20)
HIGHLIGHT = (220, 30, 30)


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


def speed_scale(velocities: list[np.ndarray]) -> float:
    """The colour scale's top (m/s): the SPEED_QUANTILE-th percentile of every speed drawn."""
    speeds = np.concatenate([np.linalg.norm(v, axis=1) for v in velocities]) if velocities else np.zeros(0)
    speeds = speeds[np.isfinite(speeds)]
    return max(float(np.percentile(speeds, SPEED_QUANTILE)) if len(speeds) else 0.0, MIN_SPEED_SCALE)


def colormap() -> np.ndarray:
    from matplotlib import colormaps

    return (colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)


@dataclass(frozen=True)
class _View:
    """An orthographic view: world axes along the image's columns and rows, and the one towards the eye."""

    name: str
    col: int
    row: int
    row_up: bool  # the row axis points up the image (rows grow downwards)
    toward: int


VIEWS = (_View("side (x, y)", 0, 1, True, 2), _View("top (x, z)", 0, 2, False, 1))


@dataclass
class _Panel:
    view: _View
    low: np.ndarray
    high: np.ndarray
    scale: float  # pixels per metre
    origin: tuple[int, int]  # (row, col) of its top-left pixel in the picture
    shape: tuple[int, int] = field(init=False)

    def __post_init__(self):
        extent = (self.high - self.low) * self.scale
        self.shape = (int(np.ceil(extent[self.view.row])) + 1, int(np.ceil(extent[self.view.col])) + 1)

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows, columns (float pixels, in the panel) and nearness to the eye (m) of points [n, 3]."""
        v = self.view
        col = (p[:, v.col] - self.low[v.col]) * self.scale
        row = ((self.high[v.row] - p[:, v.row]) if v.row_up else (p[:, v.row] - self.low[v.row])) * self.scale
        return row, col, p[:, v.toward]


def _disc(radius_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A disc's pixel offsets and its sphere's height there (0 at the rim, 1 at the centre)."""
    r = max(int(round(radius_px)), 0)
    dr, dc = (a.ravel() for a in np.mgrid[-r:r + 1, -r:r + 1])
    d2 = (dr ** 2 + dc ** 2) / max(radius_px, 0.5) ** 2
    inside = d2 <= 1.0
    return dr[inside], dc[inside], np.sqrt(1.0 - d2[inside])


def _segment_pixels(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels along segments from a to b ([k, 2] row, col floats), one per pixel of length."""
    n = np.ceil(np.abs(b - a).max(1)).astype(np.int64) + 1
    seg = np.repeat(np.arange(len(a)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.maximum(np.repeat(n - 1, n), 1)
    p = a[seg] + t[:, None] * (b[seg] - a[seg])
    return np.rint(p[:, 0]).astype(np.int64), np.rint(p[:, 1]).astype(np.int64)


def _edge_pixels(panel: _Panel, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pixels of segments [k, 2, 3] inside the panel."""
    if not len(segments):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    r0, c0, _ = panel.project(segments[:, 0])
    r1, c1, _ = panel.project(segments[:, 1])
    rows, cols = _segment_pixels(np.stack([r0, c0], 1), np.stack([r1, c1], 1))
    ok = (rows >= 0) & (rows < panel.shape[0]) & (cols >= 0) & (cols < panel.shape[1])
    return rows[ok], cols[ok]


def _draw_edges(view: np.ndarray, panel: _Panel, segments: np.ndarray, colour) -> None:
    rows, cols = _edge_pixels(panel, segments)
    view[rows, cols] = colour


def _splat(panel: _Panel, points: np.ndarray, colours: np.ndarray, radius) -> tuple[np.ndarray, ...]:
    """Points as discs of `radius` (m, one or one each), shaded as spheres: at each pixel they cover, the
    nearest to the eye. Returns rows, columns, nearness (m) and colour [k, 3] uint8 of those pixels."""
    radius = np.broadcast_to(np.asarray(radius, np.float64), (len(points),))
    keys, near, rgb = [], [], []
    for r_m in np.unique(radius):  # one stencil per size
        which = radius == r_m
        row, col, depth = panel.project(points[which])
        dr, dc, bulge = _disc(r_m * panel.scale)
        r = np.rint(row)[:, None].astype(np.int64) + dr
        c = np.rint(col)[:, None].astype(np.int64) + dc
        ok = (r >= 0) & (r < panel.shape[0]) & (c >= 0) & (c < panel.shape[1])
        keys.append((r * panel.shape[1] + c)[ok])
        near.append((depth[:, None] + r_m * bulge)[ok])
        shade = np.broadcast_to(0.55 + 0.45 * bulge, r.shape)[ok]
        rgb.append(colours[which][np.nonzero(ok)[0]] * shade[:, None])
    if not keys:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3), np.uint8)
    keys, near, rgb = np.concatenate(keys), np.concatenate(near), np.concatenate(rgb)
    order = np.lexsort((-near, keys))  # by pixel, the nearest first
    first = np.ones(len(order), bool)
    first[1:] = keys[order][1:] != keys[order][:-1]
    won = order[first]
    return keys[won] // panel.shape[1], keys[won] % panel.shape[1], near[won], rgb[won].astype(np.uint8)


class Renderer:
    """Pictures of one scene: its container and obstacles (meshes[0] and meshes[1:], `Domain.meshes`). What
    does not move (the edges, the obstacles' samples and their depths) is drawn once, here; a frame adds its
    particles through the obstacles' depths."""

    def __init__(self, meshes: list[tuple[np.ndarray, np.ndarray]], bounds, radius: float, title: str):
        self.low, self.high = (np.asarray(b, dtype=np.float64) for b in bounds)
        self.radius, self.title = radius, title
        scale = PANEL_PX / float((self.high - self.low).max())
        self.panels, col = [], MARGIN
        for view in VIEWS:
            self.panels.append(_Panel(view, self.low, self.high, scale, (HEADER, col)))
            col += self.panels[-1].shape[1] + MARGIN
        self.size = (HEADER + max(p.shape[0] for p in self.panels) + MARGIN, col + BAR_W)
        self.lut = colormap()
        # samples as dense as the network's boundary particles, drawn as large: a closed surface
        points = [sample_surface(v, f, radius, seed=0)[0] for v, f in meshes[1:]]
        obstacles = np.concatenate(points) if points else np.zeros((0, 3))
        grey = np.broadcast_to(np.array(OBSTACLE, np.uint8), obstacles.shape)
        self.background, self.depth, self.on_top = [], [], []
        for panel in self.panels:
            base = np.empty((*panel.shape, 3), np.uint8)
            base[:] = BACKGROUND
            _draw_edges(base, panel, sharp_edges(*meshes[0]), CONTAINER)
            depth = np.full(panel.shape, -np.inf)
            rows, cols, near, rgb = _splat(panel, obstacles, grey, radius)
            base[rows, cols], depth[rows, cols] = rgb, near
            self.background.append(base)
            self.depth.append(depth)
            self.on_top.append([_edge_pixels(panel, sharp_edges(v, f)) for v, f in meshes[1:]])

    def image(self, pos: np.ndarray, vel: np.ndarray, caption: str, speed_max: float,
              highlight: np.ndarray | None = None) -> np.ndarray:
        """One picture [H, W, 3] uint8; `highlight` (a mask) draws those particles larger, in red."""
        img = np.empty((*self.size, 3), np.uint8)
        img[:] = BACKGROUND
        speed = np.linalg.norm(vel, axis=1)
        colour = self.lut[np.clip(speed / speed_max * 255, 0, 255).astype(np.int64)]
        radius = np.full(len(pos), self.radius)
        if highlight is not None and highlight.any():
            colour[highlight], radius[highlight] = HIGHLIGHT, 2 * self.radius
        for panel, base, depth, on_top in zip(self.panels, self.background, self.depth, self.on_top):
            (top, left), (h, w) = panel.origin, panel.shape
            view = img[top:top + h, left:left + w]
            view[:] = base
            rows, cols, near, rgb = _splat(panel, pos, colour, radius)
            seen = near > depth[rows, cols]
            view[rows[seen], cols[seen]] = rgb[seen]
            for rows, cols in on_top:
                view[rows, cols] = OBSTACLE_EDGE
        return self._annotate(img, caption, speed_max)

    def png(self, path: Path, pos: np.ndarray, vel: np.ndarray, caption: str, speed_max: float,
            highlight: np.ndarray | None = None) -> Path:
        write_png(path, self.image(pos, vel, caption, speed_max, highlight))
        return path

    def _annotate(self, img: np.ndarray, caption: str, speed_max: float) -> np.ndarray:
        from PIL import Image, ImageDraw

        top, bottom = HEADER, HEADER + self.panels[0].shape[0]
        left = self.size[1] - BAR_W + 8
        ramp = self.lut[np.linspace(255, 0, bottom - top).astype(np.int64)]
        img[top:bottom, left:left + 12] = ramp[:, None]
        picture = Image.fromarray(img)
        draw = ImageDraw.Draw(picture)
        draw.text((MARGIN, 4), f"{self.title}\n{caption}", fill=TEXT)
        for panel in self.panels:
            draw.rectangle([panel.origin[1] - 1, panel.origin[0] - 1, panel.origin[1] + panel.shape[1],
                            panel.origin[0] + panel.shape[0]], outline=(200, 200, 200))
            draw.text((panel.origin[1] + 4, panel.origin[0] + 2), panel.view.name, fill=TEXT)
        draw.text((left - 4, top - 12), "m/s", fill=TEXT)
        draw.text((left + 14, top), f"{speed_max:.2g}", fill=TEXT)
        draw.text((left + 14, bottom - 10), "0", fill=TEXT)
        return np.asarray(picture)


def write_png(path: Path, img: np.ndarray) -> None:
    from PIL import Image

    with atomic_file(path) as tmp:
        Image.fromarray(img).save(tmp, format="PNG", compress_level=1)  # fastest level: a quick look, not an archive


class Film:
    """The frames asked for, kept until the rollout ends and then drawn: the colour scale comes from all of
    them. Writes png/frame_<k>.png and rollout.gif (at half size: a GIF is the overview, the PNGs the detail)."""

    def __init__(self, renderer: Renderer, out: Path, fps: float):
        self.renderer, self.out, self.fps = renderer, out, fps
        self.frames: list[Frame] = []

    def add(self, f: Frame) -> None:
        self.frames.append(f)

    def close(self) -> list[Path]:
        if not self.frames:
            return []
        from PIL import Image

        speed_max = speed_scale([f.vel for f in self.frames])
        small = []
        for f in self.frames:
            img = self.renderer.image(f.pos, f.vel, f"frame {f.index}, t = {f.time:.2f} s, {len(f.ids)} particles",
                                      speed_max)
            write_png(self.out / "png" / f"frame_{f.index:05d}.png", img)
            small.append(Image.fromarray(img).reduce(2).quantize(method=Image.Quantize.FASTOCTREE))
        path = self.out / "rollout.gif"
        with atomic_file(path) as tmp:
            small[0].save(tmp, format="GIF", save_all=True, append_images=small[1:], duration=1000.0 / self.fps,
                          loop=0)
        return [path]
