"""Every config in conf/ composes and validates; bad values are rejected before any work."""
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from pipeline import config
from pipeline.cli import STAGES
from pipeline.paths import CONF_DIR

config.register()
PRIMARY = sorted({s.config for s in STAGES.values()})
ADD_ONS = ("experiment", "sweep", "suite", "effects")  # groups added with +group=option, composed below
GROUPS = sorted(p.name for p in CONF_DIR.iterdir() if p.is_dir() and p.name not in ADD_ONS)


def composed(name, overrides=()):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def test_every_yaml_belongs_to_a_stage_or_group():
    top = {p.stem for p in CONF_DIR.glob("*.yaml")} - {"common"}
    assert top == set(PRIMARY)


@pytest.mark.parametrize("name", PRIMARY)
def test_primary_configs_compose_and_validate(name):
    cfg = config.validate(composed(name))
    assert isinstance(cfg, config.SCHEMAS[name])


def group_options():
    for group in GROUPS:
        for option in sorted((CONF_DIR / group).glob("*.yaml")):
            users = [n for n in PRIMARY if group in config.SCHEMAS[n].__dataclass_fields__]
            yield pytest.param(users[0], group, option.stem, id=f"{group}={option.stem}")


@pytest.mark.parametrize("primary, group, option", list(group_options()))
def test_every_group_option_composes(primary, group, option):
    config.validate(composed(primary, [f"{group}={option}"]))


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml")))
@pytest.mark.parametrize("primary", ["train", "eval"])
def test_every_experiment_composes(primary, experiment):
    cfg = config.validate(composed(primary, [f"+experiment={experiment}"]))
    assert cfg.model.name in ("cconv", "pcnn")


def test_experiment_overrides_land():
    assert composed("train", ["+experiment=ablation_no_window"]).model.window == "none"
    assert composed("train", ["+experiment=ablation_no_interpolation"]).model.interpolation == "nearest"
    naive = composed("train", ["+experiment=ablation_naive_loss"]).train
    assert naive.naive_loss and naive.loss_gamma == 1.0
    assert composed("train", ["+experiment=pcnn"]).model.name == "pcnn"


def test_paths_follow_the_root_and_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("LFCC_ROOT", str(tmp_path))
    cfg = composed("data")
    assert Path(cfg.paths.dataset) == tmp_path / "dataset"
    assert Path(cfg.dataset.store) == tmp_path / "dataset" / "default-v1.zarr"


@pytest.mark.parametrize("override, key", [
    ("model.window=square", "model.window"),
    ("solver.boundary=magic", "solver.boundary"),
    ("scene.bodies=[3,1]", "scene.bodies"),
    ("dataset.duration=-1", "dataset.duration"),
    ("dataset.export_walls=some", "dataset.export_walls"),
    ("+model.colour=red", "model.colour"),
])
def test_out_of_range_values_name_the_key(override, key):
    primary = "train" if override.lstrip("+").startswith("model") else "data"
    with pytest.raises(config.ConfigError, match=key.replace(".", "\\.")):
        config.validate(composed(primary, [override]))


@pytest.mark.parametrize("effect", sorted(p.stem for p in (CONF_DIR / "effects").glob("*.yaml")))
def test_every_effect_preset_turns_its_effect_on(effect):
    cfg = config.validate(composed("data", [f"+effects={effect}"]))
    on = {name for name in ("viscosity", "surface_tension", "vorticity", "drag") if getattr(cfg.scene.effects, name)}
    assert on == {"viscosity", effect}


@pytest.mark.parametrize("sweep", sorted(p.stem for p in (CONF_DIR / "sweep").glob("*.yaml")))
def test_every_sweep_composes(sweep):
    cfg = config.validate(composed("report", [f"+sweep={sweep}"]))
    assert cfg.report.sweep.learned and cfg.report.sweep.solver


def test_sweep_points_can_be_added_and_bad_solver_keys_are_named():
    cfg = composed("report", ["+sweep=smoke", '+report.sweep.learned.wide=["model.channels=[64,64,64,3]"]',
                              "+report.sweep.solver.tight={max_error:0.01}"])
    assert set(cfg.report.sweep.learned) == {"tiny", "wide"} and set(cfg.report.sweep.solver) == {"dataset", "loose",
                                                                                                   "tight"}
    with pytest.raises(config.ConfigError, match="report.sweep.solver.bad.*max_eror"):
        config.validate(composed("report", ["+sweep=smoke", "+report.sweep.solver.bad={max_eror:1}"]))
    with pytest.raises(config.ConfigError, match="solver.dt"):
        config.validate(composed("report", ["+sweep=smoke", "+report.sweep.solver.bad={dt:-1}"]))


def test_demo_trains_the_default_model_and_the_three_ablations():
    assert composed("demo").experiments == ["default", "ablation_no_window", "ablation_no_interpolation",
                                            "ablation_naive_loss"]
    assert composed("demo", ["+experiment=ablation_no_window"]).train.iterations == 300  # demo's train preset kept


@pytest.mark.parametrize("suite", sorted(p.stem for p in (CONF_DIR / "suite").glob("*.yaml")))
def test_every_suite_composes_and_gives_each_threshold_a_reason(suite):
    cfg = config.validate(composed("rollout", [f"+suite={suite}"]))
    assert cfg.rollout.suite.scenes and set(cfg.rollout.suite.at_rest) <= set(cfg.rollout.suite.scenes)
    assert cfg.rollout.suite.thresholds and all(t.reason for t in cfg.rollout.suite.thresholds.values())


def test_rollout_keys_are_checked():
    with pytest.raises(config.ConfigError, match="rollout.export"):
        config.validate(composed("rollout", ["rollout.export=[obj]"]))
    with pytest.raises(config.ConfigError, match="rollout.domain_box"):
        config.validate(composed("rollout", ["rollout.domain_box=[[0.0,0.0,0.0],[1.0,-1.0,1.0]]"]))
    with pytest.raises(config.ConfigError, match="rollout.suite.thresholds"):
        config.SuiteConfig(scenes=["rest_in_box"], thresholds={"speed": config.Threshold(1.0, "a misspelled check")})
    with pytest.raises(config.ConfigError, match="rollout.suite.at_rest"):
        config.validate(composed("rollout", ["+suite=smoke", "rollout.suite.at_rest=[thin_sheet]"]))
    loose = config.validate(composed("rollout", ["+suite=smoke", "rollout.suite.thresholds.left_total.value=0.05"]))
    assert loose.rollout.suite.thresholds["left_total"].value == 0.05
