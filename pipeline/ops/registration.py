"""Autograd and fake (meta) kernels of torch.ops.lfcc.*, registered through torch.library."""
from __future__ import annotations

import math

import torch

from pipeline.ops.options import INTERPOLATIONS, MAPPINGS, WINDOWS, Bf16BackwardError

lib = torch.ops.lfcc


# The fake (meta) kernels check what the compiled kernels check (csrc/), with their messages, so a
# traced or compiled program fails on the same inputs for the same reasons; the checks that need
# values (row_splits rising, indices in range) stay with the kernels.

def _check_points(name: str, x: torch.Tensor, shape: str = "[N, 3]") -> None:
    torch._check(x.dim() == 2 and x.shape[1] == 3, lambda: f"{name} must be {shape}, got {list(x.shape)}")


def _check_float(name: str, x: torch.Tensor) -> None:
    torch._check(x.dtype in (torch.float32, torch.float64), lambda: f"{name} must be float32 or float64")


def _check_csr(index: torch.Tensor, row_splits: torch.Tensor, num_out) -> None:
    torch._check(index.dtype == torch.int64 and index.dim() == 1,
                 lambda: "neighbors_index must be a 1-D int64 tensor")
    torch._check(row_splits.dtype == torch.int64 and row_splits.dim() == 1 and row_splits.shape[0] == num_out + 1,
                 lambda: f"neighbors_row_splits must be a 1-D int64 tensor of length num_out + 1 = {num_out + 1}")


@torch.library.register_fake("lfcc::radius_search")
def _radius_search_fake(points, queries, radius, ignore_query_point):
    _check_points("points", points)
    _check_points("queries", queries, "[M, 3]")
    torch._check(points.dtype == queries.dtype, lambda: "points and queries must share one dtype")
    _check_float("points", points)
    torch._check(math.isfinite(radius) and radius >= 0, lambda: f"radius must be finite and >= 0, got {radius}")
    ctx = torch.library.get_ctx()
    pairs = ctx.new_dynamic_size()
    return (
        queries.new_empty((queries.shape[0] + 1,), dtype=torch.int64),
        queries.new_empty((pairs,), dtype=torch.int64),
        queries.new_empty((pairs,)),
    )


def _taps(interpolation: str) -> int:
    return 1 if interpolation == "nearest" else 8


def _check_geometry_inputs(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits,
                           kernel_size, interpolation, mapping, window) -> None:
    torch._check(len(kernel_size) == 3, lambda: f"kernel_size must be (kz, ky, kx), got {len(kernel_size)} values")
    torch._check(min(kernel_size) >= 1, lambda: "kernel_size entries must be >= 1")
    for name, value, allowed in (("interpolation", interpolation, INTERPOLATIONS), ("mapping", mapping, MAPPINGS),
                                 ("window", window, WINDOWS)):
        torch._check(value in allowed, lambda: f"{name} must be {', '.join(allowed[:-1])} or {allowed[-1]}, got "
                     f"'{value}'")
    _check_points("inp_positions", inp_positions)
    _check_points("out_positions", out_positions)
    _check_float("positions", inp_positions)
    torch._check(out_positions.dtype == inp_positions.dtype and extents.dtype == inp_positions.dtype,
                 lambda: "positions and extents must share one dtype")
    torch._check(extents.numel() == 1 or (extents.dim() == 1 and extents.shape[0] == out_positions.shape[0]),
                 lambda: "extents must be a scalar or have one value per output point")
    _check_csr(neighbors_index, neighbors_row_splits, out_positions.shape[0])


@torch.library.register_fake("lfcc::cconv_geometry")
def _geometry_fake(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits,
                   kernel_size, interpolation, mapping, align_corners, window, normalize):
    _check_geometry_inputs(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits, kernel_size,
                           interpolation, mapping, window)
    shape = (neighbors_index.shape[0], _taps(interpolation))
    return inp_positions.new_empty(shape), inp_positions.new_empty(shape, dtype=torch.int32)


@torch.library.register_fake("lfcc::cconv_geometry_backward")
def _geometry_backward_fake(grad_corner_weight, inp_positions, out_positions, extents, neighbors_index,
                            neighbors_row_splits, kernel_size, interpolation, mapping, align_corners, window,
                            normalize):
    _check_geometry_inputs(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits, kernel_size,
                           interpolation, mapping, window)
    taps = _taps(interpolation)
    torch._check(grad_corner_weight.dim() == 2 and grad_corner_weight.shape[0] == neighbors_index.shape[0]
                 and grad_corner_weight.shape[1] == taps, lambda: f"grad_corner_weight must be [P, {taps}]")
    return torch.empty_like(inp_positions), torch.empty_like(out_positions), torch.empty_like(extents)


def _check_corners(corner_index, corner_weight, neighbors_index) -> None:
    torch._check(corner_index.dtype == torch.int32, lambda: "corner_index must be int32")
    torch._check(corner_index.dim() == 2 and corner_index.shape[0] == neighbors_index.shape[0]
                 and corner_weight.shape == corner_index.shape,
                 lambda: "corner_index and corner_weight must both be [P, C] with P = len(neighbors_index)")


def _check_apply_inputs(filters, inp_features, corner_index, corner_weight, neighbors_index,
                        neighbors_row_splits) -> None:
    torch._check(filters.dim() == 5, lambda: "filters must be [kz, ky, kx, Cin, Cout]")
    torch._check(inp_features.dim() == 2 and inp_features.shape[1] == filters.shape[3],
                 lambda: f"inp_features must be [Nin, Cin] with Cin = filters.shape[3] = {filters.shape[3]}")
    _check_float("filters", filters)
    torch._check(inp_features.dtype == filters.dtype and corner_weight.dtype == filters.dtype,
                 lambda: "filters, features and corner weights must share one dtype")
    _check_corners(corner_index, corner_weight, neighbors_index)
    _check_csr(neighbors_index, neighbors_row_splits, neighbors_row_splits.shape[0] - 1)


def _check_tap_order(corner_index, neighbors_row_splits, tap_splits, tap_weight, tap_neighbor) -> None:
    given = sum(t is not None for t in (tap_splits, tap_weight, tap_neighbor))
    if given == 0:
        return
    torch._check(given == 3, lambda: "tap_splits, tap_weight and tap_neighbor come together (cconv_tap_order's "
                 "three outputs)")
    E = corner_index.numel()
    torch._check(tap_splits.dtype == torch.int32 and tap_splits.dim() == 2
                 and tap_splits.shape[0] == neighbors_row_splits.shape[0] - 1,
                 lambda: "tap_splits must be int32 [Nq, taps + 1]")
    torch._check(tap_weight.dtype == torch.float32 and tap_weight.shape == (E,),
                 lambda: f"tap_weight must be float32 [P * C] = [{E}]")
    torch._check(tap_neighbor.dtype == torch.int32 and tap_neighbor.shape == (E,),
                 lambda: f"tap_neighbor must be int32 [P * C] = [{E}]")


@torch.library.register_fake("lfcc::cconv_tap_order")
def _tap_order_fake(corner_index, corner_weight, neighbors_index, neighbors_row_splits, taps):
    torch._check(taps >= 1, lambda: f"taps must be >= 1 (kz * ky * kx), got {taps}")
    torch._check(corner_weight.dtype == torch.float32,
                 lambda: f"a tap order serves float32 corner weights; got {corner_weight.dtype}")
    _check_corners(corner_index, corner_weight, neighbors_index)
    _check_csr(neighbors_index, neighbors_row_splits, neighbors_row_splits.shape[0] - 1)
    E = corner_index.numel()
    return (corner_index.new_empty((neighbors_row_splits.shape[0] - 1, taps + 1)), corner_weight.new_empty((E,)),
            corner_index.new_empty((E,)))


@torch.library.register_fake("lfcc::cconv_apply")
def _apply_fake(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits,
                bf16=False, tap_splits=None, tap_weight=None, tap_neighbor=None):
    _check_apply_inputs(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits)
    _check_tap_order(corner_index, neighbors_row_splits, tap_splits, tap_weight, tap_neighbor)
    torch._check(not bf16 or filters.dtype == torch.float32,
                 lambda: "bf16=True takes float32 filters, features and corner weights")
    return filters.new_empty((neighbors_row_splits.shape[0] - 1, filters.shape[4]))


@torch.library.register_fake("lfcc::cconv_apply_backward")
def _apply_backward_fake(grad_out, filters, inp_features, corner_index, corner_weight, neighbors_index,
                         neighbors_row_splits, output_mask, tap_splits=None, tap_weight=None, tap_neighbor=None):
    _check_apply_inputs(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits)
    _check_tap_order(corner_index, neighbors_row_splits, tap_splits, tap_weight, tap_neighbor)
    torch._check(grad_out.dim() == 2 and grad_out.shape[0] == neighbors_row_splits.shape[0] - 1
                 and grad_out.shape[1] == filters.shape[4], lambda: "grad_out must be [Nq, Cout]")
    return (
        torch.empty_like(filters) if output_mask[0] else None,
        torch.empty_like(inp_features) if output_mask[1] else None,
        torch.empty_like(corner_weight) if output_mask[2] else None,
    )


def _check_out_features(filters, out_features, neighbors_row_splits) -> None:
    nq = neighbors_row_splits.shape[0] - 1
    torch._check(out_features.dim() == 2 and out_features.shape[0] == nq and out_features.shape[1] == filters.shape[3],
                 lambda: f"out_features must be [Nq, Cin] = [{nq}, {filters.shape[3]}]")
    torch._check(out_features.dtype == filters.dtype, lambda: "out_features must share the filters' dtype")


@torch.library.register_fake("lfcc::cconv_apply_antisymmetric")
def _apply_antisymmetric_fake(filters, inp_features, out_features, corner_index, corner_weight, neighbors_index,
                              neighbors_row_splits):
    _check_apply_inputs(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits)
    _check_out_features(filters, out_features, neighbors_row_splits)
    return filters.new_empty((neighbors_row_splits.shape[0] - 1, filters.shape[4]))


@torch.library.register_fake("lfcc::cconv_apply_antisymmetric_backward")
def _apply_antisymmetric_backward_fake(grad_out, filters, inp_features, out_features, corner_index, corner_weight,
                                       neighbors_index, neighbors_row_splits, output_mask):
    _apply_antisymmetric_fake(filters, inp_features, out_features, corner_index, corner_weight, neighbors_index,
                              neighbors_row_splits)
    torch._check(grad_out.dim() == 2 and grad_out.shape[0] == neighbors_row_splits.shape[0] - 1
                 and grad_out.shape[1] == filters.shape[4], lambda: "grad_out must be [Nq, Cout]")
    return tuple(torch.empty_like(t) if need else None
                 for t, need in zip((filters, inp_features, out_features, corner_weight), output_mask))


@torch.library.register_fake("lfcc::panel_mm")
def _panel_mm_fake(a, b, c=None, avx512=True):
    torch._check(a.dim() == 2 and b.dim() == 2 and a.shape[1] == b.shape[0], lambda: "panel_mm takes a [M, K], b [K, N]")
    torch._check(a.dtype == torch.float32 and b.dtype == torch.float32, lambda: "panel_mm takes float32")
    torch._check(b.shape[1] % 16 == 0, lambda: "panel_mm needs N % 16 == 0")
    return a.new_empty((a.shape[0], b.shape[1]))


@torch.library.register_fake("lfcc::panel_mm_bf16")
def _panel_mm_bf16_fake(a, b):
    _panel_mm_fake(a.float(), b)
    torch._check(a.shape[1] % 2 == 0, lambda: "panel_mm_bf16 needs K even")
    return a.new_empty((a.shape[0], b.shape[1]))


_GEOMETRY_ARGS = ("kernel_size", "interpolation", "mapping", "align_corners", "window", "normalize")


def _geometry_setup(ctx, inputs, output):
    inp_positions, out_positions, extents, nbr, rs, *options = inputs
    ctx.save_for_backward(inp_positions, out_positions, extents, nbr, rs)
    ctx.options = options


def _geometry_backward(ctx, grad_corner_weight, grad_corner_index):
    inp_positions, out_positions, extents, nbr, rs = ctx.saved_tensors
    if grad_corner_weight is None:
        return (None,) * (5 + len(_GEOMETRY_ARGS))
    g_inp, g_out, g_ext = lib.cconv_geometry_backward(
        grad_corner_weight.contiguous(), inp_positions, out_positions, extents, nbr, rs, *ctx.options)
    need = ctx.needs_input_grad
    return (g_inp if need[0] else None, g_out if need[1] else None, g_ext if need[2] else None,
            None, None) + (None,) * len(_GEOMETRY_ARGS)


torch.library.register_autograd("lfcc::cconv_geometry", _geometry_backward, setup_context=_geometry_setup)


_APPLY_INPUTS = 10  # the schema's: six tensors, bf16, the three tensors of a tap order


def _apply_setup(ctx, inputs, output):
    tap_order = [t for t in inputs[7:] if t is not None]
    ctx.save_for_backward(*inputs[:6], *tap_order)
    ctx.bf16 = len(inputs) > 6 and bool(inputs[6])


def _apply_backward(ctx, grad_out):
    filters, feats, cidx, cw, nbr, rs, *tap_order = ctx.saved_tensors
    need = ctx.needs_input_grad
    mask = [bool(need[0]), bool(need[1]), bool(need[3])]
    if not any(mask):
        return (None,) * _APPLY_INPUTS
    if ctx.bf16:  # inference-only: a gradient of rounded GEMMs is not what training should follow
        raise Bf16BackwardError("lfcc::cconv_apply with bf16=True has no backward: train and take gradients in "
                                "fp32 (model.precision=fp32); bf16 is for eval, rollout and sweeps")
    g_w, g_f, g_cw = lib.cconv_apply_backward(grad_out.contiguous(), filters, feats, cidx, cw, nbr, rs, mask,
                                              *tap_order)
    return (g_w, g_f, None, g_cw) + (None,) * (_APPLY_INPUTS - 4)


torch.library.register_autograd("lfcc::cconv_apply", _apply_backward, setup_context=_apply_setup)


def _apply_antisymmetric_setup(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def _apply_antisymmetric_backward(ctx, grad_out):
    filters, feats, out_feats, cidx, cw, nbr, rs = ctx.saved_tensors
    need = ctx.needs_input_grad
    mask = [bool(need[0]), bool(need[1]), bool(need[2]), bool(need[4])]
    if not any(mask):
        return (None,) * 7
    g_w, g_f, g_h, g_cw = lib.cconv_apply_antisymmetric_backward(grad_out.contiguous(), filters, feats, out_feats,
                                                                 cidx, cw, nbr, rs, mask)
    return g_w, g_f, g_h, None, g_cw, None, None


torch.library.register_autograd("lfcc::cconv_apply_antisymmetric", _apply_antisymmetric_backward,
                                setup_context=_apply_antisymmetric_setup)
