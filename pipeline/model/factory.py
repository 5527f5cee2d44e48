"""Build the configured model (ModelConfig -> network)."""
from __future__ import annotations

from dataclasses import fields

import torch
from omegaconf import OmegaConf

from pipeline.config import ModelConfig
from pipeline.errors import ConfigError
from pipeline.model.cconv_net import CConvNet
from pipeline.model.pcnn import PCNNConv


def model_config(model_cfg) -> ModelConfig:
    """A composed or stored model config (a DictConfig, e.g. a checkpoint's) as the ModelConfig it describes;
    keys it lacks take their defaults."""
    if isinstance(model_cfg, ModelConfig):
        return model_cfg
    given = OmegaConf.to_container(model_cfg, resolve=True) if OmegaConf.is_config(model_cfg) else dict(model_cfg)
    return ModelConfig(**{f.name: given[f.name] for f in fields(ModelConfig) if f.name in given})


def build_model(model_cfg) -> CConvNet:
    config = model_config(model_cfg)
    if config.name == "pcnn":
        window = config.window == "poly6"
        return CConvNet(config, conv_factory=lambda cin, cout: PCNNConv(cin, cout, config.extent, config.pcnn_hidden,
                                                                      window))
    return CConvNet(config)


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
