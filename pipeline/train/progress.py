"""Time-to-accuracy: what a training run spent and how accurate it was at each validation.

The run folder's `curve.csv` holds one row per validation (iteration, samples seen, wall seconds and
core-hours since the run began, resumes joined, validation n+1 / n+2 in mm, the mean training loss
since the last row, the learning rate, the load average); the same values go to MLflow at the same
step. A resumed run first drops the rows a killed process wrote after its last checkpoint, so the
curve of a run in pieces is the curve of one uninterrupted run.
"""
from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path

import torch

from pipeline.paths import atomic_write_text

COLUMNS = ("iteration", "samples", "wall_s", "core_hours", "valid_n1_mm", "valid_n2_mm", "loss", "lr", "load1")


def cores_used(world: int) -> int:
    """The cores a run holds: its processes times each one's threads."""
    return world * torch.get_num_threads()


class Curve:
    """curve.csv of a run folder, rewritten atomically on every row."""

    def __init__(self, path: Path, resumed_at: int):
        self.path = path
        self.rows = [r for r in self._read() if int(r["iteration"]) <= resumed_at]

    def _read(self) -> list[dict]:
        if not self.path.exists():
            return []
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))

    def add(self, row: dict) -> None:
        self.rows.append({k: row[k] for k in COLUMNS})
        out = io.StringIO()
        writer = csv.DictWriter(out, COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, out.getvalue())


class Clock:
    """Wall seconds of a run across its pieces: `offset` from the checkpoint resumed, plus this process's."""

    def __init__(self, offset: float = 0.0):
        self.offset, self.t0 = offset, time.perf_counter()

    def seconds(self) -> float:
        return self.offset + time.perf_counter() - self.t0


def load1() -> float:
    return round(os.getloadavg()[0], 2)


def duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{max(minutes, 1)} min"


def expected_seconds(iteration_s: float, validation_s: float, start: int, total: int, validate_every: int) -> float:
    """Seconds the rest of a run should take: its iterations at the measured rate plus its validations."""
    validations = total // validate_every - start // validate_every + 1  # the final one too
    return (total - start) * iteration_s + validations * validation_s
