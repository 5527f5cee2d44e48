"""The paper's network (NOTES §1), built on our ContinuousConv.

One neighbour search and one geometry per point-set pair per step: the four fluid
convolutions share the fluid->fluid geometry, the boundary convolution has its own.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import nn

from pipeline.config import ModelConfig
from pipeline.ops import ContinuousConv, ConvOptions, Geometry, Neighbors, cconv_geometry, radius_search


def conv_options(shape: ModelConfig) -> dict:
    """The convolution options of a model config, by name: ConvOptions' fields are ContinuousConv's
    keyword arguments and ModelConfig's keys."""
    return {f.name: getattr(shape, f.name) for f in fields(ConvOptions)}


@dataclass
class StepGeometry:
    fluid: Geometry  # fluid -> fluid, query particle excluded
    boundary: Geometry  # boundary -> fluid


def xavier_linear(cin: int, cout: int) -> nn.Linear:
    layer = nn.Linear(cin, cout)
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class CConvNet(nn.Module):
    """Δx = net(x*, v*) for the fluid particles given the static boundary particles."""

    def __init__(self, shape: ModelConfig | None = None, conv_factory=None, backend: str = "auto"):
        """shape: the network's config (the paper's when None); conv_factory(cin, cout) -> a convolution layer
        (PCNN, Open3D's) in place of ContinuousConv, called as conv(features, inp_positions, out_positions,
        geometry=...)."""
        super().__init__()
        shape = shape or ModelConfig()
        self.shape, self.backend = shape, backend
        self.options = ConvOptions(**conv_options(shape))
        c0, c1, c2, c3 = shape.channels
        fluid_in = 5 if shape.use_viscosity else 4
        conv = conv_factory or (lambda cin, cout: ContinuousConv(cin, cout, extent=shape.extent, backend=backend,
                                                                 **conv_options(shape)))
        self.conv0_obstacle = conv(3, c0)
        self.conv0_fluid = conv(fluid_in, c0)
        self.dense0_fluid = xavier_linear(fluid_in, c0)
        self.conv1, self.dense1 = conv(3 * c0, c1), xavier_linear(3 * c0, c1)
        self.conv2, self.dense2 = conv(c1, c2), xavier_linear(c1, c2)
        self.conv3, self.dense3 = conv(c2, c3), xavier_linear(c2, c3)

    def neighbor_search(self, pos: torch.Tensor, box: torch.Tensor) -> tuple[Neighbors, Neighbors]:
        """Fluid and boundary neighbours of every fluid particle within the filter radius."""
        radius = 0.5 * self.shape.extent
        return (radius_search(pos, pos, radius, ignore_query_point=True, backend=self.backend),
                radius_search(box, pos, radius, ignore_query_point=True, backend=self.backend))

    def geometry(self, pos: torch.Tensor, box: torch.Tensor) -> StepGeometry:
        opts = self.options
        nb_fluid, nb_box = self.neighbor_search(pos, box)
        return StepGeometry(cconv_geometry(pos, pos, self.shape.extent, nb_fluid, opts, self.backend),
                            cconv_geometry(box, pos, self.shape.extent, nb_box, opts, self.backend))

    def forward(self, pos, vel, box, box_normals, viscosity=None, geometry: StepGeometry | None = None):
        g = geometry or self.geometry(pos, box)
        feats = [torch.ones_like(pos[:, :1]), vel]
        if self.shape.use_viscosity:
            if viscosity is None:
                raise ValueError("this network takes viscosity as an input feature: pass viscosity=")
            feats.append(torch.as_tensor(viscosity, dtype=pos.dtype, device=pos.device).expand(pos.shape[0], 1))
        f = torch.cat(feats, dim=1)
        h0 = torch.cat([self.conv0_obstacle(box_normals, box, pos, geometry=g.boundary),
                        self.conv0_fluid(f, pos, pos, geometry=g.fluid),
                        self.dense0_fluid(f)], dim=1)
        a0 = torch.relu(h0)
        h1 = self.conv1(a0, pos, pos, geometry=g.fluid) + self.dense1(a0)
        a1 = torch.relu(h1)
        h2 = self.conv2(a1, pos, pos, geometry=g.fluid) + self.dense2(a1)
        if h2.shape == h1.shape:
            h2 = h2 + h1
        a2 = torch.relu(h2)
        h3 = self.conv3(a2, pos, pos, geometry=g.fluid) + self.dense3(a2)
        return h3 / 128
