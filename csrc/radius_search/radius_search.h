// Fixed-radius neighbour search.
//
// lfcc::radius_search(points [N,3], queries [M,3], radius, ignore_query_point)
//   -> row_splits [M+1] int64, indices [P] int64, sqdist [P] (points' dtype)
// Row m lists every point i with |points[i] - queries[m]|^2 <= radius^2 (inclusive,
// as Open3D's FixedRadiusSearch), except, if ignore_query_point, points whose
// coordinates equal the query's exactly. float32 or float64; N or M may be 0.
//
// Rounding, the same in every path (this op, cconv's window, pipeline/ops/torch_impl.py
// and reference.py), so they agree on pairs within an ulp of the radius: everything in
// the points' dtype T; d = p - q per axis, |d|^2 = squared_norm(d) = dx*dx + (dy*dy +
// dz*dz), Open3D's (Eigen's) order, each operation rounded (setup.py builds with
// -ffp-contract=off: no fused multiply-adds); the test is |d|^2 <= T(radius) * T(radius),
// so a point at exactly T(radius) is found even where radius is not representable in T.
//
// Method: points are counting-sorted into a uniform grid of cells of edge >= radius
// (dense cell table when the box is small enough, else sorted keys and binary
// search), so a query reads 9 runs of 3 consecutive cells (x fastest); float32 on an AVX2 CPU
// tests 8 candidates per vector with the same operations (the same pairs, order and bits). One
// pass over the candidates keeps each chunk's hits; the CSR lists are copied in after. Each row is
// computed independently, so the result does not depend on the thread count; a
// row is ordered by cell, then by point index.
#pragma once

#include <torch/types.h>

namespace lfcc {

template <typename T>
inline T squared_norm(const T* d) {
  return d[0] * d[0] + (d[1] * d[1] + d[2] * d[2]);
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> radius_search_cpu(const at::Tensor& points, const at::Tensor& queries,
                                                                 double radius, bool ignore_query_point);

}  // namespace lfcc
