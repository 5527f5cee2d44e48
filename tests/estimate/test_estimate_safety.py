"""`lfcc estimate` on bad settings: start frames past the scene and the device refused before work."""
from types import SimpleNamespace

import pytest
import torch

from conftest import composed, tiny_store
from pipeline.errors import ConfigError, InUseError, UserInputError


@pytest.mark.parametrize("starts, past", [("[0,100000]", r"\[100000\]"), ("[0,10,20]", r"\[20\]")])
def test_estimate_start_frames_past_the_scene_are_refused_before_work(tmp_path, starts, past):
    from pipeline.estimate import stage

    store = tiny_store(tmp_path / "s.zarr", 16)
    cfg = composed("estimate", f"dataset.store={store.path}", f"estimate.start_frames={starts}", "estimate.steps=3")
    with pytest.raises(UserInputError, match=rf"estimate.start_frames=.*: scene viscous-0 has 16 frames, so 3 steps "
                                             rf"\(estimate.steps\) do not fit from frame\(s\) {past}; choose "
                                             rf"start frames below 13"):
        stage.observed_scenes(cfg)


def test_estimate_device_is_checked_first_naming_its_key(tmp_path, monkeypatch):
    from pipeline.estimate import stage

    monkeypatch.setattr(stage, "observed_scenes", lambda *a: pytest.fail("the store was read"))
    with pytest.raises(ConfigError, match="estimate.device='cuda:7'"):
        stage.run(composed("estimate", "estimate.device=cuda:7"))


def test_estimate_refuses_a_folder_another_run_writes(tmp_path, monkeypatch, holder):
    from pipeline.estimate import stage

    root = tmp_path / "out"
    proc = holder(root / "estimates" / "m", ".tiny-v1.lock")
    model = SimpleNamespace(net=torch.nn.Linear(1, 1), label="m", iteration=0, run_id=None, title="m")
    monkeypatch.setattr(stage, "observed_scenes", lambda cfg: (SimpleNamespace(label="tiny-v1"), ["s"]))
    monkeypatch.setattr(stage, "load_model", lambda cfg, ref: (model, "m.pt"))
    monkeypatch.setattr(stage, "check_model", lambda tm: None)
    monkeypatch.setattr(stage, "estimate_scene", lambda *a: pytest.fail("an estimate ran"))
    with pytest.raises(InUseError, match=f"estimate folder .*estimates/m/tiny-v1 is in use by pid {proc.pid}"):
        stage.run(composed("estimate", f"paths.root={root}", "tracking=off"))
