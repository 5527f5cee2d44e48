"""The paper's network (reference-notes §1), built on our ContinuousConv.

One neighbour search and one geometry per point-set pair per step: the four fluid
convolutions share the fluid->fluid geometry, the boundary convolution has its own.
With model.chunk_queries > 0 each layer instead searches and maps per chunk of fluid
particles (ChunkedGeometry): a frame's pairs never all exist at once, for a frame too
large to hold them, at the cost of redoing the search and geometry in every fluid layer.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import torch
from torch import nn

from pipeline.config import ModelConfig
from pipeline.config.model import ANTISYMMETRIC
from pipeline.ops import (ContinuousConv, ConvOptions, Geometry, Neighbors, cconv_geometry, radius_search,
                          with_tap_order)

REFERENCE_DT = 0.02  # s: the paper's frame interval, where the time-step input is 1


class NeighborCounts(NamedTuple):
    counts: torch.Tensor  # [M] int64, what a step reports of a chunked search (Neighbors.counts)


@dataclass
class ChunkedGeometry:
    """inp -> out geometry made afresh for each chunk of `chunk` output points whenever a layer runs. Each
    chunk's pairs refer to the input points its rows use (`used`, ascending), so a layer computes on those
    alone; rows, pairs and their order are the whole-frame search's, hence the same outputs."""

    inp: torch.Tensor
    out: torch.Tensor
    extent: float
    options: ConvOptions
    backend: str
    chunk: int
    _counts: list = field(default_factory=list)

    def near(self, queries: torch.Tensor) -> torch.Tensor:
        """Indices (ascending) of the input points a chunk's search needs: those in the queries' bounding box
        grown by the radius and a margin rounding cannot cross (a superset of their neighbours), so the search
        does not grid every input point for every chunk. With them the points extreme on each axis: the
        search's grid takes its origin and cell size from the points' box and orders a row by cell, then by
        index, so the same box keeps every row's pairs in the whole frame's order (hence its bits)."""
        n = self.inp.shape[0]
        if queries.shape[0] == 0 or n == 0:
            return torch.arange(n, device=self.inp.device)
        r = 0.5 * self.extent * (1 + 1e-3)
        lo, hi = queries.min(0).values - r, queries.max(0).values + r
        inside = ((self.inp >= lo) & (self.inp <= hi)).all(1).nonzero().squeeze(1)
        extremes = torch.cat([self.inp.argmin(0), self.inp.argmax(0)])
        return torch.unique(torch.cat([inside, extremes]), sorted=True)

    def chunks(self):
        """Yields (start, end, used input indices, Geometry of out[start:end] on inp[used])."""
        n, record = self.out.shape[0], not self._counts
        for s in range(0, max(n, 1), self.chunk):
            e = min(n, s + self.chunk)
            near = self.near(self.out[s:e])
            nb = radius_search(self.inp[near], self.out[s:e], 0.5 * self.extent, ignore_query_point=True,
                               backend=self.backend)
            nb = Neighbors(nb.row_splits, near[nb.index], nb.sqdist)  # ascending within a row, as before
            if record:
                self._counts.append(nb.counts)
            used, local = torch.unique(nb.index, sorted=True, return_inverse=True)
            nb = Neighbors(nb.row_splits, local.reshape(-1), nb.sqdist)
            yield s, e, used, cconv_geometry(self.inp[used], self.out[s:e], self.extent, nb, self.options,
                                             self.backend)

    @property
    def neighbors(self) -> NeighborCounts:
        if not self._counts:
            for _ in self.chunks():
                pass
        return NeighborCounts(torch.cat(self._counts))


@dataclass
class StepGeometry:
    fluid: Geometry | ChunkedGeometry  # fluid -> fluid, query particle excluded
    boundary: Geometry | ChunkedGeometry  # boundary -> fluid


def convolve(layer, feats, inp, out, geometry: Geometry | ChunkedGeometry, out_feats=None) -> torch.Tensor:
    """layer(feats, inp, out, geometry=...), chunk by chunk of output points for a ChunkedGeometry; out_feats,
    the output points' own features, for an antisymmetric layer (its out_features=)."""
    def own(s, e):
        return {} if out_feats is None else {"out_features": out_feats[s:e]}

    if not isinstance(geometry, ChunkedGeometry):
        return layer(feats, inp, out, geometry=geometry, **own(0, out.shape[0]))
    return torch.cat([layer(feats[used], inp[used], out[s:e], geometry=g, **own(s, e))
                      for s, e, used, g in geometry.chunks()])


def xavier_linear(cin: int, cout: int) -> nn.Linear:
    layer = nn.Linear(cin, cout)
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class CConvNet(nn.Module):
    """Δx = net(x*, v*) for the fluid particles given the static boundary particles."""

    def __init__(self, config: ModelConfig | None = None, conv_factory=None, backend: str = "auto"):
        """config: the network's config (the paper's when None); conv_factory(cin, cout) -> a convolution layer
        (PCNN, Open3D's) in place of ContinuousConv, called as conv(features, inp_positions, out_positions,
        geometry=...)."""
        super().__init__()
        config = config or ModelConfig()
        self.config, self.backend = config, backend
        self.options = config.conv_options()
        c0, c1, c2, c3 = config.channels
        fluid_in = 4 + config.use_viscosity + config.time_step_input
        conv = conv_factory or (lambda cin, cout: ContinuousConv(cin, cout, extent=config.extent, backend=backend,
                                                                 precision=config.precision, **asdict(self.options)))
        self.conv0_obstacle = conv(3, c0)
        self.conv0_fluid = conv(fluid_in, c0)
        self.dense0_fluid = xavier_linear(fluid_in, c0)
        self.conv1, self.dense1 = conv(3 * c0, c1), xavier_linear(3 * c0, c1)
        self.conv2, self.dense2 = conv(c1, c2), xavier_linear(c1, c2)
        if config.conv in ANTISYMMETRIC:
            if conv_factory is not None:
                raise ValueError(f"model.conv={config.conv} runs on lfcc's ContinuousConv; it takes no conv_factory")
            # DMCF's last layer: the antisymmetric convolution alone. Its pair (i, j) adds minus what (j, i) adds,
            # so the correction sums to zero over the fluid; a bias or the dense branch would add a term of each
            # particle's own that nothing cancels, so neither is there. It runs fp32 under model.precision=bf16
            # too, as the plain layer does on its features-first path (csrc/cconv/cconv.h).
            self.conv3 = ContinuousConv(c2, c3, extent=config.extent, bias=False, backend=backend,
                                        antisymmetric=True, **asdict(self.options))
            if config.conv == "antisymmetric_walls":
                # the walls' push, which a sum that cancels cannot give: a convolution of the wall normals and
                # a dense branch of the particle's own features, both zero for a particle with no wall in reach
                # (no bias), so a fluid away from the walls still conserves its momentum
                self.conv3_walls = ContinuousConv(3, c3, extent=config.extent, bias=False, backend=backend,
                                                  precision=config.precision, **asdict(self.options))
                self.dense3_walls = xavier_linear(c2, c3)
        else:
            self.conv3, self.dense3 = conv(c2, c3), xavier_linear(c2, c3)

    def neighbor_search(self, pos: torch.Tensor, box: torch.Tensor) -> tuple[Neighbors, Neighbors]:
        """Fluid and boundary neighbours of every fluid particle within the filter radius."""
        radius = 0.5 * self.config.extent
        return (radius_search(pos, pos, radius, ignore_query_point=True, backend=self.backend),
                radius_search(box, pos, radius, ignore_query_point=True, backend=self.backend))

    def geometry(self, pos: torch.Tensor, box: torch.Tensor) -> StepGeometry:
        opts = self.options
        if 0 < self.config.chunk_queries < pos.shape[0]:  # a frame that fits in one chunk runs whole
            def chunked(inp):
                return ChunkedGeometry(inp, pos, self.config.extent, opts, self.backend, self.config.chunk_queries)
            return StepGeometry(chunked(pos), chunked(box))
        nb_fluid, nb_box = self.neighbor_search(pos, box)
        fluid = cconv_geometry(pos, pos, self.config.extent, nb_fluid, opts, self.backend)
        if self.backend != "torch":  # sorted once for conv1 and conv2 (and their backward)
            fluid = with_tap_order(fluid, opts)
        return StepGeometry(fluid, cconv_geometry(box, pos, self.config.extent, nb_box, opts, self.backend))

    def forward(self, pos, vel, box, box_normals, viscosity=None, geometry: StepGeometry | None = None,
                dt: float | None = None):
        """dt: the step's interval, an input of a network with model.time_step_input (others ignore it)."""
        g = geometry or self.geometry(pos, box)
        feats = [torch.ones_like(pos[:, :1]), vel]
        if self.config.use_viscosity:
            if viscosity is None:
                raise ValueError("this network takes viscosity as an input feature: pass viscosity=")
            feats.append(torch.as_tensor(viscosity, dtype=pos.dtype, device=pos.device).expand(pos.shape[0], 1))
        if self.config.time_step_input:
            if dt is None:
                raise ValueError("this network takes its time step as an input feature: pass dt=")
            feats.append(torch.full_like(pos[:, :1], float(dt) / REFERENCE_DT))
        f = torch.cat(feats, dim=1)
        h0 = torch.cat([convolve(self.conv0_obstacle, box_normals, box, pos, g.boundary),
                        convolve(self.conv0_fluid, f, pos, pos, g.fluid),
                        self.dense0_fluid(f)], dim=1)
        a0 = torch.relu(h0)
        h1 = convolve(self.conv1, a0, pos, pos, g.fluid) + self.dense1(a0)
        a1 = torch.relu(h1)
        h2 = convolve(self.conv2, a1, pos, pos, g.fluid) + self.dense2(a1)
        if h2.shape == h1.shape:
            h2 = h2 + h1
        a2 = torch.relu(h2)
        if self.config.conv in ANTISYMMETRIC:  # the query particles' own features are a2 too: h = f
            h3 = convolve(self.conv3, a2, pos, pos, g.fluid, out_feats=a2)
            if self.config.conv == "antisymmetric_walls":
                near_wall = (g.boundary.neighbors.counts > 0).to(a2.dtype).unsqueeze(1)
                walls = convolve(self.conv3_walls, box_normals, box, pos, g.boundary)
                h3 = h3 + walls + near_wall * self.dense3_walls(a2)
            return h3 / 128
        h3 = convolve(self.conv3, a2, pos, pos, g.fluid) + self.dense3(a2)
        return h3 / 128
