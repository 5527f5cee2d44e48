"""`lfcc bench bench.target=train`: training iterations per second, ours against the same
network on Open3D's ops (when installed), side by side on the reference-notes §3 scene.

An iteration is the paper's: two steps from ground truth, the loss of eqs. 16-17,
backward and an Adam step, one scene per batch. Ours is timed with position gradients
on (the default) and off (as the reference trains).

The data loader part trains on dataset.store's train clips, as `lfcc train` does (its batches,
rotations and loss), at each of bench.loader_batches with each of bench.loader_workers, and
reports iterations per second and the share of wall time spent waiting for batches.
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import torch

from pipeline import tables, tracking
from pipeline.bench.ops import bench_scene, open3d_network
from pipeline.timing import machine, median_ms, write_results
from pipeline.config import TrainConfig
from pipeline.model.cconv_net import CConvNet
from pipeline.model.factory import build_model, torch_device
from pipeline.model.integrate import predict
from pipeline.model.loss import batch_loss
from pipeline.scenes.world import GRAVITY
from pipeline.store.dataset import ClipDataset
from pipeline.train.batches import Batches


def bench_clip(n_fluid: int, dt: float) -> dict:
    """The bench scene as a training clip; stand-in ground truth (ballistic frames: values do not matter
    for speed)."""
    pos, vel, box, normals = bench_scene(n_fluid)
    p1, _ = predict(pos, vel, dt, GRAVITY)
    p2, _ = predict(p1, vel, dt, GRAVITY)
    return {"pos0": pos, "vel0": vel, "pos1": p1, "pos2": p2, "box": box, "box_normals": normals, "dt": dt,
            "gravity": GRAVITY}


def iteration(net, clip: dict, position_gradients: bool):
    """One training iteration on one clip (the paper's loss and its scale, an Adam step) as a callable."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-6)
    tcfg = replace(TrainConfig(), position_gradients=position_gradients)

    def run():
        opt.zero_grad()
        batch_loss(net, [clip], tcfg).backward()
        opt.step()
    return run


def markdown(rows: list[dict]) -> str:
    headers = ["fluid", "boundary", "threads", "ours it/s", "ours w/o position grads it/s", "Open3D it/s",
               "speed-up (ours / Open3D)"]
    return tables.markdown(headers, [[r["fluid"], r["boundary"], r["threads"], r["ours_it_per_s"],
                                      r["ours_no_position_grads_it_per_s"], r.get("open3d_it_per_s"),
                                      r["ours_it_per_s"] / r["open3d_it_per_s"] if "open3d_it_per_s" in r else None]
                                     for r in rows])


def loader_row(cfg, batch_size: int, workers: int) -> dict:
    """Training iterations drawn through the training loader: it/s and the data-waiting share of wall time."""
    b, tcfg = cfg.bench, TrainConfig()
    device = torch_device(b.device, "bench.device")
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    torch.manual_seed(0)
    net = build_model(cfg.model).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=1e-6)
    data = ClipDataset(cfg.dataset.store, "train", frames=tcfg.horizon + 1, shuffle_buffer=tcfg.shuffle_buffer,
                       seed=tcfg.seed)
    with Batches(data, batch_size, num_workers=workers, device=device) as batches:
        for k in range(b.warmup + b.loader_iterations):
            if k == b.warmup:  # timed from here: the workers have started and the first batches are in
                sync()
                t0, wait0 = time.perf_counter(), batches.wait_s
            opt.zero_grad()
            batch_loss(net, batches.next(), tcfg).backward()
            opt.step()
        sync()
        wall = time.perf_counter() - t0
        return {"batch": batch_size, "workers": workers, "device": str(device), "iterations": b.loader_iterations,
                "it_per_s": b.loader_iterations / wall, "data_wait_fraction": (batches.wait_s - wait0) / wall}


def loader_rows(cfg) -> list[dict]:
    """Every loader row; none (said so) where there is no store, as `make bench` runs before `make data`."""
    if cfg.bench.loader_batches and not (Path(cfg.dataset.store) / "manifest.json").exists():
        print(f"bench train: no store at dataset.store={cfg.dataset.store}: the data loader part is skipped "
              f"(build the store with `lfcc data` or point dataset.store at one)", flush=True)
        return []
    rows = []
    for workers in cfg.bench.loader_workers:
        for size in cfg.bench.loader_batches:
            print(f"bench train: data loader, batch {size}, {workers} workers ...", flush=True)
            rows.append(loader_row(cfg, size, workers))
    return rows


def loader_markdown(rows: list[dict]) -> str:
    return tables.markdown(["batch", "workers", "device", "it/s", "waiting for data"],
                           [[r["batch"], r["workers"], r["device"], r["it_per_s"],
                             f"{100 * r['data_wait_fraction']:.0f} %"] for r in rows])


def run(cfg) -> Path:
    b = cfg.bench
    out = Path(b.output)
    rows = []
    with tracking.stage_run(cfg, "bench-train") as tr:
        for n in b.sizes:
            print(f"bench train: {n} fluid particles ...", flush=True)
            clip = bench_clip(n, 1.0 / cfg.dataset.fps)
            net = CConvNet()
            row = {"fluid": n, "boundary": clip["box"].shape[0], "threads": torch.get_num_threads()}
            t = lambda fn: median_ms(fn, b.repeats, b.warmup)  # noqa: E731
            row["ours_ms"] = t(iteration(net, clip, True))
            row["ours_no_position_grads_ms"] = t(iteration(net, clip, False))
            o3d = open3d_network(net) if b.with_open3d else None
            if o3d:  # without position gradients, as the reference trains
                row["open3d_ms"] = t(iteration(o3d, clip, False))
            row |= {k.replace("_ms", "_it_per_s"): 1000.0 / v for k, v in list(row.items()) if k.endswith("_ms")}
            rows.append(row)
            tr.log_metrics({k: v for k, v in row.items() if k.endswith("it_per_s")}, step=n)
        loader = loader_rows(cfg)
        for r in loader:
            tr.log_metrics({f"loader_b{r['batch']}_w{r['workers']}_{k}": r[k]
                            for k in ("it_per_s", "data_wait_fraction")})
        table = markdown(rows) + (f"\n\nTraining on {cfg.dataset.store} through the training data loader:\n\n"
                                  f"{loader_markdown(loader)}" if loader else "")
        return write_results(out, "train", {**machine(), "rows": rows, "loader": loader}, table, tr)
