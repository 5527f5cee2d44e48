"""Autograd and fake (meta) kernels of torch.ops.lfcc.*, registered through torch.library."""
from __future__ import annotations

import torch

lib = torch.ops.lfcc


@torch.library.register_fake("lfcc::radius_search")
def _radius_search_fake(points, queries, radius, ignore_query_point):
    ctx = torch.library.get_ctx()
    pairs = ctx.new_dynamic_size()
    return (
        queries.new_empty((queries.shape[0] + 1,), dtype=torch.int64),
        queries.new_empty((pairs,), dtype=torch.int64),
        queries.new_empty((pairs,)),
    )


def _taps(interpolation: str) -> int:
    return 1 if interpolation == "nearest" else 8


@torch.library.register_fake("lfcc::cconv_geometry")
def _geometry_fake(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits,
                   kernel_size, interpolation, mapping, align_corners, window, normalize):
    shape = (neighbors_index.shape[0], _taps(interpolation))
    return inp_positions.new_empty(shape), inp_positions.new_empty(shape, dtype=torch.int32)


@torch.library.register_fake("lfcc::cconv_geometry_backward")
def _geometry_backward_fake(grad_corner_weight, inp_positions, out_positions, extents, *args):
    return torch.empty_like(inp_positions), torch.empty_like(out_positions), torch.empty_like(extents)


@torch.library.register_fake("lfcc::cconv_apply")
def _apply_fake(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits):
    return filters.new_empty((neighbors_row_splits.shape[0] - 1, filters.shape[4]))


@torch.library.register_fake("lfcc::cconv_apply_backward")
def _apply_backward_fake(grad_out, filters, inp_features, corner_index, corner_weight, neighbors_index,
                         neighbors_row_splits, output_mask):
    return (
        torch.empty_like(filters) if output_mask[0] else None,
        torch.empty_like(inp_features) if output_mask[1] else None,
        torch.empty_like(corner_weight) if output_mask[2] else None,
    )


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


def _apply_setup(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def _apply_backward(ctx, grad_out):
    filters, feats, cidx, cw, nbr, rs = ctx.saved_tensors
    need = ctx.needs_input_grad
    mask = [bool(need[0]), bool(need[1]), bool(need[3])]
    if not any(mask):
        return (None,) * 6
    g_w, g_f, g_cw = lib.cconv_apply_backward(grad_out.contiguous(), filters, feats, cidx, cw, nbr, rs, mask)
    return g_w, g_f, None, g_cw, None, None


torch.library.register_autograd("lfcc::cconv_apply", _apply_backward, setup_context=_apply_setup)
