"""Slow, obviously correct reference of the ops: loops over points, one formula per line.

Written from the specification (reference-notes §2-3, Open3D semantics) in float64 torch scalar
operations, so autograd through it gives reference gradients too. For tests only.
"""
from __future__ import annotations

import math

import torch

from pipeline.ops.options import ConvOptions


def ragged_scene(seed=0, n_inp=40, n_out=25, dtype=torch.float64):
    """Random points in the unit cube, the first 3 queries far from every input point (empty rows)."""
    g = torch.Generator().manual_seed(seed)
    inp = torch.rand(n_inp, 3, generator=g, dtype=dtype)
    out = torch.rand(n_out, 3, generator=g, dtype=dtype)
    out[:3] += 5.0
    return inp, out


def neighbour_lists(nb):
    """Each query's neighbour indices from a Neighbors' CSR (index, row_splits)."""
    rs = nb.row_splits.tolist()
    return [nb.index[rs[q]:rs[q + 1]].tolist() for q in range(len(rs) - 1)]


def radius_search(points, queries, radius, ignore_query_point=False):
    """List of neighbour-index lists, one per query, ascending.

    Each operation is rounded to the points' dtype (numpy scalars), in the order the
    compiled op uses (csrc/radius_search/radius_search.h, "Rounding").
    """
    pts, qs = points.detach().numpy(), queries.detach().numpy()
    r = pts.dtype.type(radius)
    result = []
    for q in qs:
        row = []
        for i, p in enumerate(pts):
            dx, dy, dz = p[0] - q[0], p[1] - q[1], p[2] - q[2]
            d2 = dx * dx + (dy * dy + dz * dz)
            if d2 <= r * r and not (ignore_query_point and (p == q).all()):
                row.append(i)
        result.append(row)
    return result


def _value(v) -> float:
    return float(v.detach()) if isinstance(v, torch.Tensor) else float(v)


def _sign(v):
    return 1.0 if _value(v) >= 0 else -1.0


def map_point(p, mapping):
    """Unit-ball coordinates p (3 scalar tensors) -> cube [-0.5, 0.5]^3."""
    x, y, z = p
    if mapping == "identity":
        return [0.5 * x, 0.5 * y, 0.5 * z]
    if mapping == "ball_to_cube_radial":
        m = max(abs(_value(x)), abs(_value(y)), abs(_value(z)))
        if m < 1e-8:
            return [x * 0, y * 0, z * 0]
        m = torch.stack([x.abs(), y.abs(), z.abs()]).max()
        n = torch.sqrt(x * x + y * y + z * z)
        return [0.5 * c * n / m for c in (x, y, z)]
    # volume preserving: ball -> cylinder -> cube (Griepentrog et al. 2008)
    if _value(x * x + y * y + z * z) < 1e-12:
        return [x * 0, y * 0, z * 0]
    n = torch.sqrt(x * x + y * y + z * z)
    if 1.25 * _value(z * z) > _value(x * x + y * y):
        s = torch.sqrt(3 * n / (n + z.abs()))
        x, y, z = x * s, y * s, _sign(z) * n
    else:
        s = n / torch.sqrt(x * x + y * y)
        x, y, z = x * s, y * s, 1.5 * z
    if _value(x * x + y * y) < 1e-12:
        x, y = x * 0, y * 0
    elif abs(_value(y)) <= abs(_value(x)):
        t = _sign(x) * torch.sqrt(x * x + y * y)
        x, y = t, t * (4 / math.pi) * torch.atan(y / x)
    else:
        t = _sign(y) * torch.sqrt(x * x + y * y)
        x, y = t * (4 / math.pi) * torch.atan(x / y), t
    return [0.5 * x, 0.5 * y, 0.5 * z]


def grid_coordinate(q, K, align_corners):
    if align_corners:
        return (q + 0.5) * (K - 1)
    return q * K + K // 2 - (0.5 if K % 2 == 0 else 0.0)


def taps(u, K, interpolation):
    """[(ix, iy, iz), weight] for grid coordinates u = (ux, uy, uz) and K = (Kx, Ky, Kz)."""
    if interpolation == "nearest":
        i = [min(max(int(math.floor(abs(_value(c)) + 0.5) * _sign(c)), 0), k - 1) for c, k in zip(u, K)]
        return [(tuple(i), torch.ones((), dtype=torch.float64))]
    corners = []
    for bz in (0, 1):
        for by in (0, 1):
            for bx in (0, 1):
                index, weight, inside = [], 1.0, True
                for c, k, b in zip(u, K, (bx, by, bz)):
                    lo = math.floor(_value(c))
                    if interpolation == "linear":
                        i0 = min(max(lo, 0), k - 1)
                        i = min(i0 + 1, k - 1) if b else i0
                        frac = torch.clamp(c - i0, 0.0, 1.0)
                    else:  # linear_border: zero outside the grid
                        i0 = lo
                        i = i0 + b
                        frac = c - i0
                        inside = inside and 0 <= i < k
                    index.append(i)
                    weight = weight * (frac if b else 1 - frac)
                if inside:
                    corners.append((tuple(index), weight))
    return corners


def window(d, e, options: ConvOptions):
    """a(d): poly6 on |d|^2 / (e/2)^2 (zero outside), or 1."""
    if options.window != "poly6":
        return torch.ones((), dtype=d.dtype)
    r2 = d[0] * d[0] + (d[1] * d[1] + d[2] * d[2])
    return torch.clamp(1 - r2 / ((e / 2) * (e / 2)), min=0) ** 3


def pair_taps(d, e, K, options: ConvOptions):
    """[(ix, iy, iz), weight] of the filter taps relative position d reaches (mapping, grid, interpolation)."""
    qc = map_point(list(2 * d / e), options.mapping)
    u = [grid_coordinate(c, k, options.align_corners) for c, k in zip(qc, K)]
    return taps(u, K, options.interpolation)


def continuous_conv(filters, inp_features, inp_positions, out_positions, extents, neighbors, options: ConvOptions):
    """out[q] = 1/psi sum_i a_i sum_taps w W[iz, iy, ix]^T f_i; neighbors: a list of index lists."""
    kz, ky, kx, _, cout = filters.shape
    K = (kx, ky, kz)
    ext = torch.as_tensor(extents, dtype=inp_positions.dtype)
    rows = []
    for q, nbrs in enumerate(neighbors):
        e = ext if ext.dim() == 0 else ext[q]
        total = torch.zeros(cout, dtype=filters.dtype)
        psi = 0.0
        for i in nbrs:
            d = inp_positions[i] - out_positions[q]
            a = window(d, e, options)
            psi = psi + a
            for (ix, iy, iz), w in pair_taps(d, e, K, options):
                total = total + a * w * (inp_features[i] @ filters[iz, iy, ix])
        if options.normalize and _value(psi) != 0:
            total = total / psi
        rows.append(total)
    return torch.stack(rows) if rows else filters.new_zeros(0, cout)


def filter_at(filters, d, e, options: ConvOptions):
    """W(d): the [Cin, Cout] filter interpolated at relative position d."""
    kz, ky, kx, cin, cout = filters.shape
    total = torch.zeros(cin, cout, dtype=filters.dtype)
    for (ix, iy, iz), w in pair_taps(d, e, (kx, ky, kz), options):
        total = total + w * filters[iz, iy, ix]
    return total


def antisymmetric_conv(filters, inp_features, out_features, inp_positions, out_positions, extent, neighbors,
                       options: ConvOptions):
    """out[q] = sum_i a_i A(d_i)^T (f_i + h_q) with A(d) = (W(d) - W(-d)) / 2, W(-d) evaluated at -d (no
    mirrored filter): DMCF's momentum-conserving convolution, one scalar extent."""
    cout = filters.shape[4]
    rows = []
    for q, nbrs in enumerate(neighbors):
        total = torch.zeros(cout, dtype=filters.dtype)
        for i in nbrs:
            d = inp_positions[i] - out_positions[q]
            A = (filter_at(filters, d, extent, options) - filter_at(filters, -d, extent, options)) / 2
            total = total + window(d, extent, options) * ((inp_features[i] + out_features[q]) @ A)
        rows.append(total)
    return torch.stack(rows) if rows else filters.new_zeros(0, cout)
