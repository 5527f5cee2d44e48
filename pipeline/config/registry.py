"""Registration with Hydra's ConfigStore and validation before any work."""
from __future__ import annotations

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from pipeline.config.stages import SCHEMAS
from pipeline.errors import ConfigError


def register() -> None:
    cs = ConfigStore.instance()
    for name, schema in SCHEMAS.items():
        cs.store(name=f"schema_{name}", node=schema)


def _reject_unknown_keys(node: DictConfig, path: str = "") -> None:
    """`+key=value` can add keys a schema lacks; reject them as a misspelling would be."""
    schema = OmegaConf.get_type(node)
    fields = getattr(schema, "__dataclass_fields__", None)
    for key in node.keys():
        full = f"{path}{key}"
        if fields is not None and key not in fields and key != "hydra":
            raise ConfigError(f"unknown key {full!r}; {schema.__name__} accepts: {', '.join(fields)}")
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_none():
            _reject_unknown_keys(child, f"{full}.")


def validate(cfg: DictConfig):
    """The config as dataclass objects; raises ConfigError for unknown keys and out-of-range values."""
    _reject_unknown_keys(cfg)
    return OmegaConf.to_object(cfg)
