"""Shipped models: a trained run shipped under a short name loads by that name wherever a model is named;
an unknown name, a card that does not match its file, and a model file given to resume are refused."""
import json

import pytest
import torch

from conftest import run_lfcc
from pipeline.errors import UserInputError
from pipeline.model import registry
from pipeline.model.checkpoint import PUBLISHED_LABEL, CheckpointError, load_checkpoint, load_model, model_label


@pytest.fixture
def shipped(evaluated, tmp_path, monkeypatch):
    """The `evaluated` fixture's tiny model shipped as `tiny-model` into a models folder of the test's own."""
    root, store, _ = evaluated
    models = tmp_path / "models"
    models.mkdir()
    monkeypatch.setattr(registry, "MODELS_DIR", models)
    last = root / "checkpoints" / "tiny-v1" / "default" / "last.pt"
    fields = {"dataset": {"name": "tiny"}, "recipe": {"batch_size": 1}, "commit": "test", "training": {},
              "metrics": {}}
    registry.ship("tiny-model", load_checkpoint(last), fields)
    return models, last, store


def test_a_shipped_model_loads_by_its_name_with_its_training_weights(shipped):
    models, last, store = shipped
    assert registry.names() == ["tiny-model"]
    assert {p.name for p in models.iterdir()} == {"tiny-model.pt", "tiny-model.json", "tiny-model.md"}
    card = json.loads((models / "tiny-model.json").read_text())
    assert card["sha256"] == registry.sha256(models / "tiny-model.pt") and card["iteration"] == 2
    model, source = load_model(None, "tiny-model")
    assert model.label == "tiny-model" and source == str(models / "tiny-model.pt")
    # the sweeps find a named model's results where eval files them: under the label load_model gives
    assert model_label(None, "tiny-model") == "tiny-model"
    assert model_label(None, str(last)) == load_model(None, str(last))[0].label == "default"
    assert model_label(None, "dlf:any.pt") == PUBLISHED_LABEL
    trained = load_checkpoint(last)["model"]
    assert all(torch.equal(v, trained[k]) for k, v in model.net.state_dict().items())
    assert "optimizer" not in torch.load(models / "tiny-model.pt", weights_only=True)  # weights and config only


def test_unknown_names_and_cards_that_do_not_match_are_refused(shipped):
    models, _, _ = shipped
    with pytest.raises(UserInputError, match="no-such-model: no such model .shipped: tiny-model"):
        load_model(None, "no-such-model")
    weights = torch.load(models / "tiny-model.pt", weights_only=True)
    weights["model"]["conv1.kernel"] += 1e-3  # a changed file under the same name
    torch.save(weights, models / "tiny-model.pt")
    with pytest.raises(UserInputError, match="does not match its model card"):
        load_model(None, "tiny-model")
    (models / "tiny-model.json").write_text("{}")
    with pytest.raises(UserInputError, match="the model card lacks"):
        load_model(None, "tiny-model")


def test_a_model_file_cannot_be_resumed(shipped):
    models, _, _ = shipped
    with pytest.raises(CheckpointError, match="a model file cannot be resumed"):
        load_checkpoint(models / "tiny-model.pt")


def test_eval_names_an_unknown_model_in_one_line(evaluated):
    root, store, _ = evaluated
    r = run_lfcc("eval", f"dataset.store={store.path}", "dataset.name=tiny", "eval.checkpoint=no-such-model",
                 root=root)
    assert r.returncode == 2 and "no-such-model: no such model" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("name", registry.names())
def test_every_shipped_model_matches_its_card_and_loads_by_name(name):
    card = registry.card(name)
    model, source = load_model(None, name)
    assert source == str(registry.MODELS_DIR / card["file"]) and model.label == name
    assert model.iteration == card["iteration"] and all(bool(torch.isfinite(p).all()) for p in model.net.parameters())
    assert set(card["metrics"]) >= {"test_n1_mm", "test_n2_mm"} and card["dataset"]["name"]


def test_the_shipped_models_config_stored_before_a_key_rename_reads_under_todays_names():
    """paper-cpu-v1 was trained when train.validate_clips was train.validate_windows; its file stays as shipped."""
    path = registry.resolve("paper-cpu-v1")
    assert "validate_windows: 32" in torch.load(path, weights_only=True)["config"]
    stored = load_checkpoint(path, model_file_ok=True)["config"]
    assert "validate_windows" not in stored and "validate_clips: 32" in stored


def test_models_are_shipped():
    assert registry.names(), "models/ holds no shipped model"
