"""The output root and its layout: the sub-folders (Paths) and the folders of the stages' outputs (scenes_dir,
job_dir, model_dir, eval_dir, rollout_dir); safe names, the one atomic write and folder swap, reading back JSON
and the one folder deletion."""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from pipeline.errors import DiskFull, UserInputError

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
# what a name from data or config may be when it becomes one path component (a scene id, a run name, ...)
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def safe_name(kind: str, value, error: type[UserInputError] = UserInputError) -> str:
    """`value` if it is safe as one folder or file name, else `error` naming `kind` and the allowed pattern.

    Names in specs, stores, checkpoints and configs become paths; a `..` or `/` in one would
    write or delete outside the output root.
    """
    if not (isinstance(value, str) and SAFE_NAME.fullmatch(value) and ".." not in value):
        raise error(f"{kind} {value!r} is not a safe name: use 1-128 letters, digits, '.', '_' or '-', "
                    f"starting with a letter or digit, without '..' (pattern {SAFE_NAME.pattern})")
    return value


def rmtree_inside(path: Path, root: Path) -> None:
    """shutil.rmtree(path), refused unless `path` lies strictly inside `root` (after resolving links)."""
    target, base = Path(path).resolve(), Path(root).resolve()
    if target == base or not target.is_relative_to(base):
        raise UserInputError(f"refusing to delete {path}: it is not inside {root}")
    if target.exists():
        shutil.rmtree(target)


@dataclass(frozen=True)
class Paths:
    root: Path
    scenes: Path
    groundtruth: Path
    dataset: Path
    checkpoints: Path
    eval: Path
    reports: Path
    rollouts: Path
    estimates: Path
    mlruns: Path
    runs: Path

    @classmethod
    def from_config(cls, paths_cfg) -> "Paths":
        return cls(**{k: Path(getattr(paths_cfg, k)).expanduser().absolute() for k in cls.__dataclass_fields__})


def ensure_root(root: Path) -> None:
    """Create the output root (if needed) and check it takes files: one clear error (DiskFull for a full disk),
    before any work."""
    root = Path(root).expanduser()
    try:
        root.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=root).close()
    except OSError as err:
        if err.errno in DiskFull.ERRNOS:
            raise DiskFull(root) from None
        what = ("is not a folder (it or a folder above it is a file)"
                if isinstance(err, (FileExistsError, NotADirectoryError))
                else f"cannot be created or written ({err.strerror or err})")
        raise UserInputError(f"output root {root} {what}: set paths.root (or LFCC_ROOT) to a writable folder") \
            from None


def _umask() -> int:
    mask = os.umask(0)  # the only way to read it; set straight back
    os.umask(mask)
    return mask


_UMASK = _umask()


def atomic_write_text(path: Path, text: str, mode: int | None = None) -> None:
    """`text` into `path` through atomic_file: readers never see half a file."""
    with atomic_file(path, mode) as tmp:
        tmp.write_text(text)


def read_json(path: Path, rebuild: str):
    """A JSON file lfcc wrote and reads back; UserInputError naming it and how to rebuild it (`rebuild`) if it is
    missing, truncated or not JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise UserInputError(f"{path} cannot be read as JSON ({type(err).__name__}: {err}): {rebuild}") from None


def scenes_dir(cfg) -> Path:
    """Where `lfcc scenes` writes a data set's specs and index.json: <scenes>/<dataset>."""
    return Paths.from_config(cfg.paths).scenes / cfg.dataset.name


def job_dir(cfg, scene_id: str) -> Path:
    """A scene's ground-truth job folder: <groundtruth>/<dataset>/<scene id>."""
    return Paths.from_config(cfg.paths).groundtruth / cfg.dataset.name / safe_name("scene id", scene_id)


def eval_dir(cfg, dataset_label: str, model_label: str, split: str) -> Path:
    """Where `lfcc eval` writes a model's results on a split: <eval>/<name>-v<version>/<model>/<split>."""
    return Paths.from_config(cfg.paths).eval / dataset_label / model_label / split


def rollout_dir(cfg, model_label: str, name: str) -> Path:
    """Where `lfcc rollout` writes a model's run on a scene (or suite): <rollouts>/<model>/<name>."""
    return Paths.from_config(cfg.paths).rollouts / model_label / name


def model_dir(cfg, run_name: str | None = None) -> Path:
    """Where `lfcc train` keeps a run's checkpoints: <checkpoints>/<dataset>-v<version>/<run name or default>."""
    name = run_name or cfg.tracking.run_name or "default"
    return Paths.from_config(cfg.paths).checkpoints / f"{cfg.dataset.name}-v{cfg.dataset.version}" / name


@contextlib.contextmanager
def atomic_file(path: Path, mode: int | None = None) -> Iterator[Path]:
    """The one atomic write: a temporary path beside `path` (same suffix) for any writer (text, numpy, torch,
    h5py, a figure); when the block ends the file is flushed to disk and renamed onto `path`, so readers
    never see half a file and a crash leaves the old one. It gets the mode any new file gets (0644 under
    the usual umask) unless `mode` says otherwise; on an error the temporary file is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK if mode is None else mode)  # mkstemp makes 0600
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2); False where the system or file system cannot."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is None:
        return False
    at_cwd = -100
    return renameat2(at_cwd, os.fsencode(a), at_cwd, os.fsencode(b), _RENAME_EXCHANGE) == 0


def swap_in(new: Path, final: Path, root: Path) -> None:
    """Make the folder `new` the one at `final` (both inside `root`); a rewrite exchanges the two, so `final`
    exists throughout and readers find the old version or the new one, never a mix or nothing."""
    if not final.exists():
        os.replace(new, final)
    elif _exchange(new, final):
        rmtree_inside(new, root)  # now the old version
    else:  # no atomic exchange here: the old version is moved aside just before the new one lands
        old = new.with_name(f"{new.name}.old")
        os.replace(final, old)
        os.replace(new, final)
        rmtree_inside(old, root)


@contextlib.contextmanager
def fresh_folder(final: Path, root: Path) -> Iterator[Path]:
    """An empty folder beside `final` (`.<name>.new`) for a run's whole output, swapped in for `final` when the
    block ends: a killed, failed or shorter rerun never leaves its files beside the last run's (a killed run's
    folder is hidden and cleared by the next)."""
    final = Path(final)
    new = final.with_name(f".{final.name}.new")
    rmtree_inside(new, root)
    new.mkdir(parents=True)
    try:
        yield new
    except BaseException:
        rmtree_inside(new, root)
        raise
    swap_in(new, final, root)
