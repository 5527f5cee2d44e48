"""Emitters: nozzles that add particles while a rollout runs (the reference's emitter scenes, Fig. 6).

A nozzle emits layers: the points of a 2 r lattice across its opening (a disc or a
square, perpendicular to its direction), all with velocity speed * direction. Layer j
leaves the nozzle at start + j / rate (rate: layers per second, by default speed / 2 r,
a continuous jet) while that time is before stop; a layer due between two frames is
added at the next frame, moved on by the time it has been travelling.
"""
from __future__ import annotations

import numpy as np

from pipeline.scenes.spec import Emitter


def _basis(direction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return d, u, np.cross(d, u)


def layer_offsets(emitter: Emitter, radius: float) -> np.ndarray:
    """The lattice points of the nozzle's opening, relative to its centre [m, 3]."""
    _, u, w = _basis(emitter.direction)
    rows, half_widths = emitter.opening_rows(radius)
    i = np.repeat(rows, (2 * half_widths + 1).clip(min=0))
    j = np.concatenate([np.zeros(0, np.int64), *[np.arange(-h, h + 1) for h in half_widths]])
    return 2 * radius * (i[:, None] * u + j[:, None] * w)


def layer_times(emitter: Emitter, radius: float, until: float) -> np.ndarray:
    """When each layer leaves the nozzle, up to time `until` (and before the emitter stops)."""
    return emitter.start + np.arange(emitter.layers_until(radius, until)) / emitter.layer_rate(radius)


class Nozzles:
    """The scene's emitters; `due(t)` returns the particles emitted since the last call."""

    def __init__(self, emitters: list[Emitter], radius: float, offset):
        self.emitters, self.radius = emitters, radius
        self.offset = np.asarray(offset, dtype=np.float64)
        self.layers = [layer_offsets(e, radius) for e in emitters]
        self.emitted = [0] * len(emitters)  # layers so far

    def due(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        pos, vel = [np.zeros((0, 3))], [np.zeros((0, 3))]
        for k, e in enumerate(self.emitters):
            times = layer_times(e, self.radius, t)[self.emitted[k]:]
            self.emitted[k] += len(times)
            d, _, _ = _basis(e.direction)
            for t0 in times:
                centre = np.asarray(e.position) + self.offset + d * e.speed * (t - t0)
                pos.append(centre + self.layers[k])
                vel.append(np.tile(d * e.speed, (len(self.layers[k]), 1)))
        return np.concatenate(pos).astype(np.float32), np.concatenate(vel).astype(np.float32)
