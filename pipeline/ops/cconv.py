"""Public face of the continuous convolution and neighbour search.

CPU tensors run the compiled kernels (torch.ops.lfcc.*); tensors on any other device
run the vectorised pure-PyTorch implementation (torch_impl) until kernels for that
device exist, with a one-time warning. `backend="torch"` forces the latter.

precision="bf16" (inference) runs the convolutions' GEMMs on bf16 operands with fp32
accumulation (csrc/cconv/cconv.h); where the CPU has no native bf16 (oneDNN's check) it falls
back to fp32 with a one-time warning, since emulated bf16 is slower than fp32.
"""
from __future__ import annotations

import functools
import math
import warnings

import torch
from torch import nn

from pipeline.ops import _ext, torch_impl
from pipeline.ops.geometry import Geometry, Neighbors, TapOrder
from pipeline.ops.options import ConvOptions, check_antisymmetric

_warned_devices: set[str] = set()
PRECISIONS = ("fp32", "bf16")
_warned_bf16: list[bool] = []  # one warning per process


@functools.cache
def bf16_supported() -> bool:
    """Whether this CPU has native bf16 GEMMs (AVX512-BF16 or AMX) that oneDNN uses."""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be fp32 or bf16; got {precision!r}")
    return precision


def effective_precision(precision: str, device: torch.device) -> str:
    """The precision a CPU apply runs at: bf16 only where the CPU has it natively (else fp32, warned once)."""
    if check_precision(precision) == "bf16" and device.type == "cpu" and not bf16_supported():
        if not _warned_bf16:
            _warned_bf16.append(True)
            warnings.warn("lfcc: this CPU has no native bf16 (AVX512-BF16/AMX); precision=bf16 runs in fp32",
                          stacklevel=3)
        return "fp32"
    return precision


def _use_compiled(t: torch.Tensor, backend: str) -> bool:
    if backend not in ("auto", "compiled", "torch"):
        raise ValueError(f"backend must be auto, compiled or torch; got {backend!r}")
    if backend == "torch":
        return False
    if t.device.type == "cpu":
        _ext.load()
        return True
    if backend == "compiled":
        raise ValueError(f"the compiled lfcc ops have no {t.device.type} kernels yet; use backend='auto' or 'torch'")
    if t.device.type not in _warned_devices:
        _warned_devices.add(t.device.type)
        warnings.warn(f"lfcc: no compiled {t.device.type} kernels yet; using the vectorised PyTorch "
                      "implementation (correct, slower)", stacklevel=3)
    return False


def _check_positions(name: str, x: torch.Tensor) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape [N, 3], got {list(x.shape)}")
    if x.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"{name} must be float32 or float64, got {x.dtype}")


def _check_finite(**tensors: torch.Tensor) -> None:
    for name, x in tensors.items():
        if not bool(torch.isfinite(x).all()):
            bad = int((~torch.isfinite(x)).any(dim=1).sum())
            raise ValueError(f"{name} has {bad} point(s) with non-finite coordinates (NaN or inf)")


def _check_same(kind: str, **tensors: torch.Tensor) -> None:
    values = {k: getattr(v, kind) for k, v in tensors.items()}
    if len(set(values.values())) > 1:
        listing = ", ".join(f"{k}: {v}" for k, v in values.items())
        raise ValueError(f"tensors must share one {kind}; got {listing}")


def radius_search(points: torch.Tensor, queries: torch.Tensor, radius: float,
                  ignore_query_point: bool = False, backend: str = "auto") -> Neighbors:
    """For each query, the points within `radius` (inclusive), as CSR neighbour lists.

    Args:
        points: Tensor of shape (N, 3), float32 or float64, finite: the points searched.
        queries: Tensor of shape (M, 3), the same dtype and device as points, finite.
        radius: positive finite float; a point at exactly `radius` is a neighbour (|d|^2 is rounded as
            csrc/radius_search/radius_search.h fixes, the same on every backend).
        ignore_query_point: leave out points identical to the query (a particle is not its own neighbour).
        backend: "auto" (compiled kernels on CPU, the PyTorch implementation elsewhere), "compiled" or "torch".

    Returns:
        Neighbors(row_splits, index, sqdist): row_splits of shape (M + 1,) int64, rising from 0 to P, so query
        q's neighbours are index[row_splits[q]:row_splits[q + 1]]; index of shape (P,) int64, the points
        ascending within each query; sqdist of shape (P,) in the points' dtype, their squared distances.
        No gradient flows through the search.

    Raises:
        TypeError / ValueError naming the argument for a wrong type, shape, dtype, device, a non-finite
        coordinate or radius.
    """
    _check_positions("points", points)
    _check_positions("queries", queries)
    _check_same("dtype", points=points, queries=queries)
    _check_same("device", points=points, queries=queries)
    _check_finite(points=points, queries=queries)
    radius = float(radius)
    if not math.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius must be a positive finite number, got {radius}")
    if _use_compiled(points, backend):
        return Neighbors(*torch.ops.lfcc.radius_search(points.detach(), queries.detach(), radius, ignore_query_point))
    return torch_impl.radius_search(points.detach(), queries.detach(), radius, ignore_query_point)


def _extents_tensor(extents, out_positions: torch.Tensor) -> torch.Tensor:
    e = torch.as_tensor(extents, dtype=out_positions.dtype, device=out_positions.device)
    if e.numel() != 1 and tuple(e.shape) != (out_positions.shape[0],):
        raise ValueError(f"extents must be a scalar or one value per output point ({out_positions.shape[0]}), "
                         f"got shape {list(e.shape)}")
    if not bool(torch.isfinite(e).all()) or bool((e <= 0).any()):
        raise ValueError("extents must be positive and finite")
    return e.reshape(()) if e.numel() == 1 else e


def restrict_to_radii(neighbors: Neighbors, radii: torch.Tensor) -> Neighbors:
    """Keep only pairs within each query's own radius (for per-query extents)."""
    counts, row = neighbors.counts, neighbors.rows
    r = radii.to(neighbors.sqdist.dtype)[row]
    keep = neighbors.sqdist <= r * r  # as radius_search compares
    new_counts = torch.zeros_like(counts).index_add_(0, row[keep], torch.ones_like(row[keep]))
    row_splits = torch.cat([counts.new_zeros(1), torch.cumsum(new_counts, 0)])
    return Neighbors(row_splits, neighbors.index[keep], neighbors.sqdist[keep])


def _check_neighbors(neighbors: Neighbors, num_inp: int, num_out: int) -> None:
    rs, idx = neighbors.row_splits, neighbors.index
    if rs.dtype != torch.int64 or idx.dtype != torch.int64:
        raise TypeError("neighbour row_splits and index must be int64 (as radius_search returns them)")
    if rs.shape != (num_out + 1,):
        raise ValueError(f"neighbour row_splits must have num_out + 1 = {num_out + 1} entries, got {list(rs.shape)}")
    if int(rs[0]) != 0 or int(rs[-1]) != idx.shape[0] or bool((rs[1:] < rs[:-1]).any()):
        raise ValueError("neighbour row_splits must rise from 0 to len(index)")
    if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= num_inp):
        raise ValueError(f"neighbour index out of range for {num_inp} input points")


def cconv_geometry(inp_positions: torch.Tensor, out_positions: torch.Tensor, extents,
                   neighbors: Neighbors, options: ConvOptions = ConvOptions(), backend: str = "auto") -> Geometry:
    """The filter taps and weights of every neighbour pair (mapping, interpolation, window and
    normalisation folded in); share the result between layers on the same point sets.

    Args:
        inp_positions: Tensor of shape (N, 3), float32 or float64, finite: the points carrying features.
        out_positions: Tensor of shape (M, 3), the same dtype and device: where the convolution is evaluated.
        extents: the filter ball's diameter: a positive float, or a Tensor of shape (M,) with one per output
            point; a pair farther apart than extent / 2 gets zero weight.
        neighbors: Neighbors of each output point among the input points (radius_search(inp_positions,
            out_positions, extent / 2)), row_splits of shape (M + 1,) and index of shape (P,), int64.
        options: ConvOptions (kernel_size (kz, ky, kx), interpolation, mapping, align_corners, window,
            normalize), Open3D's ContinuousConv semantics.
        backend: "auto", "compiled" or "torch".

    Returns:
        Geometry(neighbors, corner_index, corner_weight): corner_index of shape (P, C) int32, flat indices
        into the kz * ky * kx taps; corner_weight of shape (P, C) in the positions' dtype, C = 8 taps per pair
        (1 for nearest). Differentiable with respect to inp_positions, out_positions and extents.

    Raises:
        TypeError / ValueError naming the argument for a wrong type, shape, dtype, device, non-finite
        positions, non-positive extents or neighbour lists that do not fit the points.
    """
    _check_positions("inp_positions", inp_positions)
    _check_positions("out_positions", out_positions)
    _check_same("dtype", inp_positions=inp_positions, out_positions=out_positions)
    _check_same("device", inp_positions=inp_positions, out_positions=out_positions)
    _check_finite(inp_positions=inp_positions, out_positions=out_positions)
    _check_neighbors(neighbors, inp_positions.shape[0], out_positions.shape[0])
    e = _extents_tensor(extents, out_positions)
    if _use_compiled(inp_positions, backend):
        cw, cidx = torch.ops.lfcc.cconv_geometry(
            inp_positions, out_positions, e, neighbors.index, neighbors.row_splits, list(options.kernel_size),
            options.interpolation, options.mapping, options.align_corners, options.window, options.normalize)
    else:
        cidx, cw = torch_impl.cconv_geometry(inp_positions, out_positions, e, neighbors, options)
    return Geometry(neighbors, cidx, cw)


def with_tap_order(geometry: Geometry, options: ConvOptions = ConvOptions()) -> Geometry:
    """The geometry with its entries sorted by tap once (TapOrder), for several compiled float32 applies of
    64 or 96 input channels to share (each sorts them itself otherwise: the same sums, the same bits).
    Unchanged where nothing would read the order: weights not float32, not on the CPU, or a CPU whose
    kernels build rows without it (no AVX2, or ATEN_CPU_CAPABILITY=default)."""
    cw = geometry.corner_weight
    if cw.dtype != torch.float32 or cw.device.type != "cpu" or "avx2_fma" not in _ext.cpu_features():
        return geometry
    return sorted_by_tap(geometry, options)


def sorted_by_tap(geometry: Geometry, options: ConvOptions = ConvOptions()) -> Geometry:
    """The geometry with its entries sorted by tap (lfcc::cconv_tap_order), whether or not a kernel on this CPU
    reads the order; float32 CPU corner weights."""
    _ext.load()
    cw, nb, (kz, ky, kx) = geometry.corner_weight, geometry.neighbors, options.kernel_size
    splits, weight, neighbor = torch.ops.lfcc.cconv_tap_order(geometry.corner_index, cw.detach(), nb.index,
                                                              nb.row_splits, kz * ky * kx)
    return geometry._replace(tap_order=TapOrder(splits, weight, neighbor, cw, cw._version))


def _tap_order_args(geometry: Geometry) -> tuple:
    order = geometry.tap_order
    return (order.splits, order.weight, order.neighbor) if order and order.serves(geometry.corner_weight) else ()


def cconv_apply(filters: torch.Tensor, inp_features: torch.Tensor, geometry: Geometry,
                backend: str = "auto", precision: str = "fp32") -> torch.Tensor:
    """out[q] = sum over q's pairs and taps of weight * W[tap]^T f[neighbour]; filters [kz, ky, kx, Cin, Cout].

    precision: "fp32", or "bf16" for inference (float32 inputs; the GEMMs on bf16 operands, the output
    float32; see csrc/cconv/cconv.h; fp32 with a one-time warning on a CPU without native bf16). A bf16
    apply on the compiled kernels has no backward (a clear error if a gradient is asked for).
    """
    if filters.dim() != 5:
        raise ValueError(f"filters must have shape [kz, ky, kx, Cin, Cout], got {list(filters.shape)}")
    if inp_features.dim() != 2 or inp_features.shape[1] != filters.shape[3]:
        raise ValueError(f"inp_features must be [N, {filters.shape[3]}] to match filters, got {list(inp_features.shape)}")
    _check_same("dtype", filters=filters, inp_features=inp_features, corner_weight=geometry.corner_weight)
    _check_same("device", filters=filters, inp_features=inp_features, corner_weight=geometry.corner_weight)
    nbr = geometry.neighbors
    bf16 = effective_precision(precision, filters.device) == "bf16"
    if bf16 and filters.dtype != torch.float32:
        raise TypeError(f"precision='bf16' takes float32 filters and features, got {filters.dtype}")
    if _use_compiled(filters, backend):  # the op checks the neighbour indices itself, in parallel
        return torch.ops.lfcc.cconv_apply(filters, inp_features, geometry.corner_index, geometry.corner_weight,
                                          nbr.index, nbr.row_splits, bf16, *_tap_order_args(geometry))
    if nbr.index.numel() and int(nbr.index.max()) >= inp_features.shape[0]:
        raise ValueError("geometry refers to more input points than inp_features has")
    return torch_impl.cconv_apply(filters, inp_features, geometry, bf16)


def cconv_apply_antisymmetric(filters: torch.Tensor, inp_features: torch.Tensor, out_features: torch.Tensor,
                              geometry: Geometry, options: ConvOptions, backend: str = "auto") -> torch.Tensor:
    """The momentum-conserving convolution (DMCF, Prantzos & Thuerey 2022; csrc/cconv/cconv.h):
    out[q] = sum over q's pairs and taps of weight * A[tap]^T (f[neighbour] + h[q]), A = (W - W mirrored) / 2.

    Args:
        filters: Tensor (kz, ky, kx, Cin, Cout); only its antisymmetric part A acts (and gets gradients).
        inp_features: (N, Cin), the neighbours' f; out_features: (M, Cin), the query points' own h (the same
            tensor as inp_features where inputs and queries are the same points).
        geometry: cconv_geometry's, built with `options` and one scalar extent; options: checked here
            (check_antisymmetric: no nearest taps, no normalisation).
        backend: "auto", "compiled" or "torch".

    Where inputs and queries are the same points and h = f, pair (q, j) adds minus what pair (j, q) adds, so
    the outputs sum to zero over the points (to rounding). Float32 or float64; no bf16, no tap order.
    Differentiable in the filters, both features and (through the geometry) the positions.
    """
    try:
        check_antisymmetric(options)
    except ValueError as err:
        raise ValueError(f"cconv_apply_antisymmetric: {err}") from None
    if filters.dim() != 5:
        raise ValueError(f"filters must have shape [kz, ky, kx, Cin, Cout], got {list(filters.shape)}")
    nq, cin = geometry.neighbors.row_splits.shape[0] - 1, filters.shape[3]
    for name, x, rows in (("inp_features", inp_features, inp_features.shape[0]), ("out_features", out_features, nq)):
        if x.dim() != 2 or tuple(x.shape) != (rows, cin):
            raise ValueError(f"{name} must be [{rows}, {cin}] to match filters and geometry, got {list(x.shape)}")
    _check_same("dtype", filters=filters, inp_features=inp_features, out_features=out_features,
                corner_weight=geometry.corner_weight)
    _check_same("device", filters=filters, inp_features=inp_features, out_features=out_features,
                corner_weight=geometry.corner_weight)
    nbr = geometry.neighbors
    if _use_compiled(filters, backend):
        return torch.ops.lfcc.cconv_apply_antisymmetric(filters, inp_features, out_features, geometry.corner_index,
                                                        geometry.corner_weight, nbr.index, nbr.row_splits)
    if nbr.index.numel() and int(nbr.index.max()) >= inp_features.shape[0]:
        raise ValueError("geometry refers to more input points than inp_features has")
    return torch_impl.cconv_apply_antisymmetric(filters, inp_features, out_features, geometry)


class ContinuousConv(nn.Module):
    """Continuous convolution layer (paper eq. 7; Open3D ContinuousConv semantics):
    out[q] = sum over q's neighbours p of a(x_p, x_q) W(Lambda(x_p - x_q)) f[p] (+ bias).

    Args:
        in_channels, out_channels: feature widths Cin and Cout.
        kernel_size: (kz, ky, kx) filter taps; the kernel Parameter has shape (kz, ky, kx, Cin, Cout).
        extent: the filter ball's diameter (a float), used when forward gets no extents.
        interpolation, mapping, align_corners, window, normalize: ConvOptions (their defaults: the paper's).
        bias: add a learned bias of shape (Cout,).
        ignore_query_points: leave each output point out of its own neighbours when searching here.
        backend: "auto", "compiled" or "torch".
        init_scale: the kernel is initialised uniformly in [-init_scale, init_scale].
        precision: "fp32" or "bf16" (inference; see cconv_apply); an attribute, not part of the weights.
        antisymmetric: the momentum-conserving kernel (cconv_apply_antisymmetric); forward then takes the query
            points' features as out_features. It refuses a bias, bf16, nearest taps, normalisation and
            per-point extents, under which the pairs would not cancel.

    forward(inp_features, inp_positions, out_positions, extents=None, neighbors=None, geometry=None,
            out_features=None):
        inp_features: Tensor of shape (N, Cin); inp_positions: (N, 3); out_positions: (M, 3), one float dtype.
        extents: a float or a Tensor of shape (M,); defaults to the constructor's extent.
        neighbors: Neighbors from radius_search (shares a search); geometry: a Geometry from cconv_geometry
            (shares one step's geometry between layers; extents and neighbors are then not used).
        Otherwise the search (radius extent / 2) and the geometry are computed here.
        Returns a Tensor of shape (M, Cout), differentiable in the features, the kernel and (through the
        geometry) the positions and extents.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size=ConvOptions.kernel_size,
                 extent: float | None = None, interpolation: str = ConvOptions.interpolation,
                 mapping: str = ConvOptions.mapping, align_corners: bool = ConvOptions.align_corners,
                 window: str = ConvOptions.window, normalize: bool = ConvOptions.normalize, bias: bool = True,
                 ignore_query_points: bool = False, backend: str = "auto", init_scale: float = 0.05,
                 precision: str = "fp32", antisymmetric: bool = False):
        super().__init__()
        self.precision = check_precision(precision)
        self.options = ConvOptions(kernel_size=tuple(kernel_size), interpolation=interpolation, mapping=mapping,
                                   align_corners=align_corners, window=window, normalize=normalize)
        self.antisymmetric = antisymmetric
        if antisymmetric:
            _check_antisymmetric_layer(self.options, bias, precision)
        self.in_channels, self.out_channels = in_channels, out_channels
        self.extent, self.ignore_query_points, self.backend = extent, ignore_query_points, backend
        self.kernel = nn.Parameter(torch.empty(*self.options.kernel_size, in_channels, out_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        nn.init.uniform_(self.kernel, -init_scale, init_scale)

    def forward(self, inp_features, inp_positions, out_positions, extents=None, neighbors=None, geometry=None,
                out_features=None):
        if self.antisymmetric and out_features is None:
            raise ValueError("an antisymmetric ContinuousConv needs the query points' features: pass out_features=")
        if geometry is None:
            extents = self.extent if extents is None else extents
            if extents is None:
                raise ValueError("ContinuousConv needs an extent: pass extents= or set extent in the constructor")
            if self.antisymmetric and torch.as_tensor(extents).numel() != 1:
                raise ValueError("extents: the antisymmetric convolution takes one scalar extent (a pair's two "
                                 "directions must see the same filter), not one per output point")
            if neighbors is None:
                e = _extents_tensor(extents, out_positions).detach()
                radius = 0.5 * float(e.max()) if e.numel() else 1.0
                neighbors = radius_search(inp_positions, out_positions, radius, self.ignore_query_points, self.backend)
                if e.numel() > 1:
                    neighbors = restrict_to_radii(neighbors, 0.5 * e)
            geometry = cconv_geometry(inp_positions, out_positions, extents, neighbors, self.options, self.backend)
        if self.antisymmetric:
            return cconv_apply_antisymmetric(self.kernel, inp_features, out_features, geometry, self.options,
                                             self.backend)
        out = cconv_apply(self.kernel, inp_features, geometry, self.backend, self.precision)
        return out if self.bias is None else out + self.bias

    def extra_repr(self) -> str:
        o = self.options
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={o.kernel_size}, "
                f"interpolation={o.interpolation}, mapping={o.mapping}, window={o.window}, normalize={o.normalize}"
                + (", antisymmetric=True" if self.antisymmetric else ""))


def _check_antisymmetric_layer(options: ConvOptions, bias: bool, precision: str) -> None:
    """A ValueError naming the layer option under which an antisymmetric layer's pairs would not cancel."""
    check_antisymmetric(options)
    if bias:
        raise ValueError("bias=True is not supported by the antisymmetric convolution (a bias adds the same to "
                         "every point, so the outputs would not sum to zero); pass bias=False")
    if precision != "fp32":
        raise ValueError(f"precision={precision!r} is not supported by the antisymmetric convolution: it runs "
                         "in fp32 or fp64 (pass precision='fp32')")
