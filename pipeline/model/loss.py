"""The loss of eqs. 16-17 (NOTES §4)."""
from __future__ import annotations

import torch


def position_loss(pred: torch.Tensor, target: torch.Tensor, neighbor_counts: torch.Tensor, gamma: float = 0.5,
                  neighbor_scale: float = 40.0, naive: bool = False) -> torch.Tensor:
    """mean_i phi_i (|x_i - x^_i|^2 + 1e-9)^(gamma / 2), phi_i = exp(-n_i / c); naive: gamma 1, phi 1."""
    err = (pred - target).square().sum(-1)
    if naive:
        return torch.sqrt(err + 1e-9).mean()
    phi = torch.exp(-neighbor_counts.to(pred.dtype) / neighbor_scale)
    return (phi * (err + 1e-9) ** (gamma / 2)).mean()
