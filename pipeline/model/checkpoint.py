"""Reading training checkpoints (written by `lfcc train`) and building their model.

A checkpoint is a dict of tensors and plain values; it is loaded with weights_only=True,
so nothing in it is unpickled. It carries the resolved config it was trained with, so
evaluating it needs no matching overrides.
"""
from __future__ import annotations

from pipeline.errors import UserInputError

import pickle
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf

from pipeline.model.factory import build_model

FORMAT, VERSION = "lfcc.checkpoint", 1


class CheckpointError(UserInputError):
    pass


def _brief(err: Exception) -> str:
    return f"{type(err).__name__}: {' '.join(str(err).split())[:200]}"


def load_checkpoint(path: Path) -> dict:
    """A checkpoint written by `lfcc train`; weights_only=True, so nothing is unpickled."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # torch's explanation runs to a page
        raise CheckpointError(f"{path}: not a readable lfcc checkpoint (not a torch file, or it holds more than "
                              f"tensors and plain values; nothing in it was run)") from None
    except Exception as err:  # noqa: BLE001 (one clear message for any unreadable file)
        raise CheckpointError(f"{path}: not a readable lfcc checkpoint ({_brief(err)})") from None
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


def load_weights(net: torch.nn.Module, weights: dict, path: Path) -> None:
    """A checkpoint's weights into net; CheckpointError if they do not fit it or are not finite."""
    try:
        net.load_state_dict(weights)
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"{path}: weights do not fit the model config ({_brief(err)})") from None
    bad = [k for k, v in weights.items()
           if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: non-finite weights in {', '.join(bad[:3])}{' ...' if len(bad) > 3 else ''} "
                              f"(training diverged): retrain with a lower train.lr")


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
    load_weights(net, state["model"], path)
    net.eval()
    return TrainedModel(net, cfg.tracking.run_name or "default", state.get("run_id"), int(state["iteration"]),
                        OmegaConf.to_container(cfg))
