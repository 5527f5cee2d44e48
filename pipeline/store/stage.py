"""`lfcc shard` (ground truth -> zarr store) and `lfcc data verify`."""
from __future__ import annotations

import sys
from pathlib import Path

from pipeline import locks, tracking
from pipeline.errors import StageFailed, UserInputError
from pipeline.groundtruth.jobs import read_result
from pipeline.paths import job_dir
from pipeline.scenes.index import load_index
from pipeline.store.verify import verify_store
from pipeline.store.zarr_store import Store, write_job


def shard(cfg, tr) -> Store:
    d = cfg.dataset
    store = Store(d.store).create(d.name, d.version)
    written = 0
    for spec in load_index(cfg):
        job = job_dir(cfg, spec.scene_id)
        result = read_result(job)
        entry = store.manifest()["scenes"].get(spec.scene_id, {})
        if result and result["status"] == "ok":
            if store.is_complete(spec.scene_id) and entry.get("job_key") == result.get("job_key"):
                continue  # finished on an earlier run
            write_job(store, spec, job, result, d.frames_per_chunk)
            written += 1
        elif not store.is_complete(spec.scene_id):
            status = "failed" if result else "missing"
            error = result.get("error") if result else "no ground truth: run `lfcc groundtruth`"
            store.set_status(spec.scene_id, {"split": spec.split, "status": status, "error": error})
    m = store.manifest()["scenes"]
    tr.log_metrics({"scenes_written": written, "scenes_complete": sum(e["status"] == "complete" for e in m.values()),
                    "scenes_incomplete": sum(e["status"] != "complete" for e in m.values())})
    tr.log_artifact(store.manifest_path)
    print(f"lfcc shard: {written} scenes written, store {store.path}")
    return store


def execute(cfg) -> Store:
    with Store(cfg.dataset.store).writing(), tracking.stage_run(cfg, "shard") as tr:
        return shard(cfg, tr)


def run(cfg) -> Store:
    store = execute(cfg)
    incomplete = [s for s, e in store.manifest()["scenes"].items() if e["status"] != "complete"]
    if incomplete:
        raise StageFailed(f"{len(incomplete)} scene(s) not complete in {store.path}: {', '.join(incomplete)}")
    return store


def export(cfg) -> list[Path]:
    from pipeline.store import interchange

    out_dir = Path(cfg.dataset.interchange)
    with locks.beside(out_dir, "export folder"), tracking.stage_run(cfg, "export") as tr:
        files = interchange.export_h5(Store(cfg.dataset.store), out_dir, pad=cfg.dataset.export_pad,
                                      walls=cfg.dataset.export_walls)
        files += interchange.write_lagrangebench_configs(out_dir)
        tr.log_metrics({"files": len(files)})
    print(f"lfcc data export: {', '.join(map(str, files)) or 'nothing to export'}")
    return files


def import_(cfg) -> Store:
    from pipeline.store import interchange

    src = Path(cfg.dataset.interchange)
    if not src.is_dir():
        raise UserInputError(f"{src} does not exist: set dataset.interchange=<folder with train.h5 ...>")
    source = interchange.inspect(src)  # a refused data set leaves the store as it was
    with Store(cfg.dataset.store).writing() as store, tracking.stage_run(cfg, "import") as tr:
        held = existing_scenes(store, cfg.dataset.replace)
        store.create(cfg.dataset.name, cfg.dataset.version)
        imported = interchange.import_h5(source, store, cfg.dataset.frames_per_chunk)
        if held:  # only now, with every new scene in place: an import that fails midway drops nothing
            store.drop_scenes(set(imported))
            store.relabel(cfg.dataset.name, cfg.dataset.version)
        tr.log_metrics({"scenes_imported": len(imported), "scenes_replaced": len(held)})
    replaced = f", replacing its {len(held)} scenes" if held else ""
    print(f"lfcc data import: {len(imported)} trajectories from {src} into {store.path}{replaced}")
    return store


def existing_scenes(store: Store, replace: bool) -> list[str]:
    """The scenes an import would mix with: refused unless dataset.replace=true asks to replace them."""
    if not store.manifest_path.exists():
        return []
    held = list(store.manifest()["scenes"])
    if held and not replace:
        raise UserInputError(f"{store.path} already holds {len(held)} scenes ({store.label}); importing would mix "
                             "two data sets: set dataset.name=<a new name> (or dataset.store=<a new folder>), or "
                             "dataset.replace=true to replace them")
    return held


def verify(cfg) -> list[str]:
    """Print every problem of the configured store; exit 1 if there are any."""
    with tracking.stage_run(cfg, "verify") as tr:
        store = Store(cfg.dataset.store)
        problems, checked = verify_store(store)
        tr.log_metrics({"scenes_checked": checked, "problems": len(problems)})
    for p in problems:
        print(f"lfcc data verify: {p}", file=sys.stderr)
    print(f"lfcc data verify: {store.path}: {checked} scenes checked, {len(problems)} problems")
    if problems:
        raise StageFailed(f"{store.path}: {len(problems)} problems (listed above)")
    return problems
