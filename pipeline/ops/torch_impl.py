"""Vectorised pure-PyTorch continuous convolution and radius search (any device, autograd).

Same semantics as the compiled kernels (csrc/cconv/cconv.h). Gradients come from
autograd; at the mapping's non-differentiable points they may differ from the
compiled op's convention, elsewhere they agree.
"""
from __future__ import annotations

import math

import torch

from pipeline.ops.geometry import Geometry, Neighbors, csr_rows
from pipeline.ops.options import ConvOptions

_ELEMENTS_PER_CHUNK = 1 << 24


def squared_norm(d: torch.Tensor) -> torch.Tensor:
    """|d|^2 over the last axis, rounded as the compiled ops round it (radius_search.h, "Rounding")."""
    return d[..., 0] * d[..., 0] + (d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])


def radius_search(points: torch.Tensor, queries: torch.Tensor, radius: float, ignore_query_point: bool) -> Neighbors:
    m, n = queries.shape[0], points.shape[0]
    step = max(1, _ELEMENTS_PER_CHUNK // max(n, 1))
    radius_t = torch.tensor(radius, dtype=points.dtype, device=points.device)
    r2 = radius_t * radius_t  # in the points' dtype, as the compiled op (not the dtype's rounding of radius**2)
    rows, cols, dists = [], [], []
    for s in range(0, m, step):
        q = queries[s:s + step]
        diff = points[None, :, :] - q[:, None, :]
        d2 = squared_norm(diff)
        mask = d2 <= r2
        if ignore_query_point:
            mask &= ~(diff == 0).all(dim=-1)
        r, c = torch.nonzero(mask, as_tuple=True)
        rows.append(r + s)
        cols.append(c)
        dists.append(d2[r, c])
    row = torch.cat(rows) if rows else torch.zeros(0, dtype=torch.int64, device=queries.device)
    index = torch.cat(cols) if cols else torch.zeros(0, dtype=torch.int64, device=queries.device)
    sqdist = torch.cat(dists) if dists else queries.new_zeros(0)
    counts = torch.bincount(row, minlength=m)
    row_splits = torch.cat([counts.new_zeros(1), torch.cumsum(counts, 0)])
    return Neighbors(row_splits, index, sqdist)


def _safe(x: torch.Tensor) -> torch.Tensor:
    return torch.where(x == 0, torch.ones_like(x), x)


def _volume_preserving(p: torch.Tensor) -> torch.Tensor:
    x, y, z = p.unbind(-1)
    r2 = x * x + y * y
    n2 = r2 + z * z
    origin = n2 < 1e-12
    n = torch.sqrt(torch.where(origin, torch.ones_like(n2), n2))
    cap = 1.25 * z * z > r2
    s_cap = torch.sqrt(3 * n / (n + z.abs()))
    s_mantle = n / torch.sqrt(torch.where(cap | origin, torch.ones_like(r2), r2))
    s = torch.where(cap, s_cap, s_mantle)
    X, Y = x * s, y * s
    Z = torch.where(cap, torch.copysign(n, z), 1.5 * z)
    rho2 = X * X + Y * Y
    axis = rho2 < 1e-12
    rho = torch.sqrt(torch.where(axis, torch.ones_like(rho2), rho2))
    x_major = Y.abs() <= X.abs()
    k = 4.0 / math.pi
    t1 = torch.copysign(rho, X)
    t2 = torch.copysign(rho, Y)
    Xc = torch.where(x_major, t1, t2 * k * torch.atan(X / _safe(Y)))
    Yc = torch.where(x_major, t1 * k * torch.atan(Y / _safe(X)), t2)
    zero = torch.zeros_like(Xc)
    Xc, Yc = torch.where(axis, zero, Xc), torch.where(axis, zero, Yc)
    q = 0.5 * torch.stack([Xc, Yc, Z], dim=-1)
    return torch.where(origin[:, None], torch.zeros_like(q), q)


def _radial(p: torch.Tensor) -> torch.Tensor:
    m = p.abs().amax(dim=-1)
    small = m < 1e-8
    n = torch.linalg.vector_norm(p, dim=-1)
    f = 0.5 * n / torch.where(small, torch.ones_like(m), m)
    return torch.where(small[:, None], torch.zeros_like(p), p * f[:, None])


def map_to_cube(p: torch.Tensor, mapping: str) -> torch.Tensor:
    if mapping == "ball_to_cube_volume_preserving":
        return _volume_preserving(p)
    if mapping == "ball_to_cube_radial":
        return _radial(p)
    return 0.5 * p


def grid_coordinates(q: torch.Tensor, kernel_size, align_corners: bool) -> torch.Tensor:
    K = torch.tensor(kernel_size[::-1], dtype=q.dtype, device=q.device)  # (Kx, Ky, Kz)
    if align_corners:
        return (q + 0.5) * (K - 1)
    half = torch.tensor([k // 2 - (0.5 if k % 2 == 0 else 0.0) for k in kernel_size[::-1]], dtype=q.dtype,
                        device=q.device)
    return q * K + half


def interpolate(u: torch.Tensor, kernel_size, interpolation: str) -> tuple[torch.Tensor, torch.Tensor]:
    kx, ky, kz = kernel_size[::-1]
    Kmax = torch.tensor([kx - 1, ky - 1, kz - 1], device=u.device)
    if interpolation == "nearest":
        r = torch.sign(u) * torch.floor(u.abs() + 0.5)  # half away from zero, as std::round
        i = torch.minimum(torch.clamp(r.long(), min=0), Kmax)
        idx = (i[:, 2] * ky + i[:, 1]) * kx + i[:, 0]
        return idx[:, None].to(torch.int32), torch.ones_like(u[:, :1])
    fl = torch.floor(u)
    if interpolation == "linear":
        i0 = torch.minimum(torch.clamp(fl.long(), min=0), Kmax)
        i1 = torch.minimum(i0 + 1, Kmax)
        f = torch.clamp(u - i0.to(u.dtype), 0.0, 1.0)
        in0 = in1 = torch.ones_like(i0, dtype=torch.bool)
    else:
        i0 = fl.long()
        i1 = i0 + 1
        f = u - fl
        in0 = (i0 >= 0) & (i0 <= Kmax)
        in1 = (i1 >= 0) & (i1 <= Kmax)
    idxs, ws = [], []
    for c in range(8):
        bits = [(c >> a) & 1 for a in range(3)]
        ii = [i1[:, a] if b else i0[:, a] for a, b in enumerate(bits)]
        inside = torch.ones_like(u[:, 0], dtype=torch.bool)
        w = torch.ones_like(u[:, 0])
        for a, b in enumerate(bits):
            inside = inside & (in1[:, a] if b else in0[:, a])
            w = w * (f[:, a] if b else 1 - f[:, a])
        idx = (ii[2] * ky + ii[1]) * kx + ii[0]
        idxs.append(torch.where(inside, idx, torch.zeros_like(idx)))
        ws.append(torch.where(inside, w, torch.zeros_like(w)))
    return torch.stack(idxs, dim=1).to(torch.int32), torch.stack(ws, dim=1)


def cconv_geometry(inp_positions, out_positions, extents, neighbors: Neighbors, options: ConvOptions):
    row = neighbors.rows
    d = inp_positions[neighbors.index] - out_positions[row]
    e = extents[row] if extents.dim() == 1 else extents
    e = e[:, None] if e.dim() == 1 else e
    q = map_to_cube(2 * d / e, options.mapping)
    u = grid_coordinates(q, options.kernel_size, options.align_corners)
    cidx, w = interpolate(u, options.kernel_size, options.interpolation)
    if options.window == "poly6":
        R = 0.5 * e
        t = 1 - squared_norm(d)[:, None] / (R * R)  # exactly 0 at |d| = R, as the compiled op
        a = torch.clamp(t, min=0) ** 3
    else:
        a = torch.ones_like(w[:, :1])
    cw = a * w
    if options.normalize:
        psi = torch.zeros(out_positions.shape[0], dtype=cw.dtype, device=cw.device).index_add(0, row, a[:, 0])
        cw = cw / torch.where(psi == 0, torch.ones_like(psi), psi)[row][:, None]
    return cidx, cw


def cconv_apply(filters: torch.Tensor, inp_features: torch.Tensor, geometry: Geometry,
                bf16: bool = False) -> torch.Tensor:
    """bf16: the patch GEMMs on bf16 operands (fp32 patch, result widened back), on every layer."""
    kz, ky, kx, cin, cout = filters.shape
    taps = kz * ky * kx
    nbr = geometry.neighbors
    num_out = nbr.row_splits.shape[0] - 1
    W = filters.reshape(taps * cin, cout)
    C = geometry.corner_index.shape[1]
    # rows in chunks so the patch and the per-pair contributions stay bounded in memory
    max_count = int(nbr.counts.max()) if num_out else 0
    rows_per_chunk = max(1, min(_ELEMENTS_PER_CHUNK // (taps * cin),
                                _ELEMENTS_PER_CHUNK // max(1, max_count * C * cin)))
    outs = []
    for r0 in range(0, num_out, rows_per_chunk):
        r1 = min(num_out, r0 + rows_per_chunk)
        p0, p1 = int(nbr.row_splits[r0]), int(nbr.row_splits[r1])
        counts = nbr.row_splits[r0 + 1:r1 + 1] - nbr.row_splits[r0:r1]
        row = csr_rows(counts)
        contrib = geometry.corner_weight[p0:p1, :, None] * inp_features[nbr.index[p0:p1]][:, None, :]
        flat = row[:, None] * taps + geometry.corner_index[p0:p1].long()
        patch = inp_features.new_zeros((r1 - r0) * taps, cin).index_add(0, flat.reshape(-1), contrib.reshape(-1, cin))
        patch = patch.view(r1 - r0, taps * cin)
        outs.append((patch.bfloat16() @ W.bfloat16()).to(W.dtype) if bf16 else patch @ W)
    return torch.cat(outs) if outs else filters.new_zeros(0, cout)


def cconv_apply_antisymmetric(filters: torch.Tensor, inp_features: torch.Tensor, out_features: torch.Tensor,
                              geometry: Geometry) -> torch.Tensor:
    """lfcc::cconv_apply_antisymmetric (csrc/cconv/cconv.h): two applies of A = (W - W mirrored) / 2, the second
    reading each row's own query features in place of its neighbours'."""
    A = 0.5 * (filters - filters.flip(0, 1, 2))
    nbr = geometry.neighbors
    own = geometry._replace(neighbors=nbr._replace(index=nbr.rows), tap_order=None)
    return cconv_apply(A, inp_features, geometry) + cconv_apply(A, out_features, own)
