"""`lfcc report` and its sweeps: overrides checked before the first simulation, unreadable points named, one
report per folder."""
import pytest

from conftest import composed, preset, tiny_store
from pipeline.errors import ConfigError, InUseError, UserInputError
from pipeline.scenes.spec import SceneSpec


@pytest.fixture
def after_an_earlier_command():
    """Hydra's HydraConfig as an earlier in-process `lfcc data ... surface_tension.method=he_2014` left
    it: Hydra keeps a finished app's config until the next app replaces it."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    from pipeline import config
    from pipeline.paths import CONF_DIR

    config.register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        earlier = compose("data", ["+effects=[surface_tension]", "scene.effects.surface_tension.method=he_2014"],
                           return_hydra_config=True)
    HydraConfig.instance().set_config(earlier)
    yield
    HydraConfig.instance().cfg = None


@pytest.mark.parametrize("before", ["a fresh process", "after_an_earlier_command"])
def test_a_misspelt_sweep_override_is_refused_before_the_first_simulation(tmp_path, monkeypatch, request, before):
    from pipeline.report import sweep

    if before != "a fresh process":
        request.getfixturevalue(before)
    store = tiny_store(tmp_path / "s.zarr", 5)
    spec = SceneSpec.from_dict(preset("drop_box"))
    monkeypatch.setattr(sweep, "sweep_scenes", lambda cfg, store: ([spec], {}))
    monkeypatch.setattr(sweep, "simulate", lambda *a: pytest.fail("a simulation ran"))
    cfg = composed("report", "+sweep=smoke", '+report.sweep.learned.bad=["train.iteratons=5"]',
                   f"dataset.store={store.path}", f"paths.root={tmp_path / 'out'}")
    with pytest.raises(ConfigError, match=r"report.sweep.learned.bad=\['train.iteratons=5'\]: `lfcc train` refuses "
                                          r"it: .*iteratons"):
        sweep.run_sweep(cfg, None, tmp_path / "new")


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


def test_a_killed_or_shorter_sweep_rerun_never_leaves_the_last_runs_files_beside_its_points(tmp_path, monkeypatch):
    from pipeline.report import stage, sweep

    reports = tmp_path / "out" / "reports"
    last = reports / "smoke"
    last.mkdir(parents=True)
    for name in ("points.json", "scaling.json", "scaling.png"):  # a last run that measured the scaling too
        (last / name).write_text("last run")

    def killed(cfg, tr, out):
        (out / "points.json").write_text("killed run")
        raise KeyboardInterrupt

    def shorter(cfg, tr, out):
        assert list(out.iterdir()) == []
        (out / "points.json").write_text("this run")

    monkeypatch.setattr(sweep, "render", lambda out: {"accuracy_cost.md": (out / "points.json").read_text()})
    cfg = composed("report", "+sweep=smoke", f"paths.root={tmp_path / 'out'}", "tracking=off")
    monkeypatch.setattr(sweep, "run_sweep", killed)
    with pytest.raises(KeyboardInterrupt):
        stage.run(cfg)
    assert sorted(p.name for p in last.iterdir()) == ["points.json", "scaling.json", "scaling.png"]
    assert (last / "points.json").read_text() == "last run"
    assert sorted(p.name for p in reports.iterdir()) == [".lfcc.lock", "smoke"]
    (reports / ".smoke.new").mkdir()  # a run killed by SIGKILL leaves its fresh folder: never reported
    (reports / ".smoke.new" / "points.json").write_text("killed run")
    stage.run(composed("report", f"paths.root={tmp_path / 'out'}", "tracking=off"))
    assert ".smoke.new" not in (reports / "report.md").read_text()
    monkeypatch.setattr(sweep, "run_sweep", shorter)
    stage.run(cfg)
    assert sorted(p.name for p in last.iterdir()) == ["accuracy_cost.md", "points.json"]
    assert (last / "accuracy_cost.md").read_text() == "this run\n"
    assert sorted(p.name for p in reports.iterdir()) == [".lfcc.lock", "report.md", "smoke"]


def test_a_report_killed_while_writing_its_tables_leaves_no_report_md_and_no_mixed_tables(tmp_path, monkeypatch):
    from pipeline.report import stage

    reports = tmp_path / "reports"
    reports.mkdir()
    for name in ("report.md", "table1.md", "table2.md"):
        (reports / name).write_text("last report")
    written = []

    def killed_after_the_first(path, text, *args, **kwargs):
        if written:
            raise KeyboardInterrupt
        written.append(path)
        path.write_text(text)

    monkeypatch.setattr(stage, "atomic_write_text", killed_after_the_first)
    with pytest.raises(KeyboardInterrupt):
        stage.write(reports, "new report", {"table1.md": "new", "table2.md": "new"})
    assert sorted(p.name for p in reports.iterdir()) == [written[0].name]


def test_a_refused_report_keeps_the_last_report(tmp_path):
    from pipeline.report import stage

    reports = tmp_path / "out" / "reports"
    reports.mkdir(parents=True)
    (reports / "report.md").write_text("last report")
    with pytest.raises(UserInputError, match="no finished `lfcc eval` runs"):
        stage.run(composed("report", f"paths.root={tmp_path / 'out'}", "tracking=off"))
    assert (reports / "report.md").read_text() == "last report"


def test_a_report_without_evaluated_runs_drops_the_last_reports_tables(tmp_path, monkeypatch):
    from pipeline.report import stage, sweep

    reports = tmp_path / "out" / "reports"
    (reports / "smoke").mkdir(parents=True)
    (reports / "smoke" / "points.json").write_text('{"sweep": "smoke", "points": []}')
    for name in ("table1.md", "table1.tex", "table2.md", "table2.tex", "notes.md"):
        (reports / name).write_text("last report")
    monkeypatch.setattr(sweep, "render", lambda out: {"accuracy_cost.md": "points"})
    stage.run(composed("report", f"paths.root={tmp_path / 'out'}", "tracking=off"))
    assert sorted(p.name for p in reports.iterdir()) == [".lfcc.lock", "notes.md", "report.md", "smoke"]
    assert "Tables 1 and 2: no finished `lfcc eval` runs" in (reports / "report.md").read_text()
