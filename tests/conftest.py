"""Shared test helpers: the lfcc command and a private output root per test."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

LFCC = str(Path(sys.executable).with_name("lfcc"))


def run_lfcc(*args: str, root: Path | None = None, timeout: float = 600, env: dict | None = None):
    full_env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | (env or {})
    if root is not None:
        full_env["LFCC_ROOT"] = str(root)
    return subprocess.run([LFCC, *args], capture_output=True, text=True, timeout=timeout, env=full_env)


def under_scalar_kernels(module: str, function: str, out: Path):
    """tests/<module>.py's function() run in a subprocess with ATEN_CPU_CAPABILITY=default (the ops' scalar
    kernels), its result saved with torch.save and loaded back (weights_only)."""
    import torch

    script = (f"import sys, torch; sys.path.insert(0, sys.argv[2]); import {module} as m; "
              f"torch.save(m.{function}(), sys.argv[1])")
    env = dict(os.environ, ATEN_CPU_CAPABILITY="default")
    subprocess.run([sys.executable, "-c", script, str(out), os.path.dirname(__file__)], env=env, check=True)
    return torch.load(out, weights_only=True)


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
