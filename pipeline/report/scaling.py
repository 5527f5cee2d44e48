"""How cost grows with work: time per 50 Hz frame against fluid particle count (`report.sweep.scaling`).

One cube of fluid at rest above the floor of one container, at each particle count:
- DFSPH (the data set's settings), single-threaded and on all cores: time stepping per frame
  from short free runs (the first frame, which builds the boundary map, untimed);
- the learned model (the paper's network on our op, its inference step with the neighbour
  search) on the last DFSPH frame with the container's boundary particles.
Each series gets a power law t = a N^b fitted in log-log space, and every pair its crossover count.
"""
from __future__ import annotations

import math
import os
import statistics
from pathlib import Path

import numpy as np
import torch

from pipeline import tables
from pipeline.config import ModelConfig
from pipeline.evaluate.protocol import WARMUP, Stepper
from pipeline.groundtruth.jobs import run_worker
from pipeline.model.factory import build_model
from pipeline.report.accuracy_cost import save
from pipeline.scenes import boundary, containers, shapes
from pipeline.scenes.spec import Body, SceneSpec
from pipeline.scenes.world import GRAVITY
from pipeline.store.scene import Scene
from pipeline.timing import fit_power_law, machine, timings_ms

IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def crossover(f: dict, g: dict) -> float | None:
    """The particle count where two fitted power laws cost the same (None when they are parallel)."""
    if math.isclose(f["exponent"], g["exponent"], abs_tol=1e-9):
        return None
    return float((g["coefficient"] / f["coefficient"]) ** (1 / (f["exponent"] - g["exponent"])))


def cube_spec(template: SceneSpec, container: str, n: int, frames: int) -> SceneSpec:
    """The template's material in `container`: one cube of about n particles resting just above the floor."""
    spacing = 2 * template.particle_radius
    side = n ** (1 / 3) * spacing
    for _ in range(8):  # the lattice count of a cube of side s is not exactly (s / spacing)^3
        count = len(shapes.sample_body("cube", side, np.eye(3), spacing))
        side *= (n / count) ** (1 / 3)
    body = Body("cube", float(side), IDENTITY, [0.0, side / 2 + 2 * spacing, 0.0], [0.0, 0.0, 0.0])
    return SceneSpec(f"scaling-{n}", "test", template.seed, container, [body], template.particle_radius,
                     template.density, (frames - 1) / template.fps, template.fps, dict(template.effects))


class _Quiet:
    total = n = 0

    def refresh(self) -> None:
        pass


def dfsph_times(spec: SceneSpec, solver: dict, jobs: Path, repeats: int) -> tuple[list[float], Path]:
    """ms per frame of `repeats` runs, and the first run's folder."""
    times, first = [], None
    for r in range(repeats):
        job = jobs / f"threads{solver['threads']}-run{r}"
        job.mkdir(parents=True, exist_ok=True)
        result = run_worker(job, spec, solver, f"scaling-{r}", solver["timeout_s"], _Quiet())
        if result["status"] != "ok":
            raise RuntimeError(f"scaling run of {spec.scene_id} failed: {result['error']} (log: {result['log']})")
        times.append(1000 * result["stepping_s"] / (result["frames"] - 2))
        first = first or job
    return times, first


def learned_times(job: Path, spec: SceneSpec, repeats: int, threads: int) -> list[float]:
    """ms per inference step of the paper's network (untrained weights: the cost does not depend on them)."""
    container = containers.get(spec.container)
    points, normals = boundary.sample_surface(*container.mesh(), spec.particle_radius, spec.seed)
    pos, vel = np.load(job / "positions.npy")[-1:], np.load(job / "velocities.npy")[-1:]
    scene = Scene(spec.scene_id, pos, vel, torch.from_numpy(points), torch.from_numpy(normals), 0.0, container,
                  spec.particle_radius, 1.0 / spec.fps, GRAVITY)
    net = build_model(ModelConfig()).eval()
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        stepper = Stepper(net, scene, "cpu")
        p, v = scene.state(0, "cpu")
        with torch.no_grad():
            return timings_ms(lambda: stepper(p, v), repeats, WARMUP)
    finally:
        torch.set_num_threads(before)


def _series(rows: list[dict], key: str) -> dict:
    counts = [r["particles"] for r in rows]
    return {"particles": counts, "median_ms": [statistics.median(r[key]) for r in rows],
            "range_ms": [[min(r[key]), max(r[key])] for r in rows],
            **fit_power_law(counts, [statistics.median(r[key]) for r in rows])}


def measure(scfg, solver: dict, template: SceneSpec, out: Path) -> dict:
    """Times at each particle count, each series' fit and the pairwise crossovers (scaling.json)."""
    cores = os.cpu_count() or 1
    rows = []
    for n in scfg.particles:
        spec = cube_spec(template, scfg.container, int(n), scfg.frames)
        row = {"particles": len(spec.initial_state()[0])}
        for threads in sorted({1, cores}):
            times, job = dfsph_times(spec, {**solver, "threads": threads}, out / f"n{n}", scfg.repeats)
            row[f"dfsph_{threads}"] = times
        row["learned"] = learned_times(job, spec, max(3, scfg.repeats), scfg.learned_threads)
        rows.append(row)
    series = {f"DFSPH, {t} thread(s)": _series(rows, f"dfsph_{t}") for t in sorted({1, cores})}
    series[f"learned (our op, {scfg.learned_threads} threads)"] = _series(rows, "learned")
    names = list(series)
    crossings = [{"a": a, "b": b, "particles": crossover(series[a], series[b])}
                 for i, a in enumerate(names) for b in names[i + 1:]]
    return {**machine(), "container": scfg.container, "frames": scfg.frames, "repeats": scfg.repeats,
            "solver": solver, "series": series, "crossovers": crossings}


def markdown(measured: dict) -> str:
    series = measured["series"]
    counts = next(iter(series.values()))["particles"]
    header = ["fluid particles", *(f"{name} (ms per frame)" for name in series)]
    rows = [[n, *(f"{s['median_ms'][k]:.1f} [{s['range_ms'][k][0]:.1f}, {s['range_ms'][k][1]:.1f}]"
                  for s in series.values())] for k, n in enumerate(counts)]
    rows.append(["fitted exponent b (t = a N^b)", *(f"{s['exponent']:.2f}" for s in series.values())])
    lines = [tables.markdown(header, rows), ""]
    low, high = min(counts), max(counts)
    for c in measured["crossovers"]:
        n = c["particles"]
        where = ("nowhere (parallel fits)" if n is None else f"{n:.3g} fluid particles"
                 + ("" if low <= n <= high else f", extrapolated outside the measured {low}-{high}: "
                    f"by the fits the cheaper one stays cheaper over the whole range"))
        lines.append(f"- {c['a']} and {c['b']} cost the same at {where}")
    lines.append(f"\n(load average {measured['load_average']} on {measured['cpus']} cores)")
    return "\n".join(lines)


def plot(measured: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5), dpi=120)
    for name, s in measured["series"].items():
        n = np.asarray(s["particles"], float)
        med = np.asarray(s["median_ms"])
        lo, hi = np.asarray(s["range_ms"]).T
        line = ax.errorbar(n, med, yerr=[med - lo, hi - med], fmt="o", capsize=3, label=f"{name}: N^{s['exponent']:.2f}")
        grid = np.geomspace(n.min(), n.max(), 50)
        ax.plot(grid, s["coefficient"] * grid ** s["exponent"], color=line[0].get_color(), lw=1, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("fluid particles")
    ax.set_ylabel("wall time per 50 Hz frame (ms; median, range)")
    ax.set_title(f"cost against work: one cube of fluid in {measured['container']} "
                 f"(load {measured['load_average'][0]} on {measured['cpus']} cores)", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)

