"""Every config in conf/ composes and validates; bad values are rejected before any work."""
import inspect
import re
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pipeline import config
from pipeline.dotted import flatten
from pipeline.errors import ConfigError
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


# each experiment: the presets it picks, and exactly the keys it changes beyond them
EXPERIMENTS = {
    "default": ([], {"tracking.run_name": "default"}),
    "ablation_no_window": ([], {"model.window": "none", "tracking.run_name": "ablation_no_window"}),
    "ablation_no_interpolation": ([], {"model.interpolation": "nearest",
                                       "tracking.run_name": "ablation_no_interpolation"}),
    "ablation_naive_loss": ([], {"train.naive_loss": True, "train.loss_gamma": 1.0,
                                 "tracking.run_name": "ablation_naive_loss"}),
    "pcnn": (["model=pcnn"], {"tracking.run_name": "pcnn"}),
    "viscosity": (["dataset=viscosity"], {"model.use_viscosity": True, "tracking.run_name": "viscosity"}),
    "paper": (["dataset=paper", "train=paper"], {"train.device": "cuda", "tracking.run_name": "paper"}),
    "demo": (["dataset=demo", "train=demo"], {"tracking.run_name": "demo"}),
    "paper_cpu": (["dataset=paper_cpu"], {"train.iterations": 3600, "train.validate_every": 300,
                                          "tracking.run_name": "paper_cpu"}),
    "paper_cpu_rest": (["dataset=paper_cpu_rest"], {"train.iterations": 3600, "train.validate_every": 300,
                                                    "train.input_noise": 0.0005, "tracking.run_name": "paper_cpu_rest"}),
    "paper_cpu_rest_long": (["dataset=paper_cpu_rest"], {
        "train.iterations": 5400, "train.validate_every": 300, "train.input_noise": 0.0005,
        "tracking.run_name": "paper_cpu_rest_long"}),
    "paper_cpu_rest_h3": (["dataset=paper_cpu_rest"], {
        "train.iterations": 3600, "train.validate_every": 300, "train.input_noise": 0.0005, "train.horizon": 3,
        "tracking.run_name": "paper_cpu_rest_h3"}),
    "paper_cpu_substeps": (["dataset=paper_cpu_200hz"], {
        "train.iterations": 3600, "train.validate_every": 300, "model.time_step_input": True,
        "train.frame_strides": [1, 2, 4], "tracking.run_name": "paper_cpu_substeps"}),
    "viscosity_small": (["dataset=viscosity_small", "train=paper"], {
        "model.use_viscosity": True, "train.iterations": 5000, "train.batch_size": 2, "train.checkpoint_every": 500,
        "train.validate_every": 500, "train.shuffle_buffer": 256, "tracking.run_name": "viscosity_small"}),
}


def changed(cfg, base) -> dict:
    new, old = (flatten(OmegaConf.to_container(c)) for c in (cfg, base))
    return {k: v for k, v in new.items() if old.get(k, object()) != v}


def test_the_experiments_are_those_listed():
    assert sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml")) == sorted(EXPERIMENTS)


@pytest.mark.parametrize("experiment", sorted(EXPERIMENTS))
@pytest.mark.parametrize("primary", ["train", "eval"])
def test_every_experiment_changes_exactly_its_keys(primary, experiment):
    presets, keys = EXPERIMENTS[experiment]
    cfg = composed(primary, [f"+experiment={experiment}"])
    config.validate(cfg)
    assert changed(cfg, composed(primary, presets)) == keys


def test_the_model_presets_differ_only_in_the_name():
    assert changed(composed("train", ["model=pcnn"]), composed("train")) == {"model.name": "pcnn"}


SCHEMA_OF = {"bench": config.BenchConfig, "dataset": config.DatasetConfig, "eval": config.EvalConfig,
             "estimate": config.EstimateConfig,
             "paths": config.PathsConfig, "rollout": config.RolloutConfig, "scene": config.SceneConfig,
             "solver": config.SolverConfig, "tracking": config.TrackingConfig, "train": config.TrainConfig,
             "model": config.ModelConfig}
DEFAULT_OPTION = {"model": "cconv", "train": "paper"}  # the rest: default.yaml


def test_every_group_has_a_schema():
    assert set(GROUPS) == set(SCHEMA_OF)


@pytest.mark.parametrize("group", sorted(SCHEMA_OF))
def test_each_groups_default_is_its_schema(group):
    """Defaults live in pipeline/config/ only: a group's default option sets no key, so the composed
    group is the dataclass's defaults."""
    option = DEFAULT_OPTION.get(group, "default")
    assert not OmegaConf.load(CONF_DIR / group / f"{option}.yaml"), f"conf/{group}/{option}.yaml sets keys"
    primary = next(n for n in PRIMARY if group in config.SCHEMAS[n].__dataclass_fields__)
    cfg = composed(primary, [f"{group}={option}"])
    assert OmegaConf.to_container(cfg[group]) == OmegaConf.to_container(OmegaConf.structured(SCHEMA_OF[group]))


def test_model_config_builds_the_convolution_options_with_their_defaults_and_checks():
    """ModelConfig's convolution keys are ConvOptions' fields: its defaults, its checks under model.* names."""
    from pipeline.ops import ContinuousConv, ConvOptions

    assert config.ModelConfig().conv_options() == ConvOptions()
    assert config.ModelConfig(kernel_size=[3, 4, 5], window="none").conv_options() == ConvOptions((3, 4, 5), window="none")
    signature = inspect.signature(ContinuousConv).parameters
    options = asdict(ConvOptions())
    assert all(signature[k].default == v for k, v in options.items() if k != "kernel_size")
    assert tuple(signature["kernel_size"].default) == ConvOptions().kernel_size
    for bad, key in (({"interpolation": "cubic"}, "model.interpolation='cubic'"),
                     ({"kernel_size": [4, 4]}, "model.kernel_size=[4, 4]"), ({"window": "gauss"}, "model.window")):
        with pytest.raises(ConfigError, match=re.escape(key)):
            config.ModelConfig(**bad)


def test_config_imports_no_torch():
    """Scene sampling, the solver's workers and `lfcc --help` load the config; torch costs them seconds."""
    code = "import sys, pipeline.config; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_name_lists_are_the_implementations():
    from pipeline.groundtruth import effects, splishsplash
    from pipeline.scenes import containers, shapes

    assert config.CONTAINERS == tuple(containers.CONTAINERS) and config.SHAPES == shapes.SHAPES
    assert config.BOUNDARY_METHODS == tuple(splishsplash.BOUNDARY_METHODS)
    assert config.EFFECT_METHODS == {e: tuple(m) for e, (_, m, _) in effects.EFFECTS.items()}
    assert config.SceneConfig().containers == list(containers.CONTAINERS)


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
    ("train.num_workers=-1", "train.num_workers"),
    ("train.lr_schedule=linear", "train.lr_schedule"),
    ("train.validate_clips=0", "train.validate_clips"),
    ("bench.loader_batches=[0]", "bench.loader_batches"),
    ("bench.loader_workers=[2,-1]", "bench.loader_workers"),
])
def test_out_of_range_values_name_the_key(override, key):
    primary = {"model": "train", "train": "train", "bench": "bench"}.get(key.split(".")[0], "data")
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


def test_eval_has_its_own_device_key_defaulting_to_the_training_device():
    assert config.validate(composed("eval", ["train.device=cuda"])).eval.device == "cuda"
    assert config.validate(composed("eval", ["train.device=cuda", "eval.device=cpu"])).eval.device == "cpu"


def test_rollout_has_its_own_device_key_defaulting_to_the_training_device():
    assert config.validate(composed("rollout", ["train.device=cuda"])).rollout.device == "cuda"
    assert config.validate(composed("rollout", ["train.device=cuda", "rollout.device=cpu"])).rollout.device == "cpu"


def test_a_stored_config_is_read_under_todays_key_names():
    """Checkpoints store their config: one written before a rename reads as if written today."""
    from pipeline.config.renamed import ADDED, RENAMED, current_names

    today = flatten(OmegaConf.to_container(OmegaConf.structured(config.TrainStageConfig)))
    assert set(RENAMED.values()) <= set(today) and not set(RENAMED) & set(today)  # every entry maps old to today's
    assert set(ADDED) <= set(today)
    stored = OmegaConf.to_yaml({"train": {"lr": 0.01, "validate_windows": 7}, "model": {"window": "none"}})
    assert OmegaConf.create(current_names(stored)) == {
        "train": {"lr": 0.01, "validate_clips": 7, "horizon": 2, "input_noise": 0.0},
        "model": {"window": "none", "conv": "cconv"}}
    assert current_names({"track": {"x": 1}}) == {"track": {"x": 1}}  # no group of ADDED's: nothing added
    written_today = OmegaConf.to_yaml({"train": {"validate_clips": 7, "horizon": 3, "input_noise": 0.1},
                                       "model": {"conv": "antisymmetric"}})
    assert current_names(written_today) is written_today


def test_a_run_checkpointed_before_a_key_was_added_resumes_unchanged():
    """A checkpoint older than model.conv / train.horizon / train.input_noise resumes under the defaults
    without train.resume=changed: those defaults are how it ran."""
    from pipeline.config.renamed import ADDED, current_names
    from pipeline.train.loop import changed_keys

    cfg = composed("train")
    stored = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    for key in ADDED:
        group, _, name = key.rpartition(".")
        OmegaConf.select(stored, group).pop(name)
    assert changed_keys(OmegaConf.to_yaml(stored), cfg)  # read raw, the added keys look changed
    assert changed_keys(current_names(OmegaConf.to_yaml(stored)), cfg) == []
