"""Baseline (Table 1): PCNN convolutions (Wang et al. 2018), a kernel given by an MLP of the
relative position, in the same architecture and through the same neighbour lists.

kernel(d) = W_lin MLP(d / R) with MLP: 3 -> H -> H; so out[q] = W_lin vec(sum_p a_p f_p MLP(d_p)^T),
which never materialises a [Cin, Cout] kernel per pair. The window a_p is the network's.
"""
from __future__ import annotations

import torch
from torch import nn

from pipeline.ops import Geometry, radius_search

_ELEMENTS_PER_CHUNK = 1 << 24


class PCNNConv(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, extent: float, hidden: int = 32, window: bool = True):
        super().__init__()
        self.in_channels, self.out_channels, self.extent, self.window = in_channels, out_channels, extent, window
        self.mlp = nn.Sequential(nn.Linear(3, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.linear = nn.Linear(in_channels * hidden, out_channels)
        self.hidden = hidden

    def forward(self, inp_features, inp_positions, out_positions, extents=None, neighbors=None,
                geometry: Geometry | None = None):
        nb = geometry.neighbors if geometry is not None else neighbors
        if nb is None:
            nb = radius_search(inp_positions, out_positions, self.extent / 2, ignore_query_point=True)
        num_out = nb.counts.numel()
        row = nb.rows
        R = self.extent / 2
        d = (inp_positions[nb.index] - out_positions[row]) / R
        h = self.mlp(d)
        f = inp_features[nb.index]
        if self.window:
            f = f * torch.clamp(1 - d.square().sum(-1, keepdim=True), min=0) ** 3
        acc = inp_features.new_zeros(num_out, self.in_channels * self.hidden)
        step = max(1, _ELEMENTS_PER_CHUNK // (self.in_channels * self.hidden))
        for s in range(0, len(row), step):  # chunks bound the [pairs, Cin, H] outer products
            outer = (f[s:s + step, :, None] * h[s:s + step, None, :]).reshape(-1, self.in_channels * self.hidden)
            acc = acc.index_add(0, row[s:s + step], outer)
        return self.linear(acc)
