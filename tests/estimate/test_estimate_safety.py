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


def test_a_killed_rerun_keeps_the_last_estimate_and_its_finished_scenes_for_the_next(tmp_path, monkeypatch):
    """The output folder is swapped in whole when the run ends; each finished (scene, mode) is kept beside it,
    outside the swap, so the next run reuses what a killed one finished."""
    from pipeline.estimate import stage

    root = tmp_path / "out"
    out = root / "estimates" / "m" / "tiny-v1"
    out.mkdir(parents=True)
    for name in ("estimate.json", "table3.md", "loss.png", "notes.txt"):
        (out / name).write_text("last run")
    model = SimpleNamespace(net=torch.nn.Linear(1, 1), label="m", iteration=0, run_id=None, title="m")
    monkeypatch.setattr(stage, "observed_scenes", lambda cfg: (SimpleNamespace(label="tiny-v1", path="s.zarr"),
                                                          ["a", "b"]))
    monkeypatch.setattr(stage, "load_model", lambda cfg, ref: (model, "m.pt"))
    monkeypatch.setattr(stage, "check_model", lambda tm: None)
    monkeypatch.setattr(stage, "settings", lambda tm, store, ecfg: {})
    monkeypatch.setattr(stage, "header", lambda *a: "header")
    monkeypatch.setattr(stage, "table3", lambda results, modes: " ".join(r["scene"] for r in results))
    monkeypatch.setattr(stage, "plot", lambda results, modes, path: (path.write_text("plot"), path)[1])
    seen = []

    def estimate_scene(net, store, sid, index, cfg, device, parts, key):
        seen.append(parts)
        if sid == "b" and len(seen) == 2:
            raise KeyboardInterrupt  # killed during the second scene
        (parts / "positions").mkdir(parents=True, exist_ok=True)
        (parts / "positions" / f"{sid}.json").write_text("finished")
        return [{"scene": sid, "mode": "positions", "mean": 1.0, "relative_error": 0.1, "diverged": 0.0}]

    monkeypatch.setattr(stage, "estimate_scene", estimate_scene)
    cfg = composed("estimate", f"paths.root={root}", "tracking=off")
    with pytest.raises(KeyboardInterrupt):
        stage.run(cfg)
    assert sorted(p.name for p in out.iterdir()) == ["estimate.json", "loss.png", "notes.txt", "table3.md"]
    assert (out / "table3.md").read_text() == "last run"
    parts = out.with_name(".tiny-v1.parts")
    assert seen == [parts, parts] and [p.name for p in (parts / "positions").iterdir()] == ["a.json"]
    stage.run(cfg)
    assert sorted(p.name for p in out.iterdir()) == ["estimate.json", "loss.png", "table3.md"]
    assert (out / "table3.md").read_text().endswith("a b\n") and seen[2:] == [parts, parts]
    assert sorted(p.name for p in out.parent.iterdir()) == [".tiny-v1.lock", ".tiny-v1.parts", "tiny-v1"]


def test_a_damaged_finished_scene_result_is_named_with_how_to_redo_it(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from pipeline.estimate import stage

    monkeypatch.setattr(stage, "load_scene", lambda store, sid, device: None)

    part = tmp_path / "positions" / "viscous-0.json"
    part.parent.mkdir()
    part.write_text('{"settings": {"model"')
    cfg = OmegaConf.create({"estimate": {"bounds": [0.001, 1.0], "gradients": ["positions"]}})
    with pytest.raises(UserInputError, match=r"viscous-0.json cannot be read as JSON .*: delete it, and rerun to "
                                             r"estimate that scene again"):
        stage.estimate_scene(None, None, "viscous-0", 0, cfg, "cpu", tmp_path, {})
