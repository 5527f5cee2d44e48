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
