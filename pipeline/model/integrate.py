"""The step of eqs. 10-14: midpoint prediction, network correction, velocity update.

Every step takes its data set's frame interval `dt` and gravity (pipeline.store.zarr_store.step_constants;
a rollout's scene spec): there are no defaults to forget."""
from __future__ import annotations

import torch


def predict(pos: torch.Tensor, vel: torch.Tensor, dt: float, gravity):
    """x*, v* of eqs. 10-11."""
    g = torch.as_tensor(gravity, dtype=pos.dtype, device=pos.device)
    vel_star = vel + dt * g
    pos_star = pos + dt * (vel + vel_star) / 2
    return pos_star, vel_star


def correct(pos: torch.Tensor, pos_star: torch.Tensor, delta: torch.Tensor, dt: float):
    """x^{n+1}, v^{n+1} of eqs. 13-14."""
    new_pos = pos_star + delta
    return new_pos, (new_pos - pos) / dt


def step(net, pos, vel, box, box_normals, viscosity, dt: float, gravity, position_gradients: bool = True):
    """One learned step; returns (x^{n+1}, v^{n+1}, fluid neighbour counts at x*)."""
    pos_star, vel_star = predict(pos, vel, dt, gravity)
    if not position_gradients:  # the reference's behaviour: no gradient through the convolution geometry
        pos_star_net = pos_star.detach()
    else:
        pos_star_net = pos_star
    geometry = net.geometry(pos_star_net, box)
    timed = {"dt": dt} if net.config.time_step_input else {}  # a network that takes its step as an input
    delta = net(pos_star_net, vel_star, box, box_normals, viscosity, geometry=geometry, **timed)
    new_pos, new_vel = correct(pos, pos_star, delta, dt)
    return new_pos, new_vel, geometry.fluid.neighbors.counts


def finite(*tensors: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def steps(step_fn, pos, vel, count: int):
    """Roll step_fn(pos, vel) -> (pos, vel, ...) on `count` times, each step from the last one's prediction
    (step 2 of the paper's protocol and loss from step 1's): yields each step's result, and ends after a step
    whose positions or velocities are not finite (no neighbour search on non-finite positions)."""
    for _ in range(count):
        out = step_fn(pos, vel)
        yield out
        pos, vel = out[0], out[1]
        if not finite(pos, vel):
            return


def clip_steps(net, clip: dict, position_gradients: bool = True, count: int = 2) -> list[tuple]:
    """The learned steps of a training or validation clip, n -> n+1 -> ... -> n+count (the paper's two):
    [(x, v, counts), ...], fewer entries when a step went non-finite. The clip carries pos0, vel0, box,
    box_normals, dt, gravity and, for a network that takes it, viscosity."""
    viscosity = clip["viscosity"] if net.config.use_viscosity else None

    def one(pos, vel):
        return step(net, pos, vel, clip["box"], clip["box_normals"], viscosity, clip["dt"], clip["gravity"],
                    position_gradients)
    return list(steps(one, clip["pos0"], clip["vel0"], count))
