"""Shared test helpers: the lfcc command and a private output root per test."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

LFCC = str(Path(sys.executable).with_name("lfcc"))


def run_lfcc(*args: str, root: Path | None = None, timeout: float = 600, env: dict | None = None):
    full_env = {**os.environ, **(env or {})}
    if root is not None:
        full_env["LFCC_ROOT"] = str(root)
    return subprocess.run([LFCC, *args], capture_output=True, text=True, timeout=timeout, env=full_env)


@pytest.fixture
def out_root(tmp_path, monkeypatch):
    root = tmp_path / "lfcc-out"
    monkeypatch.setenv("LFCC_ROOT", str(root))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return root
