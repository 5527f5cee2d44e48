"""Shared test helpers: the lfcc command and a private output root per test."""
from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

LFCC = str(Path(sys.executable).with_name("lfcc"))


def run_lfcc(*args: str, root: Path | None = None, timeout: float = 600, env: dict | None = None,
             in_process: bool = True) -> subprocess.CompletedProcess:
    """`lfcc *args` with LFCC_ROOT=root: in this process (pipeline.cli.main, its output captured) unless a
    real process is what the test needs (signals, locks between processes, another environment)."""
    full_env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | (env or {})
    if root is not None:
        full_env["LFCC_ROOT"] = str(root)
    if in_process and env is None:
        return _run_in_process(list(args), full_env)
    return subprocess.run([LFCC, *args], capture_output=True, text=True, timeout=timeout, env=full_env)


def _run_in_process(args: list[str], env: dict) -> subprocess.CompletedProcess:
    """pipeline.cli.main(args) under env, with what a command changes in its process put back after it:
    the environment, argv, working folder, torch's threads, the root logger, Hydra's and MLflow's state."""
    import logging

    import mlflow
    import torch
    from hydra.core.global_hydra import GlobalHydra

    from pipeline import cli

    saved_env, saved_argv, saved_cwd = dict(os.environ), sys.argv[:], os.getcwd()
    saved_threads, root_logger = torch.get_num_threads(), logging.getLogger()
    saved_handlers, saved_level = root_logger.handlers[:], root_logger.level
    out, err = io.StringIO(), io.StringIO()
    os.environ.clear()
    os.environ.update(env)
    try:
        with _file_descriptor_output(1) as child_out, _file_descriptor_output(2) as child_err, \
                contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = cli.main(args)
            except SystemExit as done:
                code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
    finally:
        while mlflow.active_run() is not None:
            mlflow.end_run()
        GlobalHydra.instance().clear()
        for handler in root_logger.handlers[:]:
            if handler not in saved_handlers:
                handler.close()
        root_logger.handlers[:] = saved_handlers
        root_logger.setLevel(saved_level)
        torch.set_num_threads(saved_threads)
        os.chdir(saved_cwd)
        sys.argv[:] = saved_argv
        os.environ.clear()
        os.environ.update(saved_env)
    return subprocess.CompletedProcess(["lfcc", *args], code, out.getvalue() + child_out.getvalue(),
                                       err.getvalue() + child_err.getvalue())


@contextlib.contextmanager
def _file_descriptor_output(fd: int):
    """What the processes a command starts (launchers, solver workers) write to fd, read back after."""
    import tempfile

    text = io.StringIO()
    with tempfile.TemporaryFile(mode="w+") as captured:
        saved = os.dup(fd)
        os.dup2(captured.fileno(), fd)
        try:
            yield text
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            captured.seek(0)
            text.write(captured.read())


def under_scalar_kernels(test_file: str, function: str, out: Path):
    """The function() of the test module at test_file run in a subprocess with ATEN_CPU_CAPABILITY=default
    (the ops' scalar kernels), its result saved with torch.save and loaded back (weights_only)."""
    import torch

    module = Path(test_file)
    script = (f"import sys, torch; sys.path[:0] = sys.argv[2:]; import {module.stem} as m; "
              f"torch.save(m.{function}(), sys.argv[1])")
    env = dict(os.environ, ATEN_CPU_CAPABILITY="default")
    subprocess.run([sys.executable, "-c", script, str(out), str(module.parent), os.path.dirname(__file__)], env=env,
                   check=True)
    return torch.load(out, weights_only=True)


def tiny_checkpoint(root: Path, name: str = "default") -> Path:
    """The last checkpoint of training run `name` on the tiny store under root."""
    return root / "checkpoints" / "tiny-v1" / name / "last.pt"


class SilentBar:
    """Stands in for the tqdm bar the ground-truth worker updates."""
    total = n = 0

    def refresh(self):
        pass


def read_array(store, scene_id: str, name: str):
    """A whole array of a store's scene, unchecked (the tests look at what was written)."""
    return store.open_scene(scene_id)[name][...]


@pytest.fixture(autouse=True)
def outside_any_hydra_app():
    """Each test starts outside a Hydra app, as a user's command does: code that composes inside the
    running app when there is one (report/sweep.py) must not find one a failed earlier test left behind."""
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    yield
    GlobalHydra.instance().clear()


@pytest.fixture
def out_root(tmp_path, monkeypatch):
    root = tmp_path / "lfcc-out"
    monkeypatch.setenv("LFCC_ROOT", str(root))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return root


TINY = ["dataset=demo", "scene=demo", "dataset.num_train=2", "dataset.num_valid=1", "dataset.num_test=1",
        "dataset.duration=0.2", "scene.scale=[0.3,0.35]", "scene.containers=[box,box_small,cylinder]"]


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """A tiny store built once by the real command (`lfcc data`, the real solver): (root, Store)."""
    from pipeline.store.zarr_store import Store

    root = tmp_path_factory.mktemp("data") / "out"
    r = run_lfcc("data", *TINY, root=root, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return root, Store(root / "dataset" / "demo-v1.zarr")


@pytest.fixture(scope="session")
def evaluated(tiny_data, tmp_path_factory):
    """A model trained for 2 iterations on the tiny store and evaluated by `lfcc eval`: (root, store)."""
    _, store = tiny_data
    root = tmp_path_factory.mktemp("evaluated") / "out"
    common = [f"dataset.store={store.path}", "dataset.name=tiny"]
    r = run_lfcc("train", *common, "train.iterations=2", "train.batch_size=1", "train.shuffle_buffer=4",
                 "train.validate_every=100", root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    r = run_lfcc("eval", *common, "eval.timing_repeats=2", root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    return root, store, r.stdout


def composed(name: str, *overrides: str):
    """The primary config `name` with overrides, composed as `lfcc <stage>` would (not yet validated)."""
    from hydra import compose, initialize_config_dir

    from pipeline import config
    from pipeline.paths import CONF_DIR

    config.register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


ESCAPE = "../../../../victim"  # from <tmp>/out/dataset/x.zarr/scenes/ up to <tmp>/victim


@pytest.fixture
def victim(tmp_path):
    """A folder beside the output root that nothing may touch."""
    v = tmp_path / "victim"
    v.mkdir()
    (v / "keep.txt").write_text("precious")
    return v


def assert_intact(victim: Path) -> None:
    assert sorted(p.name for p in victim.iterdir()) == ["keep.txt"]
    assert (victim / "keep.txt").read_text() == "precious"


def demo_spec(**changes) -> dict:
    """A sampled demo scene spec as a dict, with changes."""
    import json

    from pipeline.scenes import sampling

    cfg = composed("data", "dataset=demo", "scene=demo", "scene.containers=[box]", "scene.bodies=[1,1]",
                   "scene.scale=[0.3,0.3]")
    sid, split, seed, visc = sampling.dataset_plan(cfg.dataset)[0]
    d = json.loads(sampling.sample_scene(cfg.scene, sid, split, seed, 0.1, 50, visc).to_json())
    return d | changes


def preset(name: str) -> dict:
    """A rollout preset as a dict, its mesh paths made absolute (as SceneSpec.load does)."""
    import json

    from pipeline.rollout.run import PRESETS

    d = json.loads((PRESETS / f"{name}.json").read_text())
    for o in d.get("obstacles", []):
        o["mesh"] = str(PRESETS / o["mesh"])
    return d


def tiny_arrays(frames: int, n: int = 4, rng=None) -> dict:
    """A scene's arrays: n particles at random in a unit box at rest, a 3-point boundary."""
    import numpy as np

    rng = np.random.default_rng(0) if rng is None else rng
    pos = rng.uniform(-0.5, 0.5, (frames, n, 3)).astype(np.float32) + np.float32([0, 1, 0])
    return {"positions": pos, "velocities": np.zeros_like(pos), "density": np.full((frames, n), 1000, np.float32),
            "boundary_points": np.zeros((3, 3), np.float32), "boundary_normals": np.ones((3, 3), np.float32)}


def tiny_store(path: Path, frames: int, scene_ids=("viscous-0",), split="test"):
    """A store of tiny_arrays scenes written directly (no solver)."""
    import numpy as np

    from pipeline.store.zarr_store import Store

    rng = np.random.default_rng(0)
    store = Store(path).create("tiny", 1)
    for sid in scene_ids:
        store.write_scene(sid, split, tiny_arrays(frames, rng=rng),
                          {"fps": 50, "gravity": [0, -9.81, 0], "spec": {"particle_radius": 0.025}}, 16)
    return store


def store_copy(store, dst: Path):
    """A copy of store at dst (without its lock file)."""
    import shutil

    from pipeline.store.zarr_store import Store

    shutil.copytree(store.path, dst, ignore=shutil.ignore_patterns(".lfcc.lock"))
    return Store(dst)


def train_args(store_path, *extra) -> list[str]:
    """`lfcc train` on a store as the tiny run `default`, untracked."""
    return ["train", f"dataset.store={store_path}", "dataset.name=tiny", "train.batch_size=1",
            "train.shuffle_buffer=4", "train.validate_every=100", "tracking=off", *extra]


HOLD = """import sys, time
from pathlib import Path
from pipeline import locks
with locks.exclusive(Path(sys.argv[1]), "test", name=sys.argv[2]):
    print("held", flush=True)
    time.sleep(300)
"""


def hold_lock(folder: Path, name: str = ".lfcc.lock") -> subprocess.Popen:
    """Another process holding folder's lock (the file `name` in it), as a running stage would."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), name], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def kill(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait()


@pytest.fixture
def holder():
    """hold_lock, the holders killed when the test ends."""
    procs = []

    def hold(folder: Path, name: str = ".lfcc.lock") -> subprocess.Popen:
        procs.append(hold_lock(folder, name))
        return procs[-1]

    yield hold
    for proc in procs:
        kill(proc)
