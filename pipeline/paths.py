"""The output root and its stable sub-folders: the one place that knows the layout."""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


@dataclass(frozen=True)
class Paths:
    root: Path
    scenes: Path
    groundtruth: Path
    dataset: Path
    checkpoints: Path
    eval: Path
    reports: Path
    mlruns: Path
    runs: Path

    @classmethod
    def from_config(cls, paths_cfg) -> "Paths":
        return cls(**{k: Path(getattr(paths_cfg, k)).expanduser().absolute() for k in cls.__dataclass_fields__})


def atomic_write_text(path: Path, text: str, mode: int | None = None) -> None:
    """Write through a temporary file in the same folder and rename: readers never see half a file.

    The file is private (0600) unless `mode` says otherwise (0o644 for files meant to be shared)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def model_dir(cfg, run_name: str | None = None) -> Path:
    """Where `lfcc train` keeps a run's checkpoints: <checkpoints>/<dataset>-v<version>/<run name or default>."""
    name = run_name or cfg.tracking.run_name or "default"
    return Paths.from_config(cfg.paths).checkpoints / f"{cfg.dataset.name}-v{cfg.dataset.version}" / name
