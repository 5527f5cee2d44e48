"""The loss of eqs. 16-17 (reference-notes §4) over the steps of a clip (the paper's two)."""
from __future__ import annotations

import torch

from pipeline.model.integrate import clip_steps

LOSS_SCALE = 128.0  # the reference's: total = 128 * mean over the batch


def position_loss(pred: torch.Tensor, target: torch.Tensor, neighbor_counts: torch.Tensor, gamma: float = 0.5,
                  neighbor_scale: float = 40.0, naive: bool = False) -> torch.Tensor:
    """mean_i phi_i (|x_i - x^_i|^2 + 1e-9)^(gamma / 2), phi_i = exp(-n_i / c); naive: gamma 1, phi 1."""
    err = (pred - target).square().sum(-1)
    if naive:
        return torch.sqrt(err + 1e-9).mean()
    phi = torch.exp(-neighbor_counts.to(pred.dtype) / neighbor_scale)
    return (phi * (err + 1e-9) ** (gamma / 2)).mean()


def clip_loss(net, clip: dict, tcfg) -> torch.Tensor:
    """The mean of l(step k) over the clip's tcfg.horizon steps, each from the last one's prediction (the
    paper's 0.5 l(step 1) + 0.5 l(step 2)); nan when a step diverged. tcfg gives horizon, loss_gamma,
    neighbor_scale, naive_loss and position_gradients (TrainConfig)."""
    kw = dict(gamma=tcfg.loss_gamma, neighbor_scale=tcfg.neighbor_scale, naive=tcfg.naive_loss)
    predicted = clip_steps(net, clip, tcfg.position_gradients, tcfg.horizon)
    if len(predicted) < tcfg.horizon:  # a diverged step: report it as a non-finite loss
        return predicted[0][0].new_tensor(float("nan"))
    share = 1 / tcfg.horizon
    return sum(share * position_loss(pos, clip[f"pos{k}"], counts, **kw)
               for k, (pos, _, counts) in enumerate(predicted, start=1))


def batch_loss(net, batch: list[dict], tcfg) -> torch.Tensor:
    """The training objective: LOSS_SCALE times the mean clip loss over the batch."""
    return LOSS_SCALE * sum(clip_loss(net, c, tcfg) for c in batch) / len(batch)
