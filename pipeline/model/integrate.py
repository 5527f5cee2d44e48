"""The step of eqs. 10-14: midpoint prediction, network correction, velocity update.

DT and GRAVITY are the paper's (50 Hz frames, g = 9.81 m/s^2 along -y); train and eval pass the
data set's own frame interval and gravity (pipeline.store.zarr_store.step_constants)."""
from __future__ import annotations

import torch

GRAVITY = (0.0, -9.81, 0.0)
DT = 1.0 / 50


def predict(pos: torch.Tensor, vel: torch.Tensor, dt: float = DT, gravity=GRAVITY):
    """x*, v* of eqs. 10-11."""
    g = torch.as_tensor(gravity, dtype=pos.dtype, device=pos.device)
    vel_star = vel + dt * g
    pos_star = pos + dt * (vel + vel_star) / 2
    return pos_star, vel_star


def correct(pos: torch.Tensor, pos_star: torch.Tensor, delta: torch.Tensor, dt: float = DT):
    """x^{n+1}, v^{n+1} of eqs. 13-14."""
    new_pos = pos_star + delta
    return new_pos, (new_pos - pos) / dt


def step(net, pos, vel, box, box_normals, viscosity=None, dt: float = DT, gravity=GRAVITY,
         position_gradients: bool = True):
    """One learned step; returns (x^{n+1}, v^{n+1}, fluid neighbour counts at x*)."""
    pos_star, vel_star = predict(pos, vel, dt, gravity)
    if not position_gradients:  # the reference's behaviour: no gradient through the convolution geometry
        pos_star_net = pos_star.detach()
    else:
        pos_star_net = pos_star
    geometry = net.geometry(pos_star_net, box)
    delta = net(pos_star_net, vel_star, box, box_normals, viscosity, geometry=geometry)
    new_pos, new_vel = correct(pos, pos_star, delta, dt)
    return new_pos, new_vel, geometry.fluid.neighbors.counts
