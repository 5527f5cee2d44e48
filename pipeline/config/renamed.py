"""Config keys renamed or added since checkpoints began storing their config. A stored config is read under
today's names, with each added key at the value that reproduces how the run behaved before it existed, so a
checkpoint written before a rename or an addition still evaluates, rolls out and resumes as if written today."""
from __future__ import annotations

from omegaconf import OmegaConf

# old dotted key -> today's ("window" now names the poly6 weighting only: model.window)
RENAMED = {"train.validate_windows": "train.validate_clips"}
# key added later -> the behaviour of every run before it (the paper's)
ADDED = {"train.horizon": 2, "train.input_noise": 0.0, "model.conv": "cconv"}
_ABSENT = object()


def _holds_group(cfg, key: str) -> bool:
    """Whether cfg has the group of a dotted key (a stored config may hold only some groups)."""
    return OmegaConf.select(cfg, key.rpartition(".")[0], default=None) is not None


def current_names(stored: str | dict) -> str | dict:
    """A stored config (YAML, as `lfcc train` stores it, or a nested dict) with each key of RENAMED under
    today's name and each key of ADDED that it lacks at its earlier behaviour, in the same form; `stored`
    itself when nothing changes."""
    cfg = OmegaConf.create(stored)
    found = {old: value for old in RENAMED if (value := OmegaConf.select(cfg, old, default=_ABSENT)) is not _ABSENT}
    for old, value in found.items():
        group, _, key = old.rpartition(".")
        (OmegaConf.select(cfg, group) if group else cfg).pop(key)
        OmegaConf.update(cfg, RENAMED[old], value)
    absent = {key: value for key, value in ADDED.items() if _holds_group(cfg, key)
              and OmegaConf.select(cfg, key, default=_ABSENT) is _ABSENT}
    for key, value in absent.items():
        OmegaConf.update(cfg, key, value)
    if not found and not absent:
        return stored
    return OmegaConf.to_yaml(cfg) if isinstance(stored, str) else OmegaConf.to_container(cfg)
