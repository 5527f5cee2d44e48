"""`lfcc bench bench.target=train`: training iterations per second, ours against the same
network on Open3D's ops (when installed), side by side on the NOTES §3 scene.

An iteration is the paper's: two steps from ground truth, the loss of eqs. 16-17,
backward and an Adam step, one scene per batch. Ours is timed with position gradients
on (the default) and off (as the reference trains).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from pipeline import tables, tracking
from pipeline.bench.ops import bench_scene, open3d_network
from pipeline.timing import machine, median_ms, write_results
from pipeline.config import TrainConfig
from pipeline.model.cconv_net import CConvNet
from pipeline.model.integrate import predict
from pipeline.model.loss import batch_loss
from pipeline.scenes.world import GRAVITY


def bench_window(n_fluid: int, dt: float) -> dict:
    """The bench scene as a training window; stand-in ground truth (ballistic frames: values do not matter
    for speed)."""
    pos, vel, box, normals = bench_scene(n_fluid)
    p1, _ = predict(pos, vel, dt, GRAVITY)
    p2, _ = predict(p1, vel, dt, GRAVITY)
    return {"pos0": pos, "vel0": vel, "pos1": p1, "pos2": p2, "box": box, "box_normals": normals, "dt": dt,
            "gravity": GRAVITY}


def iteration(net, window: dict, position_gradients: bool):
    """One training iteration on one window (the paper's loss and its scale, an Adam step) as a callable."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-6)
    tcfg = replace(TrainConfig(), position_gradients=position_gradients)

    def run():
        opt.zero_grad()
        batch_loss(net, [window], tcfg).backward()
        opt.step()
    return run


def markdown(rows: list[dict]) -> str:
    headers = ["fluid", "boundary", "threads", "ours it/s", "ours w/o position grads it/s", "Open3D it/s",
               "speed-up (ours / Open3D)"]
    return tables.markdown(headers, [[r["fluid"], r["boundary"], r["threads"], r["ours_it_per_s"],
                                      r["ours_no_position_grads_it_per_s"], r.get("open3d_it_per_s"),
                                      r["ours_it_per_s"] / r["open3d_it_per_s"] if "open3d_it_per_s" in r else None]
                                     for r in rows])


def run(cfg) -> Path:
    b = cfg.bench
    out = Path(b.output)
    rows = []
    with tracking.stage_run(cfg, "bench-train") as tr:
        for n in b.sizes:
            print(f"bench train: {n} fluid particles ...", flush=True)
            window = bench_window(n, 1.0 / cfg.dataset.fps)
            net = CConvNet()
            row = {"fluid": n, "boundary": window["box"].shape[0], "threads": torch.get_num_threads()}
            t = lambda fn: median_ms(fn, b.repeats, b.warmup)  # noqa: E731
            row["ours_ms"] = t(iteration(net, window, True))
            row["ours_no_position_grads_ms"] = t(iteration(net, window, False))
            o3d = open3d_network(net) if b.with_open3d else None
            if o3d:  # without position gradients, as the reference trains
                row["open3d_ms"] = t(iteration(o3d, window, False))
            row |= {k.replace("_ms", "_it_per_s"): 1000.0 / v for k, v in list(row.items()) if k.endswith("_ms")}
            rows.append(row)
            tr.log_metrics({k: v for k, v in row.items() if k.endswith("it_per_s")}, step=n)
        return write_results(out, "train", {**machine(), "rows": rows}, markdown(rows), tr)
