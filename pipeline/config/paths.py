"""paths: where every stage reads and writes (`paths.root` and its sub-folders)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PathsConfig:
    root: str = "${oc.env:LFCC_ROOT,./lfcc-out}"
    scenes: str = "${.root}/scenes"
    groundtruth: str = "${.root}/groundtruth"
    dataset: str = "${.root}/dataset"
    checkpoints: str = "${.root}/checkpoints"
    eval: str = "${.root}/eval"
    reports: str = "${.root}/reports"
    rollouts: str = "${.root}/rollouts"
    estimates: str = "${.root}/estimates"
    mlruns: str = "${.root}/mlruns"
    runs: str = "${.root}/runs"
