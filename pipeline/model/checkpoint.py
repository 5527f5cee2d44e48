"""Training checkpoints, written (by the training loop) and read here only, and building their model;
the one resolver of the model references that eval, rollout and the sweeps take.

A checkpoint is a dict of tensors and plain values; it is loaded with weights_only=True,
so nothing in it is unpickled. It carries the resolved config it was trained with, so
evaluating it needs no matching overrides. `dlf:<file>` is the reference implementation's
published weights (DeepLagrangianFluids), built as the paper's network.
"""
from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf

from pipeline import tracking
from pipeline.config import ModelConfig
from pipeline.config.model import ANTISYMMETRIC
from pipeline.config.renamed import current_names
from pipeline.errors import UserInputError
from pipeline.model.dlf_weights import dlf_state
from pipeline.model.factory import build_model
from pipeline.model import registry
from pipeline.model.registry import MODEL_FORMAT, MODEL_VERSION
from pipeline.paths import Paths, atomic_file, model_dir, safe_name

FORMAT, VERSION = "lfcc.checkpoint", 1
CHECKPOINT_KEYS = ("model", "optimizer", "scheduler", "iteration", "epoch", "taken")
MODEL_KEYS = ("model", "config", "iteration")


class CheckpointError(UserInputError):
    pass


def _brief(err: Exception) -> str:
    return f"{type(err).__name__}: {' '.join(str(err).split())[:200]}"


def save_checkpoint(path: Path, model, opt, sched, iteration: int, batches, cfg, run_id: str | None,
                    progress: dict | None = None) -> None:
    """last.pt: everything a rerun resumes from (the data position from batches.epoch and .taken; `progress`:
    plain values such as the run's wall seconds so far and its data's fingerprint), atomically."""
    state = {"format": FORMAT, "version": VERSION, "run_id": run_id, "iteration": iteration,
             "model": model.state_dict(),
             "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "epoch": batches.epoch,
             "taken": batches.taken, "torch_rng": torch.get_rng_state(), **(progress or {}),
             "config": OmegaConf.to_yaml(cfg, resolve=True)}
    _save(state, path)


def save_weights(path: Path, model) -> None:
    """model.pt: the trained network's state_dict alone."""
    _save(model.state_dict(), path)


def _save(obj, path: Path) -> None:
    """torch.save through atomic_file into a Python file: on a full disk torch then raises the OSError (ENOSPC)
    that lfcc reports as the user's, where given a path it raises a bare RuntimeError."""
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        torch.save(obj, f)


def load_checkpoint(path: Path, model_file_ok: bool = False) -> dict:
    """A checkpoint written by `lfcc train` (or, with model_file_ok, a shipped model file: the network and its
    config alone, pipeline.model.registry), its config under today's key names (pipeline.config.renamed);
    weights_only=True, so nothing is unpickled."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # torch's explanation runs to a page
        raise CheckpointError(f"{path}: not a readable lfcc checkpoint (not a torch file, or it holds more than "
                              f"tensors and plain values; nothing in it was run)") from None
    except Exception as err:  # noqa: BLE001 (one clear message for any unreadable file)
        raise CheckpointError(f"{path}: not a readable lfcc checkpoint ({_brief(err)})") from None
    formats = {FORMAT: (VERSION, CHECKPOINT_KEYS)} | ({MODEL_FORMAT: (MODEL_VERSION, MODEL_KEYS)} if model_file_ok
                                                       else {})
    found = state.get("format") if isinstance(state, dict) else type(state).__name__
    if found not in formats:
        what = "a training checkpoint (last.pt: a model file cannot be resumed)" if found == MODEL_FORMAT else \
            "an lfcc checkpoint"
        raise CheckpointError(f"{path}: not {what} (format {found!r})")
    version, keys = formats[found]
    if state.get("version") != version:
        raise CheckpointError(f"{path}: {found} version {state.get('version')} is not supported "
                              f"(expected {version})")
    missing = set(keys) - set(state)
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {sorted(missing)}")
    if isinstance(state.get("config"), (str, dict)):
        try:
            state["config"] = current_names(state["config"])
        except Exception as err:  # noqa: BLE001 (one clear message for any unreadable config)
            raise CheckpointError(f"{path}: its stored config is not readable ({_brief(err)})") from None
    return state


DLF_PREFIX, RUNS_PREFIX = "dlf:", "runs:/"
PUBLISHED_LABEL, PUBLISHED_TITLE = "published-reference-weights", "published reference weights"
PUBLISHED_ITERATIONS = 50000  # the reference's recipe (reference-notes §4), on a GPU


RETRAIN = "training diverged: retrain with a lower train.lr"
REFETCH = "the file is damaged: fetch the reference's weights again"


def _conv_kind(weights: dict) -> str:
    """model.conv of the network a state_dict is of: the antisymmetric last layer has no dense branch, its wall
    term has its own."""
    if "dense3.weight" in weights:
        return "cconv"
    return "antisymmetric_walls" if "dense3_walls.weight" in weights else "antisymmetric"


def load_weights(net: torch.nn.Module, weights: dict, path: Path, remedy: str = RETRAIN) -> None:
    """A checkpoint's (or reference file's) weights into net; CheckpointError if they do not fit it or are not
    finite, saying `remedy`."""
    kind, wanted = _conv_kind(weights), getattr(getattr(net, "config", None), "conv", None)
    if wanted is not None and kind != wanted:
        raise CheckpointError(f"{path}: model.conv={wanted} cannot load the weights of a model.conv={kind} network")
    try:
        net.load_state_dict(weights)
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"{path}: weights do not fit the model config ({_brief(err)})") from None
    bad = [k for k, v in weights.items()
           if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: non-finite weights in {', '.join(bad[:3])}{' ...' if len(bad) > 3 else ''} "
                              f"({remedy})")


@dataclass
class TrainedModel:
    net: torch.nn.Module
    label: str  # the training run's name: default, ablation_no_window, pcnn, ...; a folder name
    run_id: str | None  # the MLflow run that trained it
    iteration: int
    config: dict  # the resolved training config
    title: str = ""  # what tables call it (the label unless it says more)

    def __post_init__(self) -> None:
        self.title = self.title or self.label


def runtime_settings(cfg) -> dict:
    """The running config's model keys that say how to run a network, not what it learned
    (ModelConfig.RUNTIME_KEYS: model.precision, model.chunk_queries); they override a checkpoint's."""
    model = cfg.get("model") if cfg is not None else None
    return {} if model is None else {k: model[k] for k in ModelConfig.RUNTIME_KEYS if k in model}


def trained_model(path: Path, runtime: dict | None = None) -> TrainedModel:
    """The network of a checkpoint, built from the model config it was trained with, run as `runtime`
    (runtime_settings) says."""
    state = load_checkpoint(path, model_file_ok=True)
    if "config" not in state:
        raise CheckpointError(f"{path}: checkpoint lacks its training config")
    cfg = OmegaConf.create(state["config"])
    for key, value in (runtime or {}).items():
        cfg.model[key] = value
    net = build_model(cfg.model)
    load_weights(net, state["model"], path)
    net.eval()
    label = safe_name(f"{path}: stored tracking.run_name", cfg.tracking.run_name or "default", CheckpointError)
    return TrainedModel(net, label, state.get("run_id"), int(state["iteration"]),
                        OmegaConf.to_container(cfg))


def published_model(path: Path, runtime: dict | None = None) -> TrainedModel:
    """The paper's network with the reference implementation's published weights (a DLF state_dict)."""
    model_cfg = ModelConfig(**(runtime or {}))
    net = build_model(model_cfg)
    load_weights(net, dlf_state(path, net), path, REFETCH)
    net.eval()
    config = {"model": asdict(model_cfg), "weights": str(path), "train": {"iterations": PUBLISHED_ITERATIONS}}
    return TrainedModel(net, PUBLISHED_LABEL, None, PUBLISHED_ITERATIONS, config, PUBLISHED_TITLE)


def resolve_checkpoint(cfg, ref: str | None) -> Path:
    """A training checkpoint's file: null (this config's training run), a path, a shipped model's name, or
    runs:/<mlflow run id>."""
    if ref is None:
        path = model_dir(cfg) / "last.pt"
        if not path.exists():
            raise CheckpointError(f"no checkpoint at {path}: train this model first (`lfcc train` with the same "
                                  f"dataset and experiment), or name one: a path, runs:/RUN_ID or dlf:WEIGHTS_FILE")
        return path
    if ref.startswith(RUNS_PREFIX):
        run_id = safe_name("runs:/ run id", ref[len(RUNS_PREFIX):].strip("/").split("/")[0], CheckpointError)
        dst = Paths.from_config(cfg.paths).eval / "downloads" / run_id
        try:
            return tracking.download_artifact(cfg, run_id, "checkpoints/last.pt", dst)
        except FileNotFoundError as err:
            raise CheckpointError(str(err)) from None
    path = Path(ref).expanduser()
    if path.is_file():
        return path
    if "/" not in ref and path.suffix != ".pt":  # a shipped model's short name
        return registry.resolve(ref)
    raise CheckpointError(f"{ref}: no such file (give a last.pt written by `lfcc train`, a shipped model's name "
                          f"({', '.join(registry.names()) or 'none shipped'}), runs:/RUN_ID, or dlf:WEIGHTS_FILE "
                          f"for the published reference weights)")


def _check_conv_asked(cfg, net, path) -> None:
    """model.conv=antisymmetric[_walls] on the command line with a model of another last layer: refused, since a
    checkpoint runs as the network it was trained as (its stored config), which would silently not conserve.
    (model.conv's default, cconv, asks nothing: an antisymmetric checkpoint runs as one.)"""
    model = cfg.get("model") if cfg is not None else None
    asked = model.get("conv", "cconv") if model is not None else "cconv"
    if asked in ANTISYMMETRIC and net.config.conv != asked:
        raise CheckpointError(f"{path}: model.conv={asked}, but this is a model.conv={net.config.conv} "
                              f"network: train one with `lfcc train model.conv={asked}` or leave model.conv out")


def load_model(cfg, ref: str | None) -> tuple[TrainedModel, str]:
    """(the model, where it came from) for any model reference: null, a path, runs:/ID or dlf:FILE; run with
    cfg's model.precision and model.chunk_queries whatever the checkpoint stored."""
    runtime = runtime_settings(cfg)
    if ref is not None and str(ref).startswith(DLF_PREFIX):
        path = Path(str(ref)[len(DLF_PREFIX):]).expanduser()
        if not path.is_file():
            raise CheckpointError(f"{ref}: no such weights file (dlf: takes the path of DeepLagrangianFluids' "
                                  f"published state_dict, e.g. dlf:pretrained_model_weights.pt)")
        model = published_model(path, runtime)
        _check_conv_asked(cfg, model.net, path)
        return model, str(path)
    path = resolve_checkpoint(cfg, None if ref is None else str(ref))
    model = trained_model(path, runtime)
    _check_conv_asked(cfg, model.net, path)
    if path.parent == registry.MODELS_DIR:  # tables name a shipped model by its name, not its run's
        model.label = model.title = path.stem
    return model, str(path)


def model_label(cfg, ref: str | None) -> str:
    """The label load_model gives the model a reference names: what lfcc eval files its results under."""
    if ref is not None and str(ref).startswith(DLF_PREFIX):
        return PUBLISHED_LABEL
    path = resolve_checkpoint(cfg, None if ref is None else str(ref))
    return path.stem if path.parent == registry.MODELS_DIR else trained_model(path).label


if __name__ == "__main__":  # python -m pipeline.model.checkpoint NAME CHECKPOINT CARD_FIELDS.json
    import json
    import sys

    if len(sys.argv) != 4:
        sys.exit("usage: python -m pipeline.model.checkpoint NAME CHECKPOINT CARD_FIELDS.json")
    print(registry.ship(sys.argv[1], load_checkpoint(Path(sys.argv[2])), json.loads(Path(sys.argv[3]).read_text())))
