"""Per-frame measures of a simulation, the same for the learned model and the ground truth.

A particle has left once it is outside the domain (container, less obstacles) by more
than one particle radius, or was removed; `leaving` is the share of all particles so
far (initial and emitted) that are out at a frame, `left_total` the share that ever
were. Energy is the mechanical energy per unit mass, 1/2 |v|^2 + g (y - the container's
lowest point): without a source it can only fall. Density is eval's SPH estimate from
the fluid particles (pipeline.metrics), every `density_every` frames.
"""
from __future__ import annotations

import numpy as np
import torch

from pipeline import metrics
from pipeline.scenes.world import GRAVITY
from pipeline.rollout.simulate import SHOWN_IDS as SHOWN, Frame

G = -GRAVITY[1]
MM = 1000.0


class Measures:
    def __init__(self, domain, particle_radius: float, density_every: int = 1):
        self.domain, self.radius, self.density_every = domain, particle_radius, density_every
        self.ground = float(domain.bounds()[0][1])
        self.ever_left: set[int] = set()
        self.seen = 0
        self.removed_so_far = 0
        self.start = np.zeros((0, 3))  # frame-0 positions, indexed by id (ids 0..n-1 are frame 0's)
        self.rows: list[dict] = []

    def add(self, f: Frame) -> dict:
        self.seen = max(self.seen, int(f.ids.max()) + 1 if len(f.ids) else self.seen)
        self.removed_so_far += len(f.removed)
        out = ~self.domain.inside(f.pos, margin=-self.radius) if len(f.pos) else np.zeros(0, bool)
        newly = [i for i in [*f.ids[out].tolist(), *f.removed.tolist()] if i not in self.ever_left]
        self.ever_left.update(newly)
        speed = np.linalg.norm(f.vel, axis=1) if len(f.vel) else np.zeros(1)
        row = {"frame": f.index, "time": f.time, "particles": len(f.ids), "emitted": f.emitted,
               "removed": len(f.removed), "removed_total": self.removed_so_far,
               "leaving": (int(out.sum()) + self.removed_so_far) / max(self.seen, 1),
               "left_total": len(self.ever_left) / max(self.seen, 1),
               "max_speed": float(speed.max()), "fastest": int(f.ids[speed.argmax()]) if len(f.ids) else -1,
               "ke": float(0.5 * (speed.astype(np.float64) ** 2).mean()) if len(f.ids) else 0.0,
               "energy": self._energy(f), "step_ms": 1000 * f.step_s, "guarded": f.guarded, "substeps": f.substeps,
               "newly_left": newly}
        if f.index == 0:
            self.start = f.pos.astype(np.float64)[np.argsort(f.ids)]
        row |= self._drift(f)
        if f.index % self.density_every == 0 and len(f.pos):
            rel = metrics.relative_density(torch.from_numpy(np.ascontiguousarray(f.pos)), self.radius).numpy()
            row |= {"compression_mean": metrics.compression(torch.from_numpy(rel)),
                    "compression_max": float(max(rel.max() - 1, 0.0)), "densest": int(f.ids[rel.argmax()])}
        self.rows.append(row)
        return row

    def _energy(self, f: Frame) -> float:
        if not len(f.ids):
            return 0.0
        v = f.vel.astype(np.float64)
        return float((0.5 * (v * v).sum(1) + G * (f.pos[:, 1].astype(np.float64) - self.ground)).mean())

    def _drift(self, f: Frame) -> dict:
        """Distance from the frame-0 position of the particles present then and now (mm)."""
        known = f.ids < len(self.start)
        if not known.any():
            return {"drift_mm": 0.0, "drift_max_mm": 0.0, "drifted": -1}
        d = np.linalg.norm(f.pos[known].astype(np.float64) - self.start[f.ids[known]], axis=1) * MM
        return {"drift_mm": float(d.mean()), "drift_max_mm": float(d.max()), "drifted": int(f.ids[known][d.argmax()])}


def csv_rows(rows: list[dict]) -> list[dict]:
    """The rows without the per-frame id lists (for frames.csv)."""
    return [{k: v for k, v in r.items() if k != "newly_left"} for r in rows]


def speed_bound(spec) -> float:
    """The fastest a particle can be with no energy source: its start (or nozzle) speed plus a fall from the
    container's top to its bottom (m/s)."""
    low, high = spec.domain().bounds()
    _, vel = spec.initial_state()
    start = max([float(np.linalg.norm(vel, axis=1).max()) if len(vel) else 0.0, *(e.speed for e in spec.emitters)])
    return start + float(np.sqrt(2 * G * (high[1] - low[1])))


def _peak(rows: list[dict], key: str) -> dict | None:
    rows = [r for r in rows if key in r]
    if not rows:
        return None
    best = max(rows, key=lambda r: r[key])
    return {"value": best[key], "frame": best["frame"]}


def summarize(rows: list[dict], nonfinite=None) -> dict:
    """A rollout's figures: peaks with their frame (and particle), totals, and the first non-finite frame."""
    e0 = rows[0]["energy"]
    growth = [{"frame": r["frame"], "energy_growth": (r["energy"] - e0) / max(abs(e0), 1e-9)} for r in rows]
    first_left = next((r for r in rows if r["newly_left"]), None)
    speed = _peak(rows, "max_speed")
    dense = _peak(rows, "compression_max")
    drift = _peak(rows, "drift_mm")
    steps = [r["step_ms"] for r, before in zip(rows[1:], rows) if before["particles"]]  # frames that stepped
    return {
        "frames": rows[-1]["frame"], "particles_start": rows[0]["particles"],
        "particles_max": max(r["particles"] for r in rows), "emitted": sum(r["emitted"] for r in rows),
        "removed": rows[-1]["removed_total"],
        "first_nonfinite": None if nonfinite is None else {"frame": nonfinite.frame,
                                                          "particles": nonfinite.particles[:SHOWN],
                                                          "count": len(nonfinite.particles)},
        "leaving_frame": _peak(rows, "leaving"), "left_total": rows[-1]["left_total"],
        "first_left": None if first_left is None else {"frame": first_left["frame"],
                                                       "particles": first_left["newly_left"][:SHOWN],
                                                       "count": len(first_left["newly_left"])},
        "max_speed": speed and {**speed, "particle": rows[speed["frame"]]["fastest"]},
        "ke": {"start": rows[0]["ke"], "end": rows[-1]["ke"], "max": max(r["ke"] for r in rows)},
        "energy_growth": _peak(growth, "energy_growth"),
        "compression_mean": _peak(rows, "compression_mean"),
        "compression_max": dense and {**dense, "particle": rows[dense["frame"]]["densest"]},
        "drift_mm": drift and {**drift, "particle": rows[drift["frame"]]["drifted"]},
        "guarded": {"total": sum(r["guarded"] for r in rows), "max": max(r["guarded"] for r in rows),
                    "frames": sum(r["guarded"] > 0 for r in rows)},
        "ms_per_frame": float(np.median(steps)) if steps else None,
        "substeps": {"total": sum(r["substeps"] for r in rows[1:]),
                     "max": max((r["substeps"] for r in rows[1:]), default=0),
                     "frames_split": sum(r["substeps"] > 1 for r in rows[1:])},
    }
