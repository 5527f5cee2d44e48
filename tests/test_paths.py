"""Names that become paths, deletion only inside the root, atomic writes and the fresh-folder swap
(pipeline/paths.py)."""
import os

import pytest

from conftest import assert_intact
from pipeline.errors import UserInputError
from pipeline.paths import atomic_write_text, rmtree_inside, safe_name


@pytest.mark.parametrize("name", ["../x", "a/b", "..", ".hidden", "", "a..b", "x" * 129, "-rf", "a b", None, 7])
def test_unsafe_names_are_refused_naming_the_field(name):
    with pytest.raises(UserInputError, match="scene id .* not a safe name.*pattern"):
        safe_name("scene id", name)


def test_safe_names_pass_unchanged():
    for name in ("demo-train-00000", "ablation_no_window", "default-v1", "run.2", "x" * 128):
        assert safe_name("run name", name) == name


def test_rmtree_only_inside_the_root(tmp_path, victim):
    root = tmp_path / "out"
    (root / "inner").mkdir(parents=True)
    (root / "link").symlink_to(victim)
    for outside in (victim, root / "inner" / ".." / ".." / "victim", root / "link", root):
        with pytest.raises(UserInputError, match="refusing to delete"):
            rmtree_inside(outside, root)
    assert_intact(victim)
    rmtree_inside(root / "inner", root)
    assert not (root / "inner").exists()


def test_atomic_writes_get_the_mode_any_new_file_gets(tmp_path):
    """0666 less the umask (0644 under the usual 022), as zarr's files; mkstemp alone gives 0600."""
    mask = os.umask(0)
    os.umask(mask)
    path = tmp_path / "manifest.json"
    atomic_write_text(path, "{}")
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask != 0o600


def test_a_failed_run_leaves_the_last_output_as_it_was_and_a_killed_ones_is_cleared(tmp_path):
    from pipeline.paths import fresh_folder

    final = tmp_path / "out" / "scene"
    final.mkdir(parents=True)
    (final / "summary.json").write_text("last run")
    (final.with_name(".scene.new") / "ply").mkdir(parents=True)  # a killed run's frames
    with pytest.raises(RuntimeError), fresh_folder(final, tmp_path / "out") as new:
        assert list(new.iterdir()) == []  # the killed run's frames are gone
        (new / "frame_00000.ply").write_text("partial")
        raise RuntimeError("the run failed")
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["scene"]
    assert [p.name for p in final.iterdir()] == ["summary.json"] and (final / "summary.json").read_text() == "last run"
    with fresh_folder(final, tmp_path / "out") as new:
        (new / "summary.json").write_text("this run")
    assert [p.name for p in final.iterdir()] == ["summary.json"] and (final / "summary.json").read_text() == "this run"
