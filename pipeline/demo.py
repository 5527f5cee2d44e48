"""`lfcc demo` (make demo): the whole pipeline on the small demo preset, one parent MLflow run."""
from __future__ import annotations

from pipeline import data, tracking, train
from pipeline.store.zarr_store import Store


def store_table(store: Store) -> str:
    m = store.manifest()["scenes"]
    lines = ["| scene | split | status | frames | fluid particles | boundary particles |", "|---|---|---|---|---|---|"]
    for sid, e in sorted(m.items()):
        lines.append(f"| {sid} | {e['split']} | {e['status']} | {e.get('frames', '–')} | {e.get('particles', '–')} | "
                     f"{e.get('boundary_particles', '–')} |")
    return "\n".join(lines)


def run(cfg):
    with tracking.stage_run(cfg, "demo"):
        store = data.run(cfg)
        print(f"\nDemo store {store.path}:\n{store_table(store)}\n")
        model = train.run(cfg)
    print(f"\nDemo model {model}. Evaluation (Table 1 / 2) is not built yet (issue #6).")
    return model
