"""Timing shared by eval, the benchmarks, the sweeps and the rollouts: medians of wall time, the machine
a timing was taken on, power-law fits of cost against size, and writing timing results."""
from __future__ import annotations

import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.allocator import freed_memory_kept
from pipeline.paths import atomic_write_text


def timings_in_turns_ms(fns: dict, repeats: int = 5, warmup: int = 1, sync=None) -> dict[str, list[float]]:
    """Wall times in ms of each of fns after `warmup` calls of each, timed in turns (one call of each per
    repeat, the order rotated): on a shared machine whose speed drifts, the functions compared see the same
    drift, so their ratios hold where timings taken one after the other would not. sync() (e.g. a CUDA
    synchronize) brackets each call."""
    sync = sync or (lambda: None)
    names = list(fns)
    for name in names:
        for _ in range(warmup):
            fns[name]()
    times: dict[str, list[float]] = {name: [] for name in names}
    for k in range(repeats):
        for name in names[k % len(names):] + names[:k % len(names)]:
            sync()
            t0 = time.perf_counter()
            fns[name]()
            sync()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return times


def timings_ms(fn, repeats: int = 5, warmup: int = 1, sync=None) -> list[float]:
    """Wall times of fn() in ms after `warmup` calls; sync() (e.g. a CUDA synchronize) brackets each call."""
    return timings_in_turns_ms({"fn": fn}, repeats, warmup, sync)["fn"]


def median_ms(fn, repeats: int = 5, warmup: int = 1, sync=None) -> float:
    """Median of timings_ms."""
    return statistics.median(timings_ms(fn, repeats, warmup, sync))


def interleaved_medians_ms(fns: dict, repeats: int = 5, warmup: int = 1) -> dict[str, float]:
    """Median of each function's timings_in_turns_ms."""
    return {name: statistics.median(v) for name, v in timings_in_turns_ms(fns, repeats, warmup).items()}


def fit_power_law(counts, times) -> dict:
    """t = a N^b by least squares on log t = log a + b log N: {exponent: b, coefficient: a}."""
    b, log_a = np.polyfit(np.log(np.asarray(counts, float)), np.log(np.asarray(times, float)), 1)
    return {"exponent": float(b), "coefficient": float(math.exp(log_a))}


def machine() -> dict:
    """Where a timing was taken; the load average says whether the (shared) machine was quiet."""
    return {"machine": platform.processor() or platform.machine(), "torch": torch.__version__,
            "threads": torch.get_num_threads(), "cpus": os.cpu_count(),
            "load_average": [round(x, 2) for x in os.getloadavg()], "freed_memory_kept": freed_memory_kept()}


def write_results(out: Path, name: str, result, table: str, run) -> Path:
    """<out>/<name>.json and <name>.md, both logged to the stage's MLflow run; prints the table."""
    atomic_write_text(out / f"{name}.json", json.dumps(result, indent=2))
    atomic_write_text(out / f"{name}.md", table + "\n")
    run.log_artifact(out / f"{name}.json")
    run.log_artifact(out / f"{name}.md")
    print(table)
    print(f"\nwritten: {out / (name + '.json')}, {out / (name + '.md')}")
    return out / f"{name}.json"
