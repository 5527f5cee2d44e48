"""`lfcc report` and its sweeps: overrides checked before the first simulation, unreadable points named, one
report per folder."""
import pytest

from conftest import composed, preset, tiny_store
from pipeline.errors import ConfigError, InUseError, UserInputError
from pipeline.scenes.spec import SceneSpec


def test_a_misspelt_sweep_override_is_refused_before_the_first_simulation(tmp_path, monkeypatch):
    from pipeline.report import sweep

    store = tiny_store(tmp_path / "s.zarr", 5)
    spec = SceneSpec.from_dict(preset("drop_box"))
    monkeypatch.setattr(sweep, "sweep_scenes", lambda cfg, store: ([spec], {}))
    monkeypatch.setattr(sweep, "simulate", lambda *a: pytest.fail("a simulation ran"))
    cfg = composed("report", "+sweep=smoke", '+report.sweep.learned.bad=["train.iteratons=5"]',
                   f"dataset.store={store.path}", f"paths.root={tmp_path / 'out'}")
    with pytest.raises(ConfigError, match=r"report.sweep.learned.bad=\['train.iteratons=5'\]: `lfcc train` refuses "
                                          r"it: .*iteratons"):
        sweep.run_sweep(cfg, None)


def test_a_truncated_points_file_is_named_with_how_to_rebuild_it(tmp_path):
    from pipeline.report import sweep

    (tmp_path / "smoke").mkdir()
    (tmp_path / "smoke" / "points.json").write_text('{"sweep": "smoke", "points": [{"kind"')
    with pytest.raises(UserInputError, match=r"smoke/points.json cannot be read as JSON .*: rerun `lfcc report "
                                             r"\+sweep=...` with this sweep \(smoke\)"):
        sweep.render(tmp_path / "smoke")


def test_report_refuses_a_folder_another_run_writes(tmp_path, holder):
    from pipeline.report import stage

    root = tmp_path / "out"
    proc = holder(root / "reports", ".lfcc.lock")
    with pytest.raises(InUseError, match=f"reports folder .*reports is in use by pid {proc.pid}"):
        stage.run(composed("report", f"paths.root={root}", "tracking=off"))
