"""The learned simulator on any scene spec: the step of training and eval, plus emitters, removal and guards.

Every frame: one `integrate.step` of the fluid particles present (dt = 1 / fps; with sub-stepping, k steps of
dt / k when the fastest particle would otherwise move too far in one, `Substeps`), a check
that every position and velocity is finite (else NonFiniteState names the frame and the
particles), the optional clamps, the optional boundary guard (particles that crossed the
container's surface or entered an obstacle are put back inside), removal of the particles
that left the domain (the reference's rule: below the container by more than 5 % of its
height; or outside `domain_box`), then the particles the emitters add. Particles keep
their id (initial order, then order of emission) through removals.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Iterator

import numpy as np
import torch

from pipeline.errors import NonFiniteState, UserInputError
from pipeline.model.integrate import finite, step
from pipeline.rollout.emitters import Nozzles
from pipeline.scenes.spec import SceneSpec, viscosity_coefficient
from pipeline.scenes.world import GRAVITY

SHOWN_IDS = 10  # particle ids named in a message
GUARD_OFFSET = 0.5  # particle radii inside the surface a guarded particle is put (on it, it counts as outside)
GUARD_PASSES = 8  # projections per frame: one per wall crossed, more in the acute corners of slanted floors
GRAVITY_NORM = float(np.linalg.norm(GRAVITY))


@dataclass
class Guards:
    """Clamps, off (None) by default: with them on a rollout no longer shows the model's own behaviour."""

    max_speed: float | None = None  # m/s
    max_correction: float | None = None  # m per step, the network's Δx
    boundary_guard: bool = False  # put particles that crossed a wall back inside, their into-wall velocity removed


@dataclass
class Substeps:
    """A frame split into k learned steps of dt / k when the fastest particle would move more than `fraction`
    of the filter radius in one step of dt: k the fewest that keep it under (at most `most`). The network must
    take its time step as an input (model.time_step_input), trained at those intervals."""

    fraction: float
    most: int = 4

    def count(self, vel: torch.Tensor, dt: float, reach: float) -> int:
        """Sub-steps for a frame of dt from velocities vel: its fastest particle's speed after a frame of gravity
        bounds how far any particle goes in it."""
        speed = float(vel.norm(dim=1).max()) + GRAVITY_NORM * dt if len(vel) else 0.0
        return max(1, min(self.most, math.ceil(speed * dt / (self.fraction * reach))))


@dataclass
class Frame:
    index: int
    time: float
    pos: np.ndarray  # [n, 3] float32
    vel: np.ndarray
    ids: np.ndarray  # [n] int64
    emitted: int  # particles added at this frame
    removed: np.ndarray  # ids removed at this frame
    step_s: float  # wall time of the learned step that made this frame (0 for frame 0)
    guarded: int = 0  # particles the boundary guard put back inside at this frame
    substeps: int = 1  # learned steps that made this frame (Substeps)


def name_ids(ids) -> str:
    ids = [int(i) for i in ids]
    more = f" and {len(ids) - SHOWN_IDS} more" if len(ids) > SHOWN_IDS else ""
    return ", ".join(map(str, ids[:SHOWN_IDS])) + more


def _clamp_norm(x: torch.Tensor, limit: float) -> torch.Tensor:
    norm = x.norm(dim=1, keepdim=True)
    return x * torch.clamp(limit / norm.clamp_min(1e-30), max=1.0)


class _ClampedCorrection(torch.nn.Module):
    """The network with its correction Δx limited in length (the geometry is the network's own)."""

    def __init__(self, net, limit: float):
        super().__init__()
        self.net, self.limit = net, limit
        self.config = net.config

    def geometry(self, pos, box):
        return self.net.geometry(pos, box)

    def forward(self, *args, **kwargs):
        return _clamp_norm(self.net(*args, **kwargs), self.limit)


def particle_viscosity(spec: SceneSpec, per_body: list[float] | None) -> tuple[np.ndarray, float]:
    """Each initial particle's viscosity input and the emitted particles' one (Fig. 6: nu set at test time).

    None: the scene's own everywhere; one value: it everywhere; one per body: each body's own, emitted
    particles the scene's."""
    own = viscosity_coefficient(asdict(spec))
    counts = [len(p) for p in spec.body_particles()]
    if per_body is None:
        return np.full(sum(counts), own, np.float32), own
    if len(per_body) == 1:
        return np.full(sum(counts), per_body[0], np.float32), float(per_body[0])
    if len(per_body) != len(counts):
        raise UserInputError(f"rollout.viscosity lists {len(per_body)} values; scene {spec.scene_id} has "
                             f"{len(counts)} fluid bodies: give one value, or one per body")
    return np.repeat(np.asarray(per_body, np.float32), counts), own


class BoundaryGuard:
    """Particles outside the domain put back inside: onto the plane of the nearest surface sample they are
    behind (the network's boundary particles, normals into the fluid), GUARD_OFFSET radii in, the velocity
    component along that normal removed where it points into the wall."""

    CHUNK = 256  # particles per distance matrix (against ~20,000 surface samples)

    def __init__(self, domain, points: np.ndarray, normals: np.ndarray, radius: float):
        self.domain, self.offset = domain, GUARD_OFFSET * radius
        self.points, self.normals = torch.from_numpy(points).double(), torch.from_numpy(normals).double()
        self.plane = (self.points * self.normals).sum(1)  # n . s of each sample's tangent plane

    def _project(self, p: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        depth = p @ self.normals.T - self.plane  # [k, samples]: signed distance to each plane, < 0 behind it
        dist = torch.cdist(p, self.points).masked_fill(depth >= 0, float("inf"))  # only planes it is past
        nearest = dist.argmin(1)
        n = self.normals[nearest] * torch.isfinite(dist.min(1).values)[:, None]  # behind no plane: left as it is
        d = depth.gather(1, nearest[:, None])
        return p + (self.offset - d).clamp_min(0) * n, v - (v * n).sum(1, keepdim=True).clamp_max(0) * n

    def __call__(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, velocities, which particles were moved); the inputs are not changed."""
        out = ~self.domain.inside(pos)
        moved = out.copy()
        if not out.any():
            return pos, vel, moved
        pos, vel = pos.copy(), vel.copy()
        for _ in range(GUARD_PASSES):
            for which in np.array_split(np.flatnonzero(out), -(-int(out.sum()) // self.CHUNK)):
                p, v = self._project(torch.from_numpy(pos[which]).double(), torch.from_numpy(vel[which]).double())
                pos[which], vel[which] = p.numpy(), v.numpy()
            out[out] = ~self.domain.inside(pos[out])
            if not out.any():
                break
        return pos, vel, moved


class Rollout:
    def __init__(self, net, spec: SceneSpec, device, guards: Guards = Guards(), domain_box=None,
                 viscosity: list[float] | None = None, substeps: Substeps | None = None):
        self.spec, self.device, self.guards, self.substeps = spec, torch.device(device), guards, substeps
        if substeps is not None and not net.config.time_step_input:
            raise UserInputError("rollout.substep_fraction needs a model that takes its time step as an input "
                                 "(model.time_step_input=true, e.g. +experiment=paper_cpu_substeps); this one "
                                 "steps only at its training interval: leave rollout.substep_fraction unset")
        self.net = net if guards.max_correction is None else _ClampedCorrection(net, guards.max_correction)
        self.domain = spec.domain()
        points, normals = self.domain.boundary_particles(spec.particle_radius, spec.seed)
        self.box = torch.from_numpy(points).to(self.device)
        self.box_normals = torch.from_numpy(normals).to(self.device)
        if viscosity is not None and not net.config.use_viscosity:
            raise UserInputError("rollout.viscosity needs a model trained with viscosity as an input "
                                 "(model.use_viscosity=true, e.g. +experiment=viscosity_small); this one was not")
        self.initial_viscosity, self.emitted_viscosity = particle_viscosity(
            spec, None if viscosity is None else [float(v) for v in viscosity])
        self.dt = 1.0 / spec.fps
        self.floor = self.domain.removal_floor()
        self.domain_box = None if domain_box is None else np.asarray(domain_box, dtype=np.float64)
        self.nozzles = Nozzles(spec.emitters, spec.particle_radius, spec.offset)
        self.guard = BoundaryGuard(self.domain, points, normals, spec.particle_radius) if guards.boundary_guard \
            else None

    def _viscosity(self, nu: np.ndarray) -> torch.Tensor | None:
        """The network's viscosity input, one per particle; None for a model without it."""
        return torch.from_numpy(nu[:, None]).to(self.device) if self.net.config.use_viscosity else None

    def _leaving(self, pos: np.ndarray) -> np.ndarray:
        gone = pos[:, 1] < self.floor
        if self.domain_box is not None:
            gone |= (pos < self.domain_box[0]).any(1) | (pos > self.domain_box[1]).any(1)
        return gone

    def _check_finite(self, k: int, pos: torch.Tensor, vel: torch.Tensor, ids: np.ndarray) -> None:
        bad = ~(torch.isfinite(pos).all(1) & torch.isfinite(vel).all(1))
        if bool(bad.any()):
            which = ids[bad.cpu().numpy()]
            raise NonFiniteState(f"scene {self.spec.scene_id}: non-finite position or velocity at frame {k} "
                                 f"(t = {k * self.dt:.3f} s) for {len(which)} of {len(ids)} particles: ids "
                                 f"{name_ids(which)}", k, [int(i) for i in which])

    def _step(self, pos: torch.Tensor, vel: torch.Tensor, nu: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, int]:
        """One frame of k learned steps of dt / k: (positions, velocities, k); it stops after a non-finite step."""
        k = 1 if self.substeps is None else self.substeps.count(vel, self.dt, 0.5 * self.net.config.extent)
        for _ in range(k):
            pos, vel, _ = step(self.net, pos, vel, self.box, self.box_normals, self._viscosity(nu), dt=self.dt / k,
                               gravity=GRAVITY, position_gradients=True)
            if not finite(pos, vel):
                break
        return pos, vel, k

    @torch.no_grad()
    def frames(self, steps: int | None = None) -> Iterator[Frame]:
        """Frame 0 (the initial state and what the emitters add at t = 0), then one frame per step."""
        steps = self.spec.num_frames - 1 if steps is None else steps
        pos0, vel0 = self.spec.initial_state()
        new_pos, new_vel = self.nozzles.due(0.0)
        pos = torch.from_numpy(np.concatenate([pos0, new_pos]).astype(np.float32)).to(self.device)
        vel = torch.from_numpy(np.concatenate([vel0, new_vel]).astype(np.float32)).to(self.device)
        ids = np.arange(len(pos), dtype=np.int64)
        nu = np.concatenate([self.initial_viscosity, np.full(len(new_pos), self.emitted_viscosity, np.float32)])
        next_id = len(ids)
        yield Frame(0, 0.0, pos.cpu().numpy(), vel.cpu().numpy(), ids, len(new_pos), ids[:0], 0.0)
        for k in range(1, steps + 1):
            t0, substeps = time.perf_counter(), 0
            if len(pos):
                pos, vel, substeps = self._step(pos, vel, nu)
                if self.device.type == "cuda":
                    torch.cuda.synchronize()
            step_s = time.perf_counter() - t0
            self._check_finite(k, pos, vel, ids)
            if self.guards.max_speed is not None:
                vel = _clamp_norm(vel, self.guards.max_speed)
            p, v = pos.cpu().numpy(), vel.cpu().numpy()
            guarded = np.zeros(len(p), bool)
            if self.guard is not None and len(p):
                p, v, guarded = self.guard(p, v)
            gone = self._leaving(p)
            removed = ids[gone]
            new_pos, new_vel = self.nozzles.due(k * self.dt)
            p, v = np.concatenate([p[~gone], new_pos]), np.concatenate([v[~gone], new_vel])
            ids = np.concatenate([ids[~gone], np.arange(next_id, next_id + len(new_pos))])
            nu = np.concatenate([nu[~gone], np.full(len(new_pos), self.emitted_viscosity, np.float32)])
            next_id += len(new_pos)
            if gone.any() or len(new_pos) or guarded.any():
                pos, vel = torch.from_numpy(p).to(self.device), torch.from_numpy(v).to(self.device)
            yield Frame(k, k * self.dt, p, v, ids, len(new_pos), removed, step_s, int(guarded.sum()), substeps)
