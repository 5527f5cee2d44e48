"""`lfcc bench bench.target=ops`: our compiled ops against the vectorised PyTorch
implementation and, when installed, Open3D's ContinuousConv / FixedRadiusSearch, on
identical inputs (NOTES §3 scene: jittered fluid lattice at 0.05 m, walls at the
reference surface density, R = 0.1125 m, the paper's network and layer shapes).
"""
from __future__ import annotations

import math
from pathlib import Path

import torch

from pipeline import tracking
from pipeline.bench.timing import machine, median_ms, write_results
from pipeline.model.cconv_net import CConvNet, NetworkShape
from pipeline.ops import cconv_apply, cconv_geometry, radius_search

SPACING = 0.05


def bench_scene(n_fluid: int, particle_radius: float = 0.025, seed: int = 0):
    """Fluid lattice (jittered) in an open box whose floor and walls touch it."""
    g = torch.Generator().manual_seed(seed)
    side = math.ceil(n_fluid ** (1 / 3))
    idx = torch.stack(torch.meshgrid(*[torch.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n_fluid]
    pos = idx.float() * SPACING + (torch.rand(n_fluid, 3, generator=g) - 0.5) * 0.5 * SPACING
    vel = torch.randn(n_fluid, 3, generator=g) * 0.5
    lo, hi = pos.min(0).values - particle_radius, pos.max(0).values + particle_radius
    step = math.sqrt(math.pi * particle_radius ** 2 / 1.9)  # 1.9 area / (pi r^2) points
    walls = []
    for axis, side_value, normal in ((1, lo[1], 1.0), (0, lo[0], 1.0), (0, hi[0], -1.0), (2, lo[2], 1.0),
                                     (2, hi[2], -1.0)):
        a, b = [k for k in range(3) if k != axis]
        ua = torch.arange(float(lo[a]), float(hi[a]) + 1e-9, step)
        ub = torch.arange(float(lo[b]), float(hi[b]) + 1e-9, step)
        grid = torch.stack(torch.meshgrid(ua, ub, indexing="ij"), -1).reshape(-1, 2)
        p = torch.empty(grid.shape[0], 3)
        p[:, a], p[:, b], p[:, axis] = grid[:, 0], grid[:, 1], side_value
        nrm = torch.zeros_like(p)
        nrm[:, axis] = normal
        walls.append((p, nrm))
    box = torch.cat([w[0] for w in walls])
    normals = torch.cat([w[1] for w in walls])
    return pos, vel, box, normals


class Open3DNetwork:
    """The same network on Open3D's layers, searching per convolution as the reference (DLF) does."""

    def __init__(self, net: CConvNet):
        import open3d.ml.torch as ml3d

        self.ml3d, self.net, self.shape = ml3d, net, net.shape

        def window(r_sqr):
            return torch.clamp((1 - r_sqr) ** 3, 0, 1)

        self.window = window if net.shape.window == "poly6" else None
        self.layers = {}
        for name in ("conv0_obstacle", "conv0_fluid", "conv1", "conv2", "conv3"):
            ours = getattr(net, name)
            layer = ml3d.layers.ContinuousConv(
                in_channels=ours.in_channels, filters=ours.out_channels, kernel_size=list(ours.options.kernel_size),
                align_corners=ours.options.align_corners, coordinate_mapping=ours.options.mapping,
                interpolation=ours.options.interpolation, normalize=ours.options.normalize,
                radius_search_ignore_query_points=True, window_function=self.window)
            with torch.no_grad():
                layer.kernel.copy_(ours.kernel)
                layer.bias.copy_(ours.bias)
            self.layers[name] = layer

    def conv(self, name, feats, inp, out):
        return self.layers[name](feats, inp, out, extents=self.shape.extent)

    def __call__(self, pos, vel, box, normals):
        n = self.net
        f = torch.cat([torch.ones_like(pos[:, :1]), vel], 1)
        h0 = torch.cat([self.conv("conv0_obstacle", normals, box, pos), self.conv("conv0_fluid", f, pos, pos),
                        n.dense0_fluid(f)], 1)
        a0 = torch.relu(h0)
        h1 = self.conv("conv1", a0, pos, pos) + n.dense1(a0)
        a1 = torch.relu(h1)
        h2 = self.conv("conv2", a1, pos, pos) + n.dense2(a1) + h1
        a2 = torch.relu(h2)
        return (self.conv("conv3", a2, pos, pos) + n.dense3(a2)) / 128

    def search(self, points, queries, radius):
        return self.ml3d.layers.FixedRadiusSearch(return_distances=True, ignore_query_point=True)(
            points, queries, radius)

    def layer_with_neighbors(self, name, feats, inp, out, nb):
        importance = self.window(nb.sqdist / (0.5 * self.shape.extent) ** 2) if self.window else None
        return self.layers[name](feats, inp, out, extents=self.shape.extent,
                                 user_neighbors_index=nb.index.to(torch.int32),
                                 user_neighbors_row_splits=nb.row_splits, user_neighbors_importance=importance)


def open3d_network(net: CConvNet):
    try:
        return Open3DNetwork(net)
    except ImportError:
        return None


LAYERS = ("conv0_obstacle", "conv0_fluid", "conv1", "conv2", "conv3")


def layer_inputs(net, pos, vel, box, normals):
    """Inputs of each convolution as the network sees them."""
    with torch.no_grad():
        f = torch.cat([torch.ones_like(pos[:, :1]), vel], 1)
        g = net.geometry(pos, box)
        h0 = torch.relu(torch.cat([net.conv0_obstacle(normals, box, pos, geometry=g.boundary),
                                   net.conv0_fluid(f, pos, pos, geometry=g.fluid), net.dense0_fluid(f)], 1))
        h1 = net.conv1(h0, pos, pos, geometry=g.fluid) + net.dense1(h0)
        h2 = torch.relu(net.conv2(torch.relu(h1), pos, pos, geometry=g.fluid) + net.dense2(torch.relu(h1)) + h1)
    return {"conv0_obstacle": (normals, box, g.boundary), "conv0_fluid": (f, pos, g.fluid),
            "conv1": (h0, pos, g.fluid), "conv2": (torch.relu(h1), pos, g.fluid), "conv3": (h2, pos, g.fluid)}


def bench_size(n_fluid: int, repeats: int, warmup: int, with_open3d: bool, with_reference: bool) -> dict:
    torch.manual_seed(0)
    pos, vel, box, normals = bench_scene(n_fluid)
    net = CConvNet(NetworkShape())
    ref_net = CConvNet(NetworkShape(), backend="torch")
    ref_net.load_state_dict(net.state_dict())
    o3d = open3d_network(net) if with_open3d else None
    R = 0.5 * net.shape.extent
    t = lambda fn: median_ms(fn, repeats, warmup)  # noqa: E731
    nb = radius_search(pos, pos, R, True)
    row = {"fluid": n_fluid, "boundary": box.shape[0], "threads": torch.get_num_threads(),
           "fluid_neighbors_mean": nb.index.numel() / n_fluid,
           "boundary_neighbors_mean": radius_search(box, pos, R, True).index.numel() / n_fluid}
    row["search_ms"] = {"ours": t(lambda: radius_search(pos, pos, R, True))}
    if o3d:
        row["search_ms"]["open3d"] = t(lambda: o3d.search(pos, pos, R))
    if with_reference:
        row["search_ms"]["torch"] = t(lambda: radius_search(pos, pos, R, True, backend="torch"))
    g = net.geometry(pos, box)
    row["geometry_ms"] = {"ours_fluid": t(lambda: cconv_geometry(pos, pos, net.shape.extent, g.fluid.neighbors,
                                                                net.shape.options))}
    inputs = layer_inputs(net, pos, vel, box, normals)
    row["layers"] = {}
    for name in LAYERS:
        feats, inp, geo = inputs[name]
        layer = getattr(net, name)
        entry = {"shape": f"{layer.in_channels}->{layer.out_channels}"}

        def ours_fwd():
            with torch.no_grad():
                cconv_apply(layer.kernel, feats, geo)

        def ours_fb():
            f = feats.detach().requires_grad_()
            cconv_apply(layer.kernel, f, geo).sum().backward()

        entry["ours_forward_ms"], entry["ours_fwd_bwd_ms"] = t(ours_fwd), t(ours_fb)
        if with_reference:
            def torch_fwd():
                with torch.no_grad():
                    cconv_apply(layer.kernel, feats, geo, backend="torch")
            entry["torch_forward_ms"] = t(torch_fwd)
        if o3d:
            def o3d_fwd():
                with torch.no_grad():
                    o3d.layer_with_neighbors(name, feats, inp, pos, geo.neighbors)

            def o3d_fb():
                f = feats.detach().requires_grad_()
                o3d.layer_with_neighbors(name, f, inp, pos, geo.neighbors).sum().backward()
            entry["open3d_forward_ms"], entry["open3d_fwd_bwd_ms"] = t(o3d_fwd), t(o3d_fb)
        row["layers"][name] = entry

    def frame_fwd(model):
        def run():
            with torch.no_grad():
                model(pos, vel, box, normals)
        return run

    def frame_fb(model, positions: bool):
        def run():
            p = pos.detach().requires_grad_(positions)
            v = vel.detach().requires_grad_(positions)
            model(p, v, box, normals).square().sum().backward()
        return run

    row["frame_forward_ms"] = {"ours": t(frame_fwd(net))}
    row["frame_fwd_bwd_ms"] = {"ours": t(frame_fb(net, False)), "ours_with_position_grads": t(frame_fb(net, True))}
    if with_reference:
        row["frame_forward_ms"]["torch"] = t(frame_fwd(ref_net))
    if o3d:
        row["frame_forward_ms"]["open3d"] = t(frame_fwd(o3d))
        row["frame_fwd_bwd_ms"]["open3d"] = t(frame_fb(o3d, False))
        with torch.no_grad():
            row["max_abs_diff_vs_open3d"] = float((net(pos, vel, box, normals) - o3d(pos, vel, box, normals))
                                                  .abs().max())
    return row


def ratio(row: dict, table: str, ours: str = "ours", other: str = "open3d"):
    d = row[table]
    return d[ours] / d[other] if other in d else None


def markdown(rows: list[dict]) -> str:
    lines = ["| fluid | boundary | threads | search ours / O3D / torch (ms) | frame fwd ours / O3D / torch (ms) | "
             "frame fwd+bwd ours / ours+pos / O3D (ms) | fwd ratio | fwd+bwd ratio | search ratio |",
             "|---|---|---|---|---|---|---|---|---|"]

    def fmt(d, *keys):
        return " / ".join(f"{d[k]:.1f}" if k in d else "–" for k in keys)

    def fr(x):
        return f"{x:.3f}" if x is not None else "–"

    for r in rows:
        lines.append(
            f"| {r['fluid']} | {r['boundary']} | {r['threads']} | {fmt(r['search_ms'], 'ours', 'open3d', 'torch')} | "
            f"{fmt(r['frame_forward_ms'], 'ours', 'open3d', 'torch')} | "
            f"{fmt(r['frame_fwd_bwd_ms'], 'ours', 'ours_with_position_grads', 'open3d')} | "
            f"{fr(ratio(r, 'frame_forward_ms'))} | {fr(ratio(r, 'frame_fwd_bwd_ms'))} | {fr(ratio(r, 'search_ms'))} |")
    lines += ["", "| fluid | layer | shape | fwd ours / O3D / torch (ms) | fwd+bwd ours / O3D (ms) |",
              "|---|---|---|---|---|"]
    for r in rows:
        for name, e in r["layers"].items():
            lines.append(f"| {r['fluid']} | {name} | {e['shape']} | "
                         f"{fmt(e, 'ours_forward_ms', 'open3d_forward_ms', 'torch_forward_ms')} | "
                         f"{fmt(e, 'ours_fwd_bwd_ms', 'open3d_fwd_bwd_ms')} |")
    return "\n".join(lines)


def run(cfg) -> Path:
    b = cfg.bench
    out = Path(b.output)
    with tracking.stage_run(cfg, "bench-ops") as tr:
        rows = []
        for n in b.sizes:
            print(f"bench ops: {n} fluid particles ...", flush=True)
            row = bench_size(n, b.repeats, b.warmup, b.with_open3d, b.with_reference)
            rows.append(row)
            tr.log_metrics({f"frame_forward_ms_{k}": v for k, v in row["frame_forward_ms"].items()}, step=n)
            tr.log_metrics({f"search_ms_{k}": v for k, v in row["search_ms"].items()}, step=n)
        return write_results(out, "ops", {**machine(), "rows": rows}, markdown(rows), tr)
