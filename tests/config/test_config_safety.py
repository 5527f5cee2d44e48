"""Config values that are not finite, out of range, or names that climb out: refused naming the key."""
import pytest

from conftest import composed, run_lfcc
from pipeline import config
from pipeline.errors import ConfigError


@pytest.mark.parametrize("override", ["dataset.name=../../x", "tracking.run_name=../x", "dataset.name=a/b"])
def test_config_names_that_climb_out_are_config_errors(override):
    with pytest.raises(config.ConfigError, match=r"(dataset\.name|tracking\.run_name) .* not a safe name"):
        config.validate(composed("train", override))


@pytest.mark.parametrize("primary, override, key", [
    ("data", "dataset.duration=inf", "dataset.duration"),
    ("data", "dataset.duration=nan", "dataset.duration"),
    ("train", "train.lr=nan", "train.lr"),
    ("data", "scene.scale=[0.5,inf]", "scene.scale"),
    ("data", "solver.dt=inf", "solver.dt"),
    ("data", "solver.max_energy_gain=nan", "solver.max_energy_gain"),
    ("data", "solver.max_outside_fraction=2", "solver.max_outside_fraction"),
    ("eval", "eval.horizons=[0,5]", "eval.horizons"),
    ("eval", "eval.horizons=[-1]", "eval.horizons"),
])
def test_non_finite_and_out_of_range_values_name_the_key(primary, override, key):
    with pytest.raises(config.ConfigError, match=key.replace(".", r"\.")):
        config.validate(composed(primary, override))


def test_data_refuses_a_duration_too_short_for_training(tmp_path):
    r = run_lfcc("data", "dataset=demo", "dataset.duration=0.02", "tracking=off", root=tmp_path / "out")
    assert r.returncode == 2 and "dataset.duration=0.02" in r.stderr and "3 a training clip needs" in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["[nan]", "[inf]", "[0.01,-inf]", "[-0.1]"])
def test_rollout_viscosity_must_be_finite_and_non_negative(value):
    with pytest.raises(ConfigError, match="rollout.viscosity=.* must be a finite number >= 0"):
        config.validate(composed("rollout", f"rollout.viscosity={value}"))


def test_a_suite_name_that_climbs_out_is_refused():
    with pytest.raises(ConfigError, match="rollout.suite.name '../../../escaped' is not a safe name"):
        config.validate(composed("rollout", "+suite=smoke", "rollout.suite.name=../../../escaped"))


@pytest.mark.parametrize("key", ["sizes", "scale_sizes"])
def test_bench_sizes_are_bounded(key):
    with pytest.raises(ConfigError, match=rf"bench.{key}=\[2000000000\]: \[2000000000\] above the limit of 1000000 "
                                          r"particles \(bench.max_particles\)"):
        config.validate(composed("bench", f"bench.{key}=[2000000000]"))
    config.validate(composed("bench", f"bench.{key}=[2000000000]", "bench.max_particles=2000000000"))
