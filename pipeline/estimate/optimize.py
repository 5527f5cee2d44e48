"""Viscosity from observed motion: gradient descent on nu through the trained network.

The loss of one scene is the mean squared distance (mm^2) between the learned simulator and
the observed frames over `steps` learned steps started from the observed state at each
start frame, the network given the candidate nu as its fifth input feature. nu stays inside
its bounds through nu = low + (high - low) sigmoid(theta), and theta is what is optimised.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from pipeline.errors import UserInputError
from pipeline.store.scene import Scene
from pipeline.model import integrate

MM2 = 1.0e6  # m^2 -> mm^2: a loss of order one for the optimiser


@dataclass(frozen=True)
class Bounds:
    low: float
    high: float

    def nu(self, theta: torch.Tensor) -> torch.Tensor:
        return self.low + (self.high - self.low) * torch.sigmoid(theta)

    def theta(self, nu: float) -> float:
        s = (nu - self.low) / (self.high - self.low)
        return math.log(s / (1 - s))


def check_start_frames(scene_id: str, num_frames: int, starts: list[int], steps: int) -> None:
    """`steps` steps from each of `starts` fit in the scene; else UserInputError naming the key and the
    scene's length (a start dropped silently would leave table3.md claiming frames it never used)."""
    past = [f for f in starts if f + steps >= num_frames]
    if past:
        raise UserInputError(f"estimate.start_frames={list(starts)}: scene {scene_id} has {num_frames} frames, so "
                             f"{steps} steps (estimate.steps) do not fit from frame(s) {past}; choose start "
                             f"frames below {num_frames - steps}")


class ViscosityLoss:
    """loss(nu) of one scene: `steps` learned steps from each of the observed frames `starts`."""

    def __init__(self, net, scene: Scene, starts: list[int], steps: int, position_gradients: bool, device):
        check_start_frames(scene.scene_id, scene.num_frames, starts, steps)
        self.net, self.scene, self.steps = net, scene, steps
        self.starts, self.position_gradients = list(starts), position_gradients
        dtype = next(net.parameters()).dtype
        self.box, self.normals = scene.box.to(device, dtype), scene.box_normals.to(device, dtype)
        frames = sorted({f + j for f in starts for j in range(steps + 1)})
        self.frames = {f: (torch.from_numpy(scene.positions[f]).to(device, dtype),
                           torch.from_numpy(scene.velocities[f]).to(device, dtype)) for f in frames}

    def __call__(self, nu: torch.Tensor) -> torch.Tensor:
        def one(pos, vel):
            return integrate.step(self.net, pos, vel, self.box, self.normals, nu, self.scene.dt, self.scene.gravity,
                                  self.position_gradients)

        total = nu.new_zeros(())
        for f in self.starts:
            rolled = list(integrate.steps(one, *self.frames[f], self.steps))
            if len(rolled) < self.steps or not integrate.finite(rolled[-1][0]):  # diverged: the loss is non-finite
                return nu * math.nan
            for j, (pos, *_) in enumerate(rolled, 1):
                total = total + (pos - self.frames[f + j][0]).square().sum(-1).mean()
        return MM2 * total / (len(self.starts) * self.steps)


class _Diverged(Exception):
    pass


@dataclass
class Trace:
    """One optimisation from one initial value: nu and the loss at every evaluation, the last at the estimate."""

    initial: float
    nu: list[float] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    status: str = "converged"  # converged | max_iterations (stopped, not converged) | diverged
    reason: str = ""

    @property
    def estimate(self) -> float | None:
        return self.nu[-1] if self.status != "diverged" and self.nu else None

    def as_dict(self) -> dict:
        return {"initial": self.initial, "estimate": self.estimate, "status": self.status, "reason": self.reason,
                "evaluations": len(self.nu) - 1, "nu": self.nu, "loss": self.loss}


def optimise(loss_fn: ViscosityLoss, bounds: Bounds, initial: float, ecfg) -> Trace:
    """L-BFGS on theta from nu = initial; a non-finite loss, gradient or nu ends it as diverged."""
    dtype = next(loss_fn.net.parameters()).dtype
    theta = torch.tensor(bounds.theta(initial), dtype=dtype, requires_grad=True)
    trace = Trace(initial)

    def closure():
        opt.zero_grad()
        nu = bounds.nu(theta)
        loss = loss_fn(nu)
        loss.backward()
        trace.nu.append(float(nu.detach()))
        trace.loss.append(float(loss.detach()))
        bad = [what for what, v in (("loss", trace.loss[-1]), ("gradient", float(theta.grad))) if not math.isfinite(v)]
        if bad:
            raise _Diverged(f"non-finite {' and '.join(bad)} at nu = {trace.nu[-1]:.4g} "
                            f"(evaluation {len(trace.nu)})")
        return loss

    # one call: L-BFGS's own strong-Wolfe line search and stopping rules (a 1-D smooth problem:
    # Adam, tried, settled short of the minimum from the range's ends, where the sigmoid is flat)
    opt = torch.optim.LBFGS([theta], lr=ecfg.lr, max_iter=ecfg.iterations, tolerance_change=1e-12,
                            line_search_fn="strong_wolfe")
    try:
        opt.step(closure)
        if opt.state[theta]["n_iter"] >= ecfg.iterations:
            trace.status = "max_iterations"
    except _Diverged as err:
        trace.status, trace.reason = "diverged", str(err)
        return trace
    nu = bounds.nu(theta.detach())
    if not math.isfinite(float(nu)):
        trace.status, trace.reason = "diverged", "non-finite nu after the last step"
        return trace
    with torch.no_grad():
        trace.nu.append(float(nu))
        trace.loss.append(float(loss_fn(nu)))
    return trace


@torch.no_grad()
def loss_surface(loss_fn: ViscosityLoss, bounds: Bounds, points: int) -> list[tuple[float, float]]:
    """(nu, loss) on `points` values spread over the open interval of the bounds."""
    dtype = next(loss_fn.net.parameters()).dtype
    grid = np.linspace(bounds.low, bounds.high, points + 2)[1:-1]
    return [(float(nu), float(loss_fn(torch.tensor(nu, dtype=dtype)))) for nu in grid]


def initial_values(ecfg, scene_index: int) -> list[float]:
    """The starts' initial nu, drawn uniformly from init_range, seeded per scene: reruns repeat them."""
    rng = np.random.default_rng([int(ecfg.seed), scene_index])
    low, high = ecfg.init_range
    return [float(v) for v in rng.uniform(low, high, int(ecfg.starts))]
