"""The evaluation protocol on one test scene (reference-notes §6), with no off-by-one.

- two-step errors: from ground truth at frame f, predict f+1 and, from that
  prediction, f+2; compare each with ground truth at the same frame;
- rollout: from frame 0, prediction k is compared with ground truth frame k;
- timing: one learned step (neighbour search included) and the neighbour search alone.
"""
from __future__ import annotations

import math
import statistics
import time
import torch
from tqdm import tqdm

from pipeline.timing import median_ms, timings_ms
from pipeline import metrics
from pipeline.model.integrate import correct, finite, predict, step, steps
from pipeline.scenes import containers
from pipeline.store.scene import Scene

WARMUP = 2  # timed calls are preceded by this many untimed ones


def stride_frames(num_frames: int, stride: int) -> list[int]:
    """Table 1: every stride-th frame that has two ground-truth frames after it."""
    return list(range(0, num_frames - 2, stride))


def end_frames(num_frames: int, count: int) -> list[int]:
    """Table 2's sequence end: the last `count` frames that have two ground-truth frames after them."""
    return list(range(max(0, num_frames - 2 - count), num_frames - 2))


class Stepper:
    """The model's step with the scene's boundary and viscosity fixed; `sync` for honest GPU timing."""

    def __init__(self, model, scene: Scene, device):
        self.model, self.scene, self.device = model, scene, device
        uses_viscosity = model is not None and model.config.use_viscosity
        self.viscosity = torch.tensor(scene.viscosity, device=device) if uses_viscosity else None

    def __call__(self, pos, vel):
        p, v, _ = step(self.model, pos, vel, self.scene.box, self.scene.box_normals, self.viscosity,
                       dt=self.scene.dt, gravity=self.scene.gravity)
        return p, v

    def search(self, pos, vel):
        """The step's neighbour search alone: fluid-fluid and boundary-fluid at x*."""
        pos_star, _ = predict(pos, vel, self.scene.dt, self.scene.gravity)
        return self.model.neighbor_search(pos_star, self.scene.box)

    def sync(self) -> None:
        if torch.device(self.device).type == "cuda":
            torch.cuda.synchronize()


class GravityOnly(Stepper):
    """The baseline with no network: the step's integrator alone (Δx = 0), what a model must beat."""

    def __init__(self, scene: Scene, device):
        super().__init__(None, scene, device)

    def search(self, pos, vel):
        raise TypeError("the gravity-only baseline has no network and so no neighbour search to time")

    def __call__(self, pos, vel):
        pos_star, _ = predict(pos, vel, self.scene.dt, self.scene.gravity)
        return correct(pos, pos_star, torch.zeros_like(pos_star), self.scene.dt)


@torch.no_grad()
def two_step_errors(stepper: Stepper, frames: list[int], horizons: list[int] = ()) -> list[dict]:
    """From ground truth at each frame f: the errors of predictions f+1 and f+2 (n1_mm, n2_mm) and, rolling
    on, of f+h for each further horizon h (h{h}_mm; None where f+h is past the sequence's end)."""
    scene, rows = stepper.scene, []
    further = sorted(h for h in set(horizons) if h > 2)
    for f in frames:
        pos, vel = scene.state(f, stepper.device)
        row = {"scene": scene.scene_id, "frame": f}
        last = min(max([2, *further]), scene.num_frames - 1 - f)
        for k, (pos, vel) in enumerate(steps(stepper, pos, vel, last), 1):
            if not finite(pos, vel):  # a diverged step: nan from here on, not stepped from
                break
            if k in (1, 2) or k in further:
                row["n1_mm" if k == 1 else "n2_mm" if k == 2 else f"h{k}_mm"] = metrics.mean_distance_mm(
                    pos, scene.state(f + k, stepper.device)[0])
        rows.append({**row, "n1_mm": row.get("n1_mm", math.nan), "n2_mm": row.get("n2_mm", math.nan),
                     **{f"h{h}_mm": row.get(f"h{h}_mm", math.nan) if f + h < scene.num_frames else None
                        for h in further}})
    return rows


def _cloud_metrics(pred: torch.Tensor, gt: torch.Tensor, particle_radius: float) -> dict:
    rho_pred = metrics.relative_density(pred, particle_radius)
    rho_gt = metrics.relative_density(gt, particle_radius)
    return {"chamfer_mm": metrics.chamfer_mm(pred, gt), "compression_pred": metrics.compression(rho_pred),
            "compression_gt": metrics.compression(rho_gt), "density_error": float((rho_pred - rho_gt).abs().mean())}


@torch.no_grad()
def rollout(stepper: Stepper, cloud_every: int, horizons: list[int]) -> tuple[list[dict], int | None, list[float]]:
    """Roll out from frame 0 to the last frame: (rows per frame, first non-finite frame, step times in ms).

    Chamfer and density, which need a neighbour search of their own, are computed every
    `cloud_every` frames and at the horizons. A non-finite prediction ends the rollout.
    """
    scene, rows, step_ms = stepper.scene, [], []
    pos, vel = scene.state(0, stepper.device)
    for k in tqdm(range(1, scene.num_frames), desc=f"rollout {scene.scene_id}", unit="frame", leave=False):
        stepper.sync()
        t0 = time.perf_counter()
        pos, vel = stepper(pos, vel)
        stepper.sync()
        step_ms.append(1e3 * (time.perf_counter() - t0))
        if not finite(pos, vel):
            return rows, k, step_ms
        gt_pos, gt_vel = scene.state(k, stepper.device)
        ke_pred, ke_gt = metrics.kinetic_energy(vel), metrics.kinetic_energy(gt_vel)
        row = {"scene": scene.scene_id, "frame": k, "error_mm": metrics.mean_distance_mm(pos, gt_pos),
               "ke_pred": ke_pred, "ke_gt": ke_gt, "ke_error": abs(ke_pred - ke_gt),
               "outside": containers.fraction_outside(scene.container, pos.cpu().numpy(), scene.particle_radius)}
        if k % cloud_every == 0 or k in horizons:
            row |= _cloud_metrics(pos, gt_pos, scene.particle_radius)
        rows.append(row)
    return rows, None, step_ms


@torch.no_grad()
def timing(stepper: Stepper, frame: int, repeats: int) -> dict:
    """Median wall time of one frame's inference (search included) and of its neighbour search alone."""
    pos, vel = stepper.scene.state(frame, stepper.device)
    step_ms = timings_ms(lambda: stepper(pos, vel), repeats, WARMUP, stepper.sync)
    return {"inference_ms": statistics.median(step_ms), "inference_range_ms": [min(step_ms), max(step_ms)],
            "nns_ms": median_ms(lambda: stepper.search(pos, vel), repeats, WARMUP, stepper.sync),
            "particles": int(len(pos)), "frame": frame}
