// Fixed-radius neighbour search.
//
// lfcc::radius_search(points [N,3], queries [M,3], radius, ignore_query_point)
//   -> row_splits [M+1] int64, indices [P] int64, sqdist [P] (points' dtype)
// Row m lists every point i with |points[i] - queries[m]|^2 <= radius^2 (inclusive,
// as Open3D's FixedRadiusSearch), except, if ignore_query_point, points whose
// coordinates equal the query's exactly. float32 or float64; N or M may be 0.
//
// Method: points are counting-sorted into a uniform grid of cells of edge >= radius
// (dense cell table when the box is small enough, else sorted keys and binary
// search), so a query reads 9 runs of 3 consecutive cells (x fastest). One pass over
// the candidates keeps each chunk's hits; the CSR lists are copied in after. Each row is
// computed independently, so the result does not depend on the thread count; a
// row is ordered by cell, then by point index.
#pragma once

#include <torch/types.h>

namespace lfcc {

std::tuple<at::Tensor, at::Tensor, at::Tensor> radius_search_cpu(const at::Tensor& points, const at::Tensor& queries,
                                                                 double radius, bool ignore_query_point);

}  // namespace lfcc
