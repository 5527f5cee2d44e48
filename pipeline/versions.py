"""Versions of lfcc and what it runs on, for `lfcc --version` and every tracked run."""
from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path


def _dist_version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


@functools.cache
def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=5)
        commit = out.stdout.strip() if out.returncode == 0 else "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).parent,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return commit + ("-dirty" if dirty and commit != "unknown" else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def extension_build() -> str:
    from pipeline.ops import _ext

    try:
        return _ext.build_info()
    except _ext.ExtensionMissingError:
        return "not built (run `make setup`)"


def versions() -> dict[str, str]:
    import torch

    return {
        "lfcc": _dist_version("lfcc"),
        "git_commit": git_commit(),
        "torch": torch.__version__,
        "pysplishsplash": _dist_version("pysplishsplash"),
        "extension": extension_build(),
    }
