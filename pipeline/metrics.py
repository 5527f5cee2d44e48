"""Per-frame error measures between a predicted and a ground-truth particle set.

Particles correspond by index (the store sorts them by solver id), except for the
Chamfer distance, which compares the sets as point clouds. Positions in metres,
errors in millimetres.
"""
from __future__ import annotations

import math

import torch

from pipeline.ops import radius_search

MM = 1000.0


def mean_distance_mm(pred: torch.Tensor, gt: torch.Tensor) -> float:
    """Mean over particles of the Euclidean distance |pred_i - gt_i| (the paper's Table 1 error)."""
    return float((pred - gt).norm(dim=1).mean()) * MM


def _nearest(a: torch.Tensor, b: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
    """For each point of a, the distance to its nearest point of b (chunked: memory 8 * chunk * len(b) bytes).

    Exact differences in float64: the matrix-product form of cdist loses sub-millimetre distances.
    """
    b = b.double()
    return torch.cat([torch.cdist(a[k:k + chunk].double(), b, compute_mode="donot_use_mm_for_euclid_dist")
                      .min(dim=1).values for k in range(0, len(a), chunk)])


def chamfer_mm(pred: torch.Tensor, gt: torch.Tensor) -> float:
    """Symmetric Chamfer distance: the mean of both directions' mean nearest-neighbour distance."""
    return 0.5 * (float(_nearest(pred, gt).mean()) + float(_nearest(gt, pred).mean())) * MM


def cubic_kernel(r: torch.Tensor, h: float) -> torch.Tensor:
    """SPlisHSPlasH's cubic spline kernel W(r, h) (3D, support radius h)."""
    q = r / h
    k = 8.0 / (math.pi * h ** 3)
    return torch.where(q <= 0.5, k * (6 * q ** 3 - 6 * q ** 2 + 1), torch.where(q <= 1, 2 * k * (1 - q) ** 3, 0.0))


def relative_density(pos: torch.Tensor, particle_radius: float) -> torch.Tensor:
    """rho_i / rho_0 from the fluid particles alone (volume (2r)^3, support 4r, as the solver's defaults).

    Near walls this is below the solver's density (no boundary term); it is applied to
    prediction and ground truth alike, so their difference measures compression.
    """
    h = 4 * particle_radius
    nb = radius_search(pos, pos, h)
    w = cubic_kernel(nb.sqdist.clamp_min(0).sqrt(), h)
    rho = torch.zeros(len(pos), dtype=w.dtype, device=w.device).index_add_(0, nb.rows, w)
    return rho * (2 * particle_radius) ** 3


def compression(rel_density: torch.Tensor) -> float:
    """Mean over particles of max(rho / rho_0 - 1, 0)."""
    return float((rel_density - 1).clamp_min(0).mean())


def kinetic_energy(vel: torch.Tensor) -> float:
    """Mean kinetic energy per unit mass, 1/2 |v|^2 (J/kg)."""
    return float(0.5 * (vel.double() ** 2).sum(dim=1).mean())

