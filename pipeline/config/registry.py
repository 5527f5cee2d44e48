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


def running_command() -> tuple[list[str], dict[str, str]] | None:
    """(the overrides, the option chosen for each config group) of the `lfcc` command running in this process,
    for the runs it composes or starts in its name; None outside a Hydra app. Hydra's HydraConfig outlives
    its app, so a finished app's overrides (an earlier in-process command) are never read."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    if not (GlobalHydra.instance().is_initialized() and HydraConfig.initialized()):
        return None
    hc = HydraConfig.get()
    return list(hc.overrides.task), dict(hc.runtime.choices)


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
