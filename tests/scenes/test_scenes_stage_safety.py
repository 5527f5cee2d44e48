"""`lfcc scenes` on bad settings: exit 2 naming the key, quickly, nothing written."""
from conftest import assert_intact, run_lfcc


def test_data_with_a_climbing_dataset_name_writes_nothing(tmp_path, victim):
    root = tmp_path / "out"
    r = run_lfcc("scenes", "dataset=demo", "scene=demo", "dataset.name=../../victim", "tracking=off", root=root)
    assert r.returncode == 2 and "dataset.name '../../victim' is not a safe name" in r.stderr
    assert_intact(victim)
    assert not root.exists()


def test_scenes_with_huge_scales_exit_2_quickly(tmp_path):
    r = run_lfcc("scenes", "dataset=demo", "scene.scale=[20,30]", "tracking=off", root=tmp_path / "out", timeout=120)
    assert r.returncode == 2 and "lower scene.scale" in r.stderr and "Traceback" not in r.stderr


def test_a_truncated_scene_index_is_named_with_how_to_rebuild_it(tmp_path):
    root = tmp_path / "out"
    (root / "scenes" / "demo").mkdir(parents=True)
    (root / "scenes" / "demo" / "index.json").write_text('{"dataset": "demo", "scenes": [')
    r = run_lfcc("groundtruth", "dataset=demo", "scene=demo", "tracking=off", root=root)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "index.json cannot be read as JSON" in r.stderr and "rerun `lfcc scenes`" in r.stderr
