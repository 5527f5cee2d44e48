"""Reading training checkpoints (written by `lfcc train`) and building their model.

A checkpoint is a dict of tensors and plain values; it is loaded with weights_only=True,
so nothing in it is unpickled. It carries the resolved config it was trained with, so
evaluating it needs no matching overrides.
"""
from __future__ import annotations

from pipeline.errors import UserInputError

from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf

from pipeline.model.factory import build_model
from pipeline.paths import safe_name

FORMAT, VERSION = "lfcc.checkpoint", 1


class CheckpointError(UserInputError):
    pass


def load_checkpoint(path: Path) -> dict:
    """A checkpoint written by `lfcc train`; weights_only=True, so nothing is unpickled."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 (one clear message for any unreadable file)
        raise CheckpointError(f"{path}: not a readable lfcc checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path}: not an lfcc checkpoint (format {found!r})")
    if state.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {state.get('version')} is not supported "
                              f"(expected {VERSION})")
    missing = {"model", "optimizer", "scheduler", "iteration", "epoch", "taken"} - set(state)
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {sorted(missing)}")
    return state


@dataclass
class TrainedModel:
    net: torch.nn.Module
    label: str  # the training run's name: default, ablation_no_window, pcnn, ...
    run_id: str | None  # the MLflow run that trained it
    iteration: int
    config: dict  # the resolved training config


def trained_model(path: Path) -> TrainedModel:
    """The network of a checkpoint, built from the model config it was trained with."""
    state = load_checkpoint(path)
    if "config" not in state:
        raise CheckpointError(f"{path}: checkpoint lacks its training config")
    cfg = OmegaConf.create(state["config"])
    net = build_model(cfg.model)
    try:
        net.load_state_dict(state["model"])
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not fit the model config stored with them: {err}") from None
    net.eval()
    label = safe_name(f"{path}: stored tracking.run_name", cfg.tracking.run_name or "default", CheckpointError)
    return TrainedModel(net, label, state.get("run_id"), int(state["iteration"]),
                        OmegaConf.to_container(cfg))
