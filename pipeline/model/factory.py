"""Build the configured model (ModelConfig -> network)."""
from __future__ import annotations

import torch

from pipeline.model.cconv_net import CConvNet, NetworkShape
from pipeline.model.pcnn import PCNNConv


def network_shape(model_cfg) -> NetworkShape:
    m = model_cfg
    return NetworkShape(tuple(m.kernel_size), tuple(m.channels), m.particle_radius, m.radius_scale, m.interpolation,
                        m.mapping, m.align_corners, m.window, m.normalize, m.use_viscosity)


def build_model(model_cfg) -> CConvNet:
    shape = network_shape(model_cfg)
    if model_cfg.name == "pcnn":
        window = model_cfg.window == "poly6"
        return CConvNet(shape, conv_factory=lambda cin, cout: PCNNConv(cin, cout, shape.extent, model_cfg.pcnn_hidden,
                                                                      window))
    return CConvNet(shape)


def torch_device(name: str) -> torch.device:
    """The configured device; cuda falls back to cpu where no GPU is visible."""
    return torch.device(name if name != "cuda" or torch.cuda.is_available() else "cpu")
