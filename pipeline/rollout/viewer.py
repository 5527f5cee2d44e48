"""viewer.html: a rollout to open in a browser, in one file that fetches nothing.

three.js (vendored in web/, its version, source and sha256 in web/three.lock.json, checked here before
it is inlined) draws the particles coloured by speed, the container's edges, and every obstacle's edges
and surface samples; a slider scrubs the frames, a button plays them, a mouse drag turns the view. Several
sides (the learned rollout and the DFSPH ground truth of the stability suite) play side by side with one
camera. Frames are embedded as base64: positions as uint16 across the view box (0.03 mm on a 2 m box),
speeds as uint8 of the colour scale; past MAX_EMBED_BYTES only every k-th frame is kept, and the viewer
says so.
"""
from __future__ import annotations

import base64
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.paths import atomic_write_text
from pipeline.rollout.render import colormap, sharp_edges, speed_scale
from pipeline.rollout.simulate import Frame
from pipeline.scenes.boundary import sample_surface

WEB = Path(__file__).parent / "web"
LOCK = WEB / "three.lock.json"
MAX_EMBED_BYTES = 48 * 2 ** 20  # frame data before base64 (7 bytes per particle and frame)


def three_source() -> bytes:
    """The vendored three.js module, refused if it is not the file its lock names."""
    lock = json.loads(LOCK.read_text())
    data = (WEB / lock["file"]).read_bytes()
    if hashlib.sha256(data).hexdigest() != lock["sha256"]:
        raise RuntimeError(f"{WEB / lock['file']} does not match the sha256 in {LOCK}: reinstall lfcc")
    return data


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


@dataclass
class Side:
    name: str
    frames: list[Frame] = field(default_factory=list)


def page(title: str, meshes, bounds, radius: float, fps: float, sides: list[Side]) -> str:
    """The viewer's HTML: meshes[0] the container, meshes[1:] the obstacles (`Domain.meshes`)."""
    low, high = (np.asarray(b, np.float64) for b in bounds)
    times = {f.index: f.time for s in sides for f in s.frames}
    indices = sorted(times)
    size = 7 * sum(len(f.ids) for s in sides for f in s.frames)
    every = max(1, math.ceil(size / MAX_EMBED_BYTES))
    kept = indices[::every]
    speed_max = speed_scale([f.vel for s in sides for f in s.frames])
    obstacle_edges = [sharp_edges(v, f) for v, f in meshes[1:]]
    points = [sample_surface(v, f, radius, seed=0)[0] for v, f in meshes[1:]]
    data = {"title": title, "low": low.tolist(), "high": high.tolist(), "radius": radius, "every": every,
            "fps": fps / every, "frames": kept, "speed_max": speed_max, "lut": _b64(colormap()),
            "times": [times[k] for k in kept],
            "container_edges": _b64(sharp_edges(*meshes[0]).astype(np.float32)),
            "obstacle_edges": _b64(np.concatenate(obstacle_edges or [np.zeros((0, 2, 3))]).astype(np.float32)),
            "obstacle_points": _b64(np.concatenate(points or [np.zeros((0, 3))]).astype(np.float32)),
            "sides": [_side(s, kept, low, high, speed_max) for s in sides]}
    html = (WEB / "viewer.html").read_text()
    # "</" cannot end the JSON's script element early once escaped; base64 has no "<"
    return (html.replace("__TITLE__", title.replace("&", "&amp;").replace("<", "&lt;"))
            .replace("__DATA__", json.dumps(data).replace("</", "<\\/"))
            .replace("__THREE__", base64.b64encode(three_source()).decode("ascii")))


def _side(side: Side, kept: list[int], low: np.ndarray, high: np.ndarray, speed_max: float) -> dict:
    by_index = {f.index: f for f in side.frames}
    shown = [by_index[k] for k in kept if k in by_index]
    counts = [len(by_index[k].ids) if k in by_index else 0 for k in kept]
    pos = np.concatenate([f.pos for f in shown] or [np.zeros((0, 3))]).astype(np.float64)
    vel = np.concatenate([f.vel for f in shown] or [np.zeros((0, 3))])
    q = np.clip(np.rint((pos - low) / (high - low) * 65535), 0, 65535)
    speed = np.clip(np.rint(np.linalg.norm(vel, axis=1) / speed_max * 255), 0, 255)
    return {"name": side.name, "counts": counts, "positions": _b64(np.nan_to_num(q).astype("<u2")),
            "speeds": _b64(np.nan_to_num(speed).astype(np.uint8))}


def write(path: Path, title: str, meshes, bounds, radius: float, fps: float, sides: list[Side]) -> Path:
    atomic_write_text(path, page(title, meshes, bounds, radius, fps, sides))
    return path


def side_of(name: str, frame_of, last: int, fps: float) -> Side:
    """A side from a frame lookup (frame index -> ids, positions, velocities), frames 0 to `last`."""
    empty = np.zeros(0, np.int64)
    return Side(name, [Frame(k, k / fps, *frame_of(k)[1:], frame_of(k)[0], 0, empty, 0.0) for k in range(last + 1)])


class Viewer:
    """The frames of one side, kept as they come (a Writer's part: add, then close writes viewer.html)."""

    def __init__(self, path: Path, title: str, meshes, bounds, radius: float, fps: float, name: str):
        self.path, self.title, self.meshes, self.bounds = path, title, meshes, bounds
        self.radius, self.fps, self.side = radius, fps, Side(name)

    def add(self, f: Frame) -> None:
        self.side.frames.append(f)

    def close(self) -> list[Path]:
        return [write(self.path, self.title, self.meshes, self.bounds, self.radius, self.fps, [self.side])]
