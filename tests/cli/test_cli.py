"""The lfcc command: help, versions, and clear errors with their exit codes."""
import pytest

from conftest import run_lfcc
from pipeline.cli import EXIT_CONFIG, STAGES


def test_help_lists_every_stage_with_a_line():
    r = run_lfcc("--help")
    assert r.returncode == 0
    for name, stage in STAGES.items():
        assert f"{name}  " in r.stdout and stage.help[:30] in r.stdout


def test_version_names_lfcc_torch_solver_and_extension():
    r = run_lfcc("--version")
    assert r.returncode == 0
    for key in ("lfcc:", "torch:", "pysplishsplash:", "extension:"):
        assert key in r.stdout
    assert "flags" in r.stdout  # the compiled extension's build info


def test_unknown_stage():
    r = run_lfcc("trian")
    assert r.returncode == EXIT_CONFIG and "unknown stage 'trian'" in r.stderr


def test_stage_help_and_cfg_job(out_root):
    r = run_lfcc("train", "--help")
    assert r.returncode == 0 and "experiment:" in r.stdout and "ablation_no_window" in r.stdout
    r = run_lfcc("train", "+experiment=ablation_no_window", "--cfg", "job")
    assert r.returncode == 0 and "window: none" in r.stdout


@pytest.mark.parametrize("override, expected", [
    ("model.windw=none", "Key 'windw' not in 'ModelConfig'"),
    ("train.iterations=abc", "full_key: train.iterations"),
    ("model.window=square", "choose one of: poly6, none"),
])
def test_bad_config_exits_2_naming_the_key(out_root, override, expected):
    r = run_lfcc("train", override)
    assert r.returncode == EXIT_CONFIG, r.stderr
    assert expected in r.stderr
    assert not (out_root / "runs").exists()  # nothing was started


def test_multirun_through_the_joblib_launcher(out_root):
    r = run_lfcc("scenes", "-m", "dataset=demo", "scene=demo", "dataset.seed=0,1", "hydra/launcher=joblib",
                 "tracking=off")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.count("scene specs in") == 2
    assert (out_root / "runs" / "scenes-multirun").is_dir() and (out_root / "scenes" / "demo" / "index.json").exists()


def test_submitit_slurm_launcher_config_composes(out_root):
    r = run_lfcc("groundtruth", "dataset.parts=2", "hydra/launcher=submitit_slurm", "--cfg", "hydra")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "hydra/launcher: submitit_slurm" in r.stdout and "submitit_folder" in r.stdout


def test_an_effect_that_is_off_is_turned_on_by_its_preset_not_by_a_key_under_null(tmp_path):
    r = run_lfcc("data", "scene.effects.surface_tension.method=he_2014", root=tmp_path)
    assert r.returncode == EXIT_CONFIG and "turn it on first with +effects=surface_tension" in r.stderr
    assert "Traceback" not in r.stderr
    r = run_lfcc("data", "+effects=[surface_tension,drag]", "scene.effects.surface_tension.method=he_2014",
                 "--cfg", "job", root=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    effects = r.stdout[r.stdout.index("effects:"):]
    assert "method: he_2014" in effects and "method: macklin_2014" in effects and "vorticity: null" in effects
