"""`lfcc bench bench.target=ops`: our compiled ops against the vectorised PyTorch
implementation and, when installed, Open3D's ContinuousConv / FixedRadiusSearch, on
identical inputs (reference-notes §3 scene: jittered fluid lattice at 0.05 m, walls at the
reference surface density, R = 0.1125 m, the paper's network and layer shapes).
Beside each frame: the same network with model.precision=bf16 (where the CPU has native bf16),
and the GEMM floor (the frame's per-layer GEMMs alone, fp32 and bf16). Then the scale table: one
forward frame per size and precision in a fresh process, its time and peak RSS, with power-law
growth fits. What a ratio compares is timed in turns (timing.interleaved_medians_ms), so both
sides see the same load.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import torch
from torch import nn

import pipeline
from pipeline import tables, tracking
from pipeline.timing import fit_power_law, interleaved_medians_ms, machine, median_ms, timings_ms, write_results
from pipeline.config import ModelConfig
from pipeline.config.model import ANTISYMMETRIC
from pipeline.model.cconv_net import CConvNet, StepGeometry
from pipeline.ops import Geometry, Neighbors, _ext, cconv_apply, cconv_geometry, radius_search
from pipeline.ops.cconv import bf16_supported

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


class Open3DConv(nn.Module):
    """Open3D's ContinuousConv as a CConvNet layer. In the network it searches its own neighbours, as the
    reference (DLF) does in each of its convolutions; given neighbour lists (the per-layer timings), it
    takes them, with the window as their importance."""

    def __init__(self, ml3d, in_channels: int, out_channels: int, shape: ModelConfig):
        super().__init__()
        self.in_channels, self.out_channels, self.extent = in_channels, out_channels, shape.extent
        self.window = poly6 if shape.window == "poly6" else None
        self.layer = ml3d.layers.ContinuousConv(
            in_channels=in_channels, filters=out_channels, kernel_size=list(shape.kernel_size),
            align_corners=shape.align_corners, coordinate_mapping=shape.mapping, interpolation=shape.interpolation,
            normalize=shape.normalize, radius_search_ignore_query_points=True, window_function=self.window)

    def forward(self, inp_features, inp_positions, out_positions, geometry=None, neighbors: Neighbors | None = None):
        if neighbors is None:
            return self.layer(inp_features, inp_positions, out_positions, extents=self.extent)
        importance = self.window(neighbors.sqdist / (0.5 * self.extent) ** 2) if self.window else None
        return self.layer(inp_features, inp_positions, out_positions, extents=self.extent,
                          user_neighbors_index=neighbors.index.to(torch.int32),
                          user_neighbors_row_splits=neighbors.row_splits, user_neighbors_importance=importance)


def poly6(r_sqr):
    return torch.clamp((1 - r_sqr) ** 3, 0, 1)


SEARCH_IN_LAYERS = StepGeometry(None, None)  # Open3D's layers search for themselves


class Open3DNetwork(CConvNet):
    """The same network (CConvNet's forward, weights copied from `net`) on Open3D's layers."""

    def __init__(self, ml3d, net: CConvNet):
        super().__init__(net.config, conv_factory=lambda cin, cout: Open3DConv(ml3d, cin, cout, net.config))
        self.radius_search = ml3d.layers.FixedRadiusSearch(return_distances=True, ignore_query_point=True)
        with torch.no_grad():
            for name, module in net.named_children():
                if name in LAYERS:
                    getattr(self, name).layer.kernel.copy_(module.kernel)
                    getattr(self, name).layer.bias.copy_(module.bias)
                else:
                    getattr(self, name).load_state_dict(module.state_dict())

    def forward(self, pos, vel, box, box_normals, viscosity=None, geometry: StepGeometry | None = None):
        return super().forward(pos, vel, box, box_normals, viscosity, geometry=geometry or SEARCH_IN_LAYERS)

    def geometry(self, pos: torch.Tensor, box: torch.Tensor) -> StepGeometry:
        """Our neighbour lists, for what the step returns (the loss's neighbour counts): no taps, the
        layers search and map for themselves."""
        nb_fluid, nb_box = self.neighbor_search(pos, box)
        return StepGeometry(Geometry(nb_fluid, None, None), Geometry(nb_box, None, None))

    def search(self, points, queries, radius: float):
        """Open3D's FixedRadiusSearch alone (the search timing)."""
        return self.radius_search(points, queries, radius)


def open3d_network(net: CConvNet) -> Open3DNetwork | None:
    """The Open3D variant of `net`, or None where Open3D is not installed."""
    try:
        import open3d.ml.torch as ml3d
    except ImportError:
        return None
    return Open3DNetwork(ml3d, net)


LAYERS = ("conv0_obstacle", "conv0_fluid", "conv1", "conv2", "conv3")


def layer_inputs(net: CConvNet, pos, vel, box, normals) -> dict[str, tuple]:
    """(features, input positions, geometry) of each convolution as the network's forward calls it."""
    inputs, hooks = {}, []
    for name in LAYERS:
        def record(module, args, kwargs, name=name):
            inputs[name] = (args[0], args[1], kwargs["geometry"])
        hooks.append(getattr(net, name).register_forward_pre_hook(record, with_kwargs=True))
    try:
        with torch.no_grad():
            net(pos, vel, box, normals)
    finally:
        for h in hooks:
            h.remove()
    return inputs


def panel_mm(a: torch.Tensor, b: torch.Tensor):
    """a @ b on the apply op's register tiles, fp32 (lfcc::panel_mm) or bf16 (lfcc::panel_mm_bf16), a's rows one
    cache line apart more as the op stores its patch rows, or None where the tiles do not run it (a CPU without
    AVX2, or without AVX512-BF16 for bf16; Cout % 16 != 0)."""
    _ext.load()
    op = {torch.float32: torch.ops.lfcc.panel_mm, torch.bfloat16: torch.ops.lfcc.panel_mm_bf16}.get(a.dtype)
    if op is None:
        return None
    b32 = b.float()
    try:
        op(a[:1], b32)
    except RuntimeError:
        return None
    rows = torch.empty(a.shape[0], a.shape[1] + 64 // a.element_size(), dtype=a.dtype)[:, :a.shape[1]].copy_(a)
    return lambda: op(rows, b32)


def gemm_floor_ms(net: CConvNet, n_fluid: int, t) -> dict:
    """The frame's GEMMs alone: for each convolution, [Nq, taps*Cin] @ [taps*Cin, Cout] on random operands as
    one large multithreaded call, in fp32 and in bf16 (what the apply op's blocks add up to, without building a
    patch), summed: per layer the faster of torch.mm (MKL in fp32, oneDNN in bf16) and our register tiles, which
    the frame's layers use (fp32; bf16 with AVX512-BF16 and no AMX). No bf16 floor where the CPU has no native
    bf16: emulated GEMMs are ~30x slower than fp32 and floor nothing."""
    taps = math.prod(net.config.kernel_size)
    floor = {}
    for name in precisions():
        dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}[name]
        total = 0.0
        for layer in LAYERS:
            conv = getattr(net, layer)
            a = torch.randn(n_fluid, taps * conv.in_channels).to(dtype)
            b = torch.randn(taps * conv.in_channels, conv.out_channels).to(dtype)
            kernels = [lambda: torch.mm(a, b), panel_mm(a, b)]
            total += min(t(k) for k in kernels if k is not None)
            del a, kernels
        floor[name] = total
    return floor


def bench_size(n_fluid: int, repeats: int, warmup: int, with_open3d: bool, with_reference: bool) -> dict:
    torch.manual_seed(0)
    pos, vel, box, normals = bench_scene(n_fluid)
    net = CConvNet()
    o3d = open3d_network(net) if with_open3d else None
    R = 0.5 * net.config.extent
    t = lambda fn: median_ms(fn, repeats, warmup)  # noqa: E731
    nb = radius_search(pos, pos, R, True)
    row = {"fluid": n_fluid, "boundary": box.shape[0], "threads": torch.get_num_threads(),
           "fluid_neighbors_mean": nb.index.numel() / n_fluid,
           "boundary_neighbors_mean": radius_search(box, pos, R, True).index.numel() / n_fluid}
    # each comparison is timed in turns (interleaved_medians_ms): its ratios are what the bench reports
    turns = lambda fns: interleaved_medians_ms(fns, repeats, warmup)  # noqa: E731
    search = {"ours": lambda: radius_search(pos, pos, R, True)}
    if o3d:
        search["open3d"] = lambda: o3d.search(pos, pos, R)
    if with_reference:
        search["torch"] = lambda: radius_search(pos, pos, R, True, backend="torch")
    row["search_ms"] = turns(search)
    g = net.geometry(pos, box)
    row["geometry_ms"] = {"ours_fluid": t(lambda: cconv_geometry(pos, pos, net.config.extent, g.fluid.neighbors,
                                                                net.options))}
    inputs = layer_inputs(net, pos, vel, box, normals)
    row["layers"] = {name: layer_row(getattr(net, name), getattr(o3d, name) if o3d else None, *inputs[name], pos,
                                     with_reference, turns) for name in LAYERS}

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

    forward = {"ours": frame_fwd(net)}
    row["bf16_native"] = "bf16" in precisions()
    if row["bf16_native"]:  # else the bf16 network is the fp32 fallback: timing it again would say nothing
        bf16_net = CConvNet(ModelConfig(precision="bf16"))
        bf16_net.load_state_dict(net.state_dict())
        forward["ours_bf16"] = frame_fwd(bf16_net)
        with torch.no_grad():
            dx, dx16 = net(pos, vel, box, normals), bf16_net(pos, vel, box, normals)
        row["bf16_max_diff_rel"] = float((dx16 - dx).abs().max() / dx.abs().max())
    fwd_bwd = {"ours": frame_fb(net, False), "ours_with_position_grads": frame_fb(net, True),
               # model.conv=antisymmetric[_walls], as they train (position gradients on): what conservation costs
               **{f"ours_{conv}": frame_fb(CConvNet(ModelConfig(conv=conv)), True) for conv in ANTISYMMETRIC}}
    if with_reference:
        ref_net = CConvNet(backend="torch")
        ref_net.load_state_dict(net.state_dict())
        forward["torch"] = frame_fwd(ref_net)
    if o3d:
        forward["open3d"], fwd_bwd["open3d"] = frame_fwd(o3d), frame_fb(o3d, False)
        with torch.no_grad():
            row["max_abs_diff_vs_open3d"] = float((net(pos, vel, box, normals) - o3d(pos, vel, box, normals))
                                                  .abs().max())
    row["frame_forward_ms"], row["frame_fwd_bwd_ms"] = turns(forward), turns(fwd_bwd)
    row["gemm_floor_ms"] = gemm_floor_ms(net, n_fluid, t)
    return row


def layer_row(layer, o3d_layer, feats, inp, geo, pos, with_reference: bool, turns) -> dict:
    """One convolution's forward and forward+backward: ours, Open3D's (o3d_layer, None: not installed) and,
    with_reference, the PyTorch path's forward, on the neighbour lists the network's forward gave it."""
    def ours_fb():
        f = feats.detach().requires_grad_()
        cconv_apply(layer.kernel, f, geo).sum().backward()

    def o3d_fb():
        f = feats.detach().requires_grad_()
        o3d_layer(f, inp, pos, neighbors=geo.neighbors).sum().backward()

    forward = {"ours": lambda: cconv_apply(layer.kernel, feats, geo)}
    if with_reference:
        forward["torch"] = lambda: cconv_apply(layer.kernel, feats, geo, backend="torch")
    fwd_bwd = {"ours": ours_fb}
    if o3d_layer is not None:
        forward["open3d"] = lambda: o3d_layer(feats, inp, pos, neighbors=geo.neighbors)
        fwd_bwd["open3d"] = o3d_fb
    with torch.no_grad():
        fwd = turns(forward)
    return {"shape": f"{layer.in_channels}->{layer.out_channels}",
            **{f"{k}_forward_ms": v for k, v in fwd.items()},
            **{f"{k}_fwd_bwd_ms": v for k, v in turns(fwd_bwd).items()}}


def ratio(row: dict, table: str, ours: str = "ours", other: str = "open3d"):
    d = row[table]
    return d[ours] / d[other] if ours in d and other in d else None


def markdown(rows: list[dict]) -> str:
    def times(d, *keys):
        return " / ".join(f"{d[k]:.1f}" if k in d else "–" for k in keys)

    frames = tables.markdown(
        ["fluid", "boundary", "threads", "search ours / O3D / torch (ms)", "frame fwd ours / O3D / torch (ms)",
         "frame fwd+bwd ours / ours+pos / O3D (ms)", "fwd ratio", "fwd+bwd ratio", "search ratio",
         "antisymmetric / +walls over cconv fwd+bwd (+pos)"],
        [[r["fluid"], r["boundary"], r["threads"], times(r["search_ms"], "ours", "open3d", "torch"),
          times(r["frame_forward_ms"], "ours", "open3d", "torch"),
          times(r["frame_fwd_bwd_ms"], "ours", "ours_with_position_grads", "open3d"),
          ratio3(ratio(r, "frame_forward_ms")), ratio3(ratio(r, "frame_fwd_bwd_ms")), ratio3(ratio(r, "search_ms")),
          " / ".join(ratio3(ratio(r, "frame_fwd_bwd_ms", f"ours_{conv}", "ours_with_position_grads"))
                     for conv in ANTISYMMETRIC)]
         for r in rows])
    layers = tables.markdown(
        ["fluid", "layer", "shape", "fwd ours / O3D / torch (ms)", "fwd+bwd ours / O3D (ms)"],
        [[r["fluid"], name, e["shape"], times(e, "ours_forward_ms", "open3d_forward_ms", "torch_forward_ms"),
          times(e, "ours_fwd_bwd_ms", "open3d_fwd_bwd_ms")] for r in rows for name, e in r["layers"].items()])
    return f"{frames}\n\n{floors(rows)}\n\n{layers}"


def floors(rows: list[dict]) -> str:
    """bf16 beside fp32, and both against the frame's GEMMs alone."""
    def over(a, b):
        return "–" if a is None or b is None else f"{a / b:.2f}"

    def ms(x):
        return "–" if x is None else f"{x:.1f}"

    def row(r):
        fwd, floor = r["frame_forward_ms"], r["gemm_floor_ms"]
        bf16 = fwd.get("ours_bf16")
        diff = r.get("bf16_max_diff_rel")
        return [r["fluid"], f"{fwd['ours']:.1f} / {ms(bf16)}", "yes" if r["bf16_native"] else "no (not timed)",
                ratio3(ratio(r, "frame_forward_ms", "ours_bf16")),
                "–" if diff is None else f"{diff:.1e}", f"{ms(floor['fp32'])} / {ms(floor.get('bf16'))}",
                f"{over(fwd['ours'], floor['fp32'])} / {over(bf16, floor.get('bf16'))}"]

    return tables.markdown(
        ["fluid", "frame fwd fp32 / bf16 (ms)", "bf16 native", "bf16 ratio vs O3D", "bf16 max diff / max dx",
         "GEMM floor fp32 / bf16 (ms)", "frame / floor fp32 / bf16"], [row(r) for r in rows])


def precisions() -> tuple[str, ...]:
    """The precisions worth timing here: bf16 only where the CPU has it (else it is the fp32 fallback)."""
    return ("fp32", "bf16") if bf16_supported() else ("fp32",)


def ratio3(x):
    return "–" if x is None else f"{x:.3f}"


SCALE_CHILD = ("from pipeline.allocator import keep_freed_memory; keep_freed_memory(); "
               "from pipeline.bench.ops import scale_child; scale_child({args})")  # the CLI's heap policy


def memory_mib(key: str) -> float:
    """VmHWM (peak resident set) or VmRSS of this process from /proc/self/status; ru_maxrss where there is none."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(f"{key}:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def scale_child(n_fluid: int, precision: str, chunk_queries: int, repeats: int, warmup: int, threads: int) -> None:
    """In a fresh process: one forward frame of the paper's network on bench_scene(n_fluid); prints a JSON
    line with its median time and the process's peak RSS (imports and the scene included: rss_before_mib)."""
    torch.set_num_threads(threads)
    pos, vel, box, normals = bench_scene(n_fluid)
    torch.manual_seed(0)
    net = CConvNet(ModelConfig(precision=precision, chunk_queries=chunk_queries)).eval()
    before = memory_mib("VmRSS")
    with torch.no_grad():
        times = timings_ms(lambda: net(pos, vel, box, normals), repeats, warmup)
    print(json.dumps({"fluid": n_fluid, "boundary": box.shape[0], "precision": precision,
                      "forward_ms": sorted(times)[len(times) // 2], "rss_before_mib": before,
                      "peak_rss_mib": memory_mib("VmHWM")}))


def scale_row(n_fluid: int, precision: str, chunk_queries: int, repeats: int, warmup: int) -> dict:
    args = f"{n_fluid}, {precision!r}, {chunk_queries}, {repeats}, {warmup}, {torch.get_num_threads()}"
    root = str(Path(pipeline.__file__).parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, "-c", SCALE_CHILD.format(args=args)], capture_output=True, text=True,
                          env=env)
    if proc.returncode != 0:  # e.g. killed for memory: the table says so, the other sizes still run
        return {"fluid": n_fluid, "precision": precision, "error": f"exit {proc.returncode}: "
                f"{(proc.stderr.strip().splitlines() or [''])[-1][:200]}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def scale(sizes, repeats: int, warmup: int, chunk_queries: int) -> dict:
    """The scale rows (fluid x precision) and, per precision, power-law fits of time and peak RSS."""
    rows = [scale_row(n, p, chunk_queries, repeats, warmup) for n in sizes for p in precisions()]
    fits = {}
    for p in precisions():
        ok = [r for r in rows if r["precision"] == p and "error" not in r]
        if len({r["fluid"] for r in ok}) >= 2:
            fits[p] = {"time": fit_power_law([r["fluid"] for r in ok], [r["forward_ms"] for r in ok]),
                       "peak_rss": fit_power_law([r["fluid"] for r in ok], [r["peak_rss_mib"] for r in ok])}
    return {"chunk_queries": chunk_queries, "bf16_native": bf16_supported(), "rows": rows, "fits": fits}


def scale_markdown(result: dict) -> str:
    def cell(r, key, fmt):  # – : not run here (bf16 without native support)
        return "–" if r is None else "failed" if "error" in r else format(r[key], fmt)

    by = {(r["fluid"], r["precision"]): r for r in result["rows"]}
    sizes = sorted({r["fluid"] for r in result["rows"]})
    table = tables.markdown(
        ["fluid", "boundary", "frame fwd fp32 / bf16 (ms)", "peak RSS fp32 / bf16 (MiB)", "RSS before frame (MiB)"],
        [[n, next((r["boundary"] for r in (by.get((n, "fp32")), by.get((n, "bf16"))) if r and "boundary" in r),
                  "–"),
          f"{cell(by.get((n, 'fp32')), 'forward_ms', '.1f')} / {cell(by.get((n, 'bf16')), 'forward_ms', '.1f')}",
          f"{cell(by.get((n, 'fp32')), 'peak_rss_mib', '.0f')} / {cell(by.get((n, 'bf16')), 'peak_rss_mib', '.0f')}",
          cell(by.get((n, "fp32")), "rss_before_mib", ".0f")] for n in sizes])
    fits = "; ".join(f"{p}: time ~ N^{f['time']['exponent']:.2f}, peak RSS ~ N^{f['peak_rss']['exponent']:.2f}"
                     for p, f in result["fits"].items()) or "too few sizes for a fit"
    native = "" if result["bf16_native"] else " (no native bf16 on this CPU: no bf16 rows, its fallback is fp32)"
    return (f"{table}\n\ngrowth (power-law fit): {fits}; frames above {result['chunk_queries']} fluid particles "
            f"run chunked (bench.chunk_queries){native}")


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
        result, table = {**machine(), "rows": rows}, markdown(rows)
        if b.scale_sizes:
            print(f"bench ops: scale table at {list(b.scale_sizes)} fluid particles ...", flush=True)
            result["scale"] = scale(b.scale_sizes, b.scale_repeats, b.warmup, b.chunk_queries)
            table = f"{table}\n\n{scale_markdown(result['scale'])}"
        return write_results(out, "ops", result, table, tr)
