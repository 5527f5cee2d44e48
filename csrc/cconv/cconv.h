// Continuous convolution (Ummenhofer et al. 2020, eq. 7-9), split in two ops so the
// geometry of a step is computed once and shared by every layer on the same
// point sets and neighbour list.
//
//   out[q] = sum_{p in row q} sum_{c < C} coef[p, c] * W[tap[p, c]]^T f[nbr[p]]
//   coef[p, c] = a(d_p) w_c(u(d_p)) / psi_q,    d_p = x_nbr[p] - x_q
//
// lfcc::cconv_geometry(inp_positions [Nin,3], out_positions [Nq,3], extents [] or [Nq],
//     neighbors_index [P] int64, neighbors_row_splits [Nq+1] int64, kernel_size (kz,ky,kx),
//     interpolation "linear"|"linear_border"|"nearest",
//     mapping "ball_to_cube_volume_preserving"|"ball_to_cube_radial"|"identity",
//     align_corners, window "poly6"|"none", normalize)
//   -> corner_weight [P, C] (positions' dtype), corner_index [P, C] int32 (flat filter tap);
//   C = 8 (linear, linear_border) or 1 (nearest).
//   u = grid coordinate of Lambda(2 d / extent) (mapping.h, interpolation.h);
//   a = clamp((1 - |d|^2 / R^2)^3, 0, 1) with R = extent / 2 for "poly6", else 1; |d|^2 is
//   squared_norm (radius_search.h), R^2 = R * R in the positions' dtype: a = 0 exactly at |d| = R;
//   psi_q = sum of a over row q if normalize (Open3D: unchanged where psi_q == 0), else 1.
//   float32: the mapping's atan is atan_unit's polynomial (mapping.h); on an AVX2 CPU eight pairs run
//   per vector (geometry_avx2.h) with the scalar kernel's bits.
// lfcc::cconv_geometry_backward(grad_corner_weight, <the same inputs>)
//   -> grad_inp_positions [Nin,3], grad_out_positions [Nq,3], grad_extents (extents' shape).
//   Exact, through the mapping, the interpolation weights, the window and psi.
//
// lfcc::cconv_apply(filters [kz,ky,kx,Cin,Cout], inp_features [Nin,Cin], corner_index,
//     corner_weight, neighbors_index, neighbors_row_splits, bf16 = false) -> out [Nq, Cout]
//   Per block of output rows: a patch [rows, kz*ky*kx*Cin] built in cache, then one GEMM.
//   bf16 (float32 inputs only; for inference): the patch is built in fp32, then it and W are
//   rounded to bf16 and the GEMM accumulates in fp32. On a CPU with AVX512-BF16 and no AMX the
//   GEMM is ours (panel_gemm.h) and writes its fp32 sums; elsewhere it is oneDNN's, whose result
//   is rounded to bf16 once more before it is widened into the float32 output (ATen's CPU mm has
//   no bf16 -> fp32 form). Either way out carries ~2^-8 relative error per layer. Layers on the
//   features-first path (4 Cout <= Cin, e.g. 64 -> 3) ignore the flag and stay fp32.
//   Positions, geometry and search are untouched by it. It has no backward: autograd refuses
//   to differentiate a bf16 apply (pipeline/ops/registration.py); train in fp32.
//   tap_splits, tap_weight, tap_neighbor (optional, all three or none): cconv_tap_order's for this
//   geometry. Float32 rows of 64 or 96 channels (AVX2) sum each tap's entries in order; given these, they
//   read them instead of sorting each row again (the same sums, the same bits). Their values are
//   trusted as corner_index's are: make them with cconv_tap_order from the same corner weights.
// lfcc::cconv_apply_backward(grad_out, <the same inputs but bf16>, output_mask[3], <the tap order>)
//   -> grad_filters, grad_inp_features, grad_corner_weight (undefined where not asked).
// lfcc::cconv_apply_antisymmetric(filters, inp_features [Nin,Cin], out_features [Nq,Cin], corner_index,
//     corner_weight, neighbors_index, neighbors_row_splits) -> out [Nq, Cout]
//   The momentum-conserving convolution of DMCF (Prantzos & Thuerey 2022), on the geometry above:
//   out[q] = sum_{p in row q} sum_c coef[p, c] * A[tap[p, c]]^T (f[nbr[p]] + h[q]),
//   A = (W - W mirrored in kz, ky and kx) / 2, h = out_features (the query points' own features).
//   With an odd mapping (all three are) and a grid symmetric about the centre, -d lands on the mirrored
//   grid coordinate, so the mirrored filter is W(-d) and A(-d) = -A(d): where inputs and queries are the
//   same points, h = f, the neighbour lists symmetric and a(d) = a(-d) (one scalar extent, no
//   normalisation), pair (q, j) adds -(what pair (j, q) adds), and the sum over q of out[q] is zero to
//   rounding. The op does not check those conditions (pipeline/ops/cconv.py refuses the options that break
//   them). Float32 and float64; no bf16 form and no tap order.
// lfcc::cconv_apply_antisymmetric_backward(grad_out, <the same inputs>, output_mask[4])
//   -> grad_filters, grad_inp_features, grad_out_features, grad_corner_weight (undefined where not asked).
// lfcc::cconv_tap_order(corner_index [P, C] int32, corner_weight [P, C] float32, neighbors_index,
//     neighbors_row_splits, taps = kz*ky*kx)
//   -> tap_splits [Nq, taps+1] int32, tap_weight [P*C] float32, tap_neighbor [P*C] int32: row q's entries
//   (pair p, corner c) stably sorted by tap, kept in the row's span [rs[q]*C, rs[q+1]*C); tap t's are
//   [rs[q]*C + tap_splits[q, t], rs[q]*C + tap_splits[q, t+1]), with their weights and neighbours. One
//   sort per step for the layers sharing a geometry (pipeline.ops.with_tap_order); neighbours < 2^31.
//
// dtypes: float32 or float64, the same for positions, extents, features and filters.
#pragma once

#include <torch/types.h>

#include <cstdint>

#include "../radius_search/radius_search.h"
#include "interpolation.h"
#include "mapping.h"

namespace lfcc {

struct GeometryOptions {
  int K[3];  // x, y, z
  Interpolation interpolation;
  Mapping mapping;
  bool align_corners;
  bool window;
  bool normalize;
};

GeometryOptions parse_geometry_options(at::IntArrayRef kernel_size, c10::string_view interpolation,
                                       c10::string_view mapping, bool align_corners,
                                       c10::string_view window, bool normalize);

template <typename T>
struct PairGeometry {
  int32_t idx[8];
  T w[8];
  T dw[8 * 3];  // dw/dd
  T a;
  T da[3];  // da/dd
};

// Geometry of one neighbour pair with relative position d and filter extent e.
template <typename T>
inline void pair_geometry(const GeometryOptions& o, const T* d, T e, bool grad, PairGeometry<T>& g) {
  const T inv_e = T(1) / e;
  T p[3], q[3], u[3], J[9], dwdu[8 * 3];
  for (int j = 0; j < 3; ++j) p[j] = T(2) * d[j] * inv_e;
  map_to_cube(o.mapping, p, q, grad ? J : nullptr);
  for (int a = 0; a < 3; ++a) u[a] = grid_coordinate(q[a], o.K[a], o.align_corners);
  interpolate(o.interpolation, u, o.K, g.idx, g.w, grad ? dwdu : nullptr);
  g.a = T(1);
  g.da[0] = g.da[1] = g.da[2] = T(0);
  if (o.window) {
    // r2 / R2 as Open3D forms it (its search's distance over (e/2)^2), so a pair at
    // exactly R gets t = 0, not the residue of a rounded 1/e
    const T R = T(0.5) * e, R2 = R * R;
    const T t = T(1) - squared_norm(d) / R2;
    g.a = t > T(0) ? t * t * t : T(0);
    if (grad && t > T(0))
      for (int j = 0; j < 3; ++j) g.da[j] = T(3) * t * t * (-T(2) * d[j] / R2);
  }
  if (!grad) return;
  T dudd[9];
  for (int a = 0; a < 3; ++a) {
    const T s = grid_scale<T>(o.K[a], o.align_corners) * T(2) * inv_e;
    for (int j = 0; j < 3; ++j) dudd[a * 3 + j] = s * J[a * 3 + j];
  }
  const int C = taps_per_point(o.interpolation);
  for (int c = 0; c < C; ++c)
    for (int j = 0; j < 3; ++j)
      g.dw[c * 3 + j] = dwdu[c * 3 + 0] * dudd[0 * 3 + j] + dwdu[c * 3 + 1] * dudd[1 * 3 + j] +
                        dwdu[c * 3 + 2] * dudd[2 * 3 + j];
}

void check_neighbors(const at::Tensor& neighbors_index, const at::Tensor& neighbors_row_splits,
                     int64_t num_inp, int64_t num_out);

}  // namespace lfcc
