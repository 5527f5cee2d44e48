"""Training noise on the inputs (Sanchez-Gonzalez et al., "Learning to simulate complex physics with graph
networks", ICML 2020, sec. 3 "Training noise"): a rollout feeds the network its own slightly wrong states,
so training shows it inputs a step's error away from the data, and targets that ask it to undo that error.

The network sees x^n and v^n = (x^n - x^{n-1}) / dt. One step of a random walk moves x^n by delta with
x^{n-1} kept, so v^n moves by delta / dt. As in GNS the targets move by delta too: the network is asked to
undo the velocity's error, not to jump back by delta.
"""
from __future__ import annotations

import numpy as np
import torch


def noise_generator(seed: int, iteration: int, rank: int) -> torch.Generator:
    """The noise of one iteration on one rank: the same whatever ran before, so a resumed run draws the same."""
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, iteration, rank]).generate_state(1)[0]))


def with_input_noise(batch: list[dict], std: float, generator: torch.Generator) -> list[dict]:
    """The batch with each clip's fluid inputs and targets moved by delta ~ N(0, std^2) per particle and axis
    (pos0 and every pos<k> by delta, vel0 by delta / dt); std 0: the batch itself."""
    if std == 0:
        return batch
    noisy = []
    for sample in batch:
        pos0 = sample["pos0"]
        delta = (std * torch.randn(pos0.shape, generator=generator, dtype=pos0.dtype)).to(pos0.device)
        moved = {key: value + delta for key, value in sample.items() if key.startswith("pos")}
        noisy.append({**sample, **moved, "vel0": sample["vel0"] + delta / sample["dt"]})
    return noisy
