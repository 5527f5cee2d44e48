"""Build the configured model (ModelConfig -> network)."""
from __future__ import annotations

import torch

from pipeline.errors import ConfigError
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


def torch_device(name: str, key: str = "train.device") -> torch.device:
    """The configured device; plain cuda falls back to cpu where no GPU is visible, a device that is not
    there is a ConfigError naming the key."""
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        device = None
    if device is None or device.type not in ("cpu", "cuda"):
        raise ConfigError(f"{key}={name!r} is not a device lfcc runs on: use cpu, cuda or cuda:N")
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if device.index is None and count == 0:
            return torch.device("cpu")
        if (device.index or 0) >= count:
            raise ConfigError(f"{key}={name!r}: this machine has {count} GPU(s) torch can use; "
                              f"use {'cpu' if count == 0 else f'cuda:0 to cuda:{count - 1}'}")
    return device
