"""Config keys renamed since checkpoints began storing their config. A stored config is read under today's
names, so a checkpoint written before a rename still evaluates, rolls out and resumes as if written today."""
from __future__ import annotations

from omegaconf import OmegaConf

# old dotted key -> today's ("window" now names the poly6 weighting only: model.window)
RENAMED = {"train.validate_windows": "train.validate_clips"}
_ABSENT = object()


def current_names(stored: str | dict) -> str | dict:
    """A stored config (YAML, as `lfcc train` stores it, or a nested dict) with each key of RENAMED under
    today's name, in the same form; `stored` itself when it holds none."""
    cfg = OmegaConf.create(stored)
    found = {old: value for old in RENAMED if (value := OmegaConf.select(cfg, old, default=_ABSENT)) is not _ABSENT}
    for old, value in found.items():
        group, _, key = old.rpartition(".")
        (OmegaConf.select(cfg, group) if group else cfg).pop(key)
        OmegaConf.update(cfg, RENAMED[old], value)
    if not found:
        return stored
    return OmegaConf.to_yaml(cfg) if isinstance(stored, str) else OmegaConf.to_container(cfg)
