"""Models shipped with lfcc, loaded by a short name (`eval.checkpoint=NAME`, `rollout.checkpoint=NAME`, ...).

Each lives in the repository's models/ folder as two files: `<name>.pt`, the trained network and the
config it was trained with (an lfcc model file: the checkpoint without its optimiser state, loaded
with weights_only=True), and `<name>.json`, its model card: the file's sha256 and size, the data set
and its settings, the recipe, the commit, wall time and load, and the metrics measured on it. A model
whose file does not match its card is refused. `python -m pipeline.model.checkpoint NAME CHECKPOINT
CARD_FIELDS.json` ships a trained run's last.pt under NAME.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from pipeline.errors import UserInputError
from pipeline.paths import CONF_DIR, atomic_file, atomic_write_text, safe_name

MODELS_DIR = CONF_DIR.parent / "models"
MODEL_FORMAT, MODEL_VERSION = "lfcc.model", 1
CARD_FIELDS = ("name", "file", "sha256", "bytes", "iteration", "dataset", "recipe", "commit", "training", "metrics")


class ModelNotFound(UserInputError):
    pass


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def names(models_dir: Path | None = None) -> list[str]:
    return sorted(p.stem for p in (models_dir or MODELS_DIR).glob("*.json"))


def card(name: str, models_dir: Path | None = None) -> dict:
    path = (models_dir or MODELS_DIR) / f"{safe_name('model name', name, ModelNotFound)}.json"
    if not path.is_file():
        shipped = ", ".join(names(models_dir)) or "none"
        raise ModelNotFound(f"{name}: no such model (shipped: {shipped}); give a shipped model's name, a "
                            f"checkpoint path, runs:/RUN_ID or dlf:WEIGHTS_FILE")
    try:
        fields = json.loads(path.read_text())
    except ValueError as err:
        raise UserInputError(f"{path}: the model card is not JSON ({err}); restore it (git checkout {path.name})") \
            from None
    missing = [k for k in CARD_FIELDS if k not in fields] if isinstance(fields, dict) else list(CARD_FIELDS)
    if missing:
        raise UserInputError(f"{path}: the model card lacks {', '.join(missing)}; restore it (git checkout "
                             f"{path.name})")
    return fields


def resolve(name: str, models_dir: Path | None = None) -> Path:
    """The model file of a shipped model, checked against its card."""
    fields = card(name, models_dir)
    path = (models_dir or MODELS_DIR) / safe_name("model file", fields["file"], UserInputError)
    if not path.is_file():
        raise UserInputError(f"{name}: its card names {path}, which is missing; restore it (git checkout, "
                             f"or git lfs pull if the clone keeps large files apart)")
    found = sha256(path)
    if found != fields["sha256"]:
        raise UserInputError(f"{name}: {path} does not match its model card (sha256 {found[:12]}..., the card "
                             f"says {fields['sha256'][:12]}...): the file was changed or replaced; restore both "
                             f"(git checkout models/) or ship it again")
    return path


def model_state(checkpoint: dict) -> dict:
    """A checkpoint's state as a model file's: the network and its config, no optimiser or data position."""
    return {"format": MODEL_FORMAT, "version": MODEL_VERSION, "model": checkpoint["model"],
            "config": checkpoint["config"], "iteration": checkpoint["iteration"], "run_id": checkpoint.get("run_id")}


def ship(name: str, checkpoint: dict, fields: dict, models_dir: Path | None = None) -> Path:
    """models/<name>.pt from a training run's checkpoint (as load_checkpoint read it) and models/<name>.json,
    its card (fields: the card's dataset, recipe, commit, training and metrics), with <name>.md beside it."""
    safe_name("model name", name, UserInputError)
    models_dir = models_dir or MODELS_DIR
    path = models_dir / f"{name}.pt"
    with atomic_file(path) as tmp:
        torch.save(model_state(checkpoint), tmp)
    entry = {"name": name, "file": path.name, "sha256": sha256(path), "bytes": path.stat().st_size,
             "iteration": int(checkpoint["iteration"]), **fields}
    fields = {k: entry.get(k) for k in CARD_FIELDS}
    atomic_write_text(models_dir / f"{name}.json", json.dumps(fields, indent=1) + "\n")
    atomic_write_text(models_dir / f"{name}.md", card_markdown(fields))
    return path


def card_markdown(fields: dict) -> str:
    """The model card for people: the JSON card's fields as sections (the JSON is what lfcc checks)."""
    lines = [f"# Model card: {fields['name']}", "",
             f"`{fields['file']}`, {fields['bytes']:,} bytes, sha256 `{fields['sha256']}`, trained "
             f"{fields['iteration']:,} iterations at commit `{fields['commit']}`. Load it by name: "
             f"`lfcc eval eval.checkpoint={fields['name']}` (also `rollout.checkpoint`, `estimate.checkpoint`, "
             f"sweep points).", ""]
    for section in ("dataset", "recipe", "training", "metrics"):
        lines += [f"## {section.capitalize()}", ""]
        value = fields[section]
        lines += [f"- {k}: {v}" for k, v in value.items()] if isinstance(value, dict) else [str(value)]
        lines.append("")
    return "\n".join(lines)

