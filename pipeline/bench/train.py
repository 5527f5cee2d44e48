"""`lfcc bench bench.target=train`: training iterations per second, ours against the same
network on Open3D's ops (when installed), side by side on the NOTES §3 scene.

An iteration is the paper's: two steps from ground truth, the loss of eqs. 16-17,
backward and an Adam step, one scene per batch. Ours is timed with position gradients
on (the default) and off (as the reference trains).
"""
from __future__ import annotations

from pathlib import Path

import torch

from pipeline import tracking
from pipeline.bench.ops import bench_scene, open3d_network
from pipeline.bench.timing import machine, median_ms, write_results
from pipeline.model.cconv_net import CConvNet, NetworkShape
from pipeline.model.integrate import correct, predict, step
from pipeline.model.loss import position_loss
from pipeline.ops import radius_search


def _targets(pos, vel):
    """Stand-in ground truth for timing: ballistic frames (values do not matter for speed)."""
    p1, _ = predict(pos, vel)
    p2, _ = predict(p1, vel)
    return p1, p2


def ours_iteration(net, opt, pos, vel, box, normals, position_gradients: bool):
    p1_gt, p2_gt = _targets(pos, vel)

    def run():
        opt.zero_grad()
        p1, v1, n1 = step(net, pos, vel, box, normals, position_gradients=position_gradients)
        p2, _, n2 = step(net, p1, v1, box, normals, position_gradients=position_gradients)
        loss = 128 * (0.5 * position_loss(p1, p1_gt, n1) + 0.5 * position_loss(p2, p2_gt, n2))
        loss.backward()
        opt.step()
    return run


def open3d_iteration(o3d, opt, pos, vel, box, normals, radius: float):
    p1_gt, p2_gt = _targets(pos, vel)

    def one_step(x, v):
        xs, vs = predict(x, v)
        counts = radius_search(xs.detach(), xs.detach(), radius, True).counts  # the loss's neighbour weights
        return (*correct(x, xs, o3d(xs.detach(), vs, box, normals)), counts)

    def run():
        opt.zero_grad()
        p1, v1, n1 = one_step(pos, vel)
        p2, _, n2 = one_step(p1, v1)
        loss = 128 * (0.5 * position_loss(p1, p1_gt, n1) + 0.5 * position_loss(p2, p2_gt, n2))
        loss.backward()
        opt.step()
    return run


def run(cfg) -> Path:
    b = cfg.bench
    out = Path(b.output)
    rows = []
    with tracking.stage_run(cfg, "bench-train") as tr:
        for n in b.sizes:
            print(f"bench train: {n} fluid particles ...", flush=True)
            pos, vel, box, normals = bench_scene(n)
            net = CConvNet(NetworkShape())
            opt = torch.optim.Adam(net.parameters(), lr=1e-6)
            row = {"fluid": n, "boundary": box.shape[0], "threads": torch.get_num_threads()}
            t = lambda fn: median_ms(fn, b.repeats, b.warmup)  # noqa: E731
            row["ours_ms"] = t(ours_iteration(net, opt, pos, vel, box, normals, True))
            row["ours_no_position_grads_ms"] = t(ours_iteration(net, opt, pos, vel, box, normals, False))
            o3d = open3d_network(net) if b.with_open3d else None
            if o3d:
                params = [p for layer in o3d.layers.values() for p in layer.parameters()] + [
                    p for name, p in net.named_parameters() if name.startswith("dense")]
                row["open3d_ms"] = t(open3d_iteration(o3d, torch.optim.Adam(params, lr=1e-6), pos, vel, box,
                                                      normals, 0.5 * net.shape.extent))
            row |= {k.replace("_ms", "_it_per_s"): 1000.0 / v for k, v in list(row.items()) if k.endswith("_ms")}
            rows.append(row)
            tr.log_metrics({k: v for k, v in row.items() if k.endswith("it_per_s")}, step=n)
        lines = ["| fluid | boundary | threads | ours it/s | ours w/o position grads it/s | Open3D it/s | "
                 "speed-up (ours / Open3D) |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            o = r.get("open3d_it_per_s")
            o3d_rate = f"{o:.2f}" if o else "–"
            speedup = f"{r['ours_it_per_s'] / o:.2f}" if o else "–"
            lines.append(f"| {r['fluid']} | {r['boundary']} | {r['threads']} | {r['ours_it_per_s']:.2f} | "
                         f"{r['ours_no_position_grads_it_per_s']:.2f} | {o3d_rate} | {speedup} |")
        return write_results(out, "train", {**machine(), "rows": rows}, "\n".join(lines), tr)
