// CPU kernels of lfcc::cconv_geometry and its backward (semantics in cconv.h).
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <atomic>
#include <cstring>
#include <type_traits>
#include <vector>

#include "../cpu_features.h"
#include "cconv.h"
#include "geometry_avx2.h"

namespace lfcc {

GeometryOptions parse_geometry_options(at::IntArrayRef kernel_size, c10::string_view interpolation,
                                       c10::string_view mapping, bool align_corners,
                                       c10::string_view window, bool normalize) {
  TORCH_CHECK(kernel_size.size() == 3, "kernel_size must be (kz, ky, kx), got ", kernel_size.size(),
              " values");
  GeometryOptions o{};
  for (int a = 0; a < 3; ++a) {
    TORCH_CHECK(kernel_size[2 - a] >= 1, "kernel_size entries must be >= 1");
    o.K[a] = static_cast<int>(kernel_size[2 - a]);
  }
  if (interpolation == "linear") o.interpolation = Interpolation::kLinear;
  else if (interpolation == "linear_border") o.interpolation = Interpolation::kLinearBorder;
  else if (interpolation == "nearest") o.interpolation = Interpolation::kNearest;
  else TORCH_CHECK(false, "interpolation must be linear, linear_border or nearest, got '", interpolation, "'");
  if (mapping == "ball_to_cube_volume_preserving") o.mapping = Mapping::kBallToCubeVolumePreserving;
  else if (mapping == "ball_to_cube_radial") o.mapping = Mapping::kBallToCubeRadial;
  else if (mapping == "identity") o.mapping = Mapping::kIdentity;
  else TORCH_CHECK(false, "mapping must be ball_to_cube_volume_preserving, ball_to_cube_radial or identity, got '",
                   mapping, "'");
  if (window == "poly6") o.window = true;
  else if (window == "none") o.window = false;
  else TORCH_CHECK(false, "window must be poly6 or none, got '", window, "'");
  o.align_corners = align_corners;
  o.normalize = normalize;
  return o;
}

void check_neighbors(const at::Tensor& neighbors_index, const at::Tensor& neighbors_row_splits,
                     int64_t num_inp, int64_t num_out) {
  TORCH_CHECK(neighbors_index.scalar_type() == at::kLong && neighbors_index.dim() == 1,
              "neighbors_index must be a 1-D int64 tensor");
  TORCH_CHECK(neighbors_row_splits.scalar_type() == at::kLong && neighbors_row_splits.dim() == 1 &&
                  neighbors_row_splits.size(0) == num_out + 1,
              "neighbors_row_splits must be a 1-D int64 tensor of length num_out + 1 = ", num_out + 1);
  TORCH_CHECK(neighbors_index.is_contiguous() && neighbors_row_splits.is_contiguous(),
              "neighbour tensors must be contiguous");
  const int64_t* rs = neighbors_row_splits.data_ptr<int64_t>();
  const int64_t P = neighbors_index.size(0);
  TORCH_CHECK(rs[0] == 0 && rs[num_out] == P, "neighbors_row_splits must start at 0 and end at len(neighbors_index)");
  // the kernels index input points with these: out-of-range values must not reach them. Checked in
  // parallel (every op call checks its lists); the first bad entry is then found for the message.
  const int64_t* idx = neighbors_index.data_ptr<int64_t>();
  std::atomic<bool> bad{false};
  at::parallel_for(0, num_out, 1 << 14, [&](int64_t b, int64_t e) {
    bool any = false;
    for (int64_t q = b; q < e; ++q) any |= rs[q] > rs[q + 1];
    if (any) bad = true;
  });
  at::parallel_for(0, P, 1 << 14, [&](int64_t b, int64_t e) {
    bool any = false;
    for (int64_t p = b; p < e; ++p) any |= idx[p] < 0 || idx[p] >= num_inp;
    if (any) bad = true;
  });
  if (!bad) return;
  for (int64_t q = 0; q < num_out; ++q)
    TORCH_CHECK(rs[q] <= rs[q + 1], "neighbors_row_splits must not decrease (row ", q, ")");
  for (int64_t p = 0; p < P; ++p)
    TORCH_CHECK(idx[p] >= 0 && idx[p] < num_inp, "neighbors_index[", p, "] = ", idx[p],
                " is out of range for ", num_inp, " input points");
}

namespace {

struct GeometryInputs {
  at::Tensor inp, out, ext, nbr, rs;
  int64_t num_out;
  bool per_query_extent;
};

GeometryInputs check_inputs(const at::Tensor& inp_positions, const at::Tensor& out_positions,
                            const at::Tensor& extents, const at::Tensor& neighbors_index,
                            const at::Tensor& neighbors_row_splits) {
  TORCH_CHECK(inp_positions.dim() == 2 && inp_positions.size(1) == 3, "inp_positions must be [N, 3]");
  TORCH_CHECK(out_positions.dim() == 2 && out_positions.size(1) == 3, "out_positions must be [N, 3]");
  const auto dt = inp_positions.scalar_type();
  TORCH_CHECK(dt == at::kFloat || dt == at::kDouble, "positions must be float32 or float64");
  TORCH_CHECK(out_positions.scalar_type() == dt && extents.scalar_type() == dt,
              "positions and extents must share one dtype");
  const int64_t nq = out_positions.size(0);
  TORCH_CHECK(extents.numel() == 1 || (extents.dim() == 1 && extents.size(0) == nq),
              "extents must be a scalar or have one value per output point");
  check_neighbors(neighbors_index, neighbors_row_splits, inp_positions.size(0), nq);
  return {inp_positions.contiguous(), out_positions.contiguous(), extents.contiguous(), neighbors_index,
          neighbors_row_splits, nq, extents.numel() != 1};
}

// psi normalisation of rows [b, e) (pair_geometry's a of pair p at a[p - rs[b]])
template <typename T>
void normalize_rows(const int64_t* rs, int64_t b, int64_t e, const T* a, int C, T* w) {
  for (int64_t q = b; q < e; ++q) {
    T psi = T(0);
    for (int64_t p = rs[q]; p < rs[q + 1]; ++p) psi += a[p - rs[b]];
    if (psi == T(0)) continue;
    const T inv = T(1) / psi;
    for (int64_t k = rs[q] * C; k < rs[q + 1] * C; ++k) w[k] *= inv;
  }
}

// The forward's inputs and outputs, as raw pointers
template <typename T>
struct ForwardData {
  const T *xi, *xq, *ext;
  const int64_t *nbr, *rs;
  int32_t* idx;
  T* w;
  ForwardData(const GeometryInputs& in, at::Tensor& cidx, at::Tensor& cw)
      : xi(in.inp.data_ptr<T>()), xq(in.out.data_ptr<T>()), ext(in.ext.data_ptr<T>()),
        nbr(in.nbr.data_ptr<int64_t>()), rs(in.rs.data_ptr<int64_t>()), idx(cidx.data_ptr<int32_t>()),
        w(cw.data_ptr<T>()) {}
};

#ifdef LFCC_X86_64
// geometry_forward<float> eight pairs at a time (geometry_avx2.h), with the same bits
void geometry_forward_avx2(const GeometryOptions& o, const GeometryInputs& in, at::Tensor& cidx, at::Tensor& cw) {
  const ForwardData<float> D(in, cidx, cw);
  const float *xi = D.xi, *xq = D.xq, *ext = D.ext;
  const int64_t *nbr = D.nbr, *rs = D.rs;
  at::parallel_for(0, in.num_out, 256, [&](int64_t b, int64_t e) {
    std::vector<float> a(o.normalize ? rs[e] - rs[b] : 0);  // each pair's window, for psi
    float d[3][8] = {}, ev[8] = {1, 1, 1, 1, 1, 1, 1, 1}, wg[8][8], ag[8];
    int32_t ig[8][8];
    int lanes = 0;
    int64_t p0 = rs[b];  // the group's first pair: a row's pairs are consecutive
    auto flush = [&] {
      avx2::geometry8(o, d, ev, wg, ig, ag);
      if (o.normalize) std::memcpy(a.data() + (p0 - rs[b]), ag, sizeof(float) * lanes);
      std::memcpy(D.w + p0 * 8, wg, sizeof(float) * 8 * lanes);
      std::memcpy(D.idx + p0 * 8, ig, sizeof(int32_t) * 8 * lanes);
      p0 += lanes;
      lanes = 0;
    };
    for (int64_t q = b; q < e; ++q) {
      const float extent = ext[in.per_query_extent ? q : 0];
      for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
        for (int j = 0; j < 3; ++j) d[j][lanes] = xi[nbr[p] * 3 + j] - xq[q * 3 + j];
        ev[lanes] = extent;
        if (++lanes == 8) flush();
      }
    }
    if (lanes > 0) flush();
    if (o.normalize) normalize_rows(rs, b, e, a.data(), 8, D.w);
  });
}
#endif

template <typename T>
void geometry_forward(const GeometryOptions& o, const GeometryInputs& in, at::Tensor& cidx, at::Tensor& cw) {
#ifdef LFCC_X86_64
  if (std::is_same<T, float>::value && cpu_features().avx2_fma && geometry8_covers(o))
    return geometry_forward_avx2(o, in, cidx, cw);
#endif
  const ForwardData<T> D(in, cidx, cw);
  const T *xi = D.xi, *xq = D.xq, *ext = D.ext;
  const int64_t *nbr = D.nbr, *rs = D.rs;
  int32_t* idx = D.idx;
  T* w = D.w;
  const int C = taps_per_point(o.interpolation);
  at::parallel_for(0, in.num_out, 256, [&](int64_t b, int64_t e) {
    PairGeometry<T> g;
    std::vector<T> a(o.normalize ? rs[e] - rs[b] : 0);  // each pair's window, for psi
    for (int64_t q = b; q < e; ++q) {
      const T extent = ext[in.per_query_extent ? q : 0];
      for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
        T d[3];
        for (int j = 0; j < 3; ++j) d[j] = xi[nbr[p] * 3 + j] - xq[q * 3 + j];
        pair_geometry(o, d, extent, false, g);
        for (int c = 0; c < C; ++c) {
          idx[p * C + c] = g.idx[c];
          w[p * C + c] = g.a * g.w[c];
        }
        if (o.normalize) a[p - rs[b]] = g.a;
      }
    }
    if (o.normalize) normalize_rows(rs, b, e, a.data(), C, w);
  });
}

template <typename T>
void geometry_backward(const GeometryOptions& o, const GeometryInputs& in, const at::Tensor& grad_cw,
                       at::Tensor& g_inp, at::Tensor& g_out, at::Tensor& g_ext) {
  const T* xi = in.inp.data_ptr<T>();
  const T* xq = in.out.data_ptr<T>();
  const T* ext = in.ext.data_ptr<T>();
  const int64_t* nbr = in.nbr.data_ptr<int64_t>();
  const int64_t* rs = in.rs.data_ptr<int64_t>();
  const T* G = grad_cw.data_ptr<T>();
  const int C = taps_per_point(o.interpolation);
  const int64_t P = in.nbr.size(0);
  std::vector<T> g_pair(P * 3);  // dL/dd per pair, scattered serially below (deterministic)
  T* go = g_out.data_ptr<T>();
  std::vector<T> g_ext_q(in.num_out, T(0));
  at::parallel_for(0, in.num_out, 256, [&](int64_t b, int64_t e) {
    PairGeometry<T> g;
    for (int64_t q = b; q < e; ++q) {
      const T extent = ext[in.per_query_extent ? q : 0];
      // psi and dL/dpsi need a first pass over the row
      T psi = T(1), dpsi = T(0);
      if (o.normalize) {
        T s = T(0), gh = T(0);
        for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
          T d[3];
          for (int j = 0; j < 3; ++j) d[j] = xi[nbr[p] * 3 + j] - xq[q * 3 + j];
          pair_geometry(o, d, extent, false, g);
          s += g.a;
          for (int c = 0; c < C; ++c) gh += G[p * C + c] * g.a * g.w[c];
        }
        if (s != T(0)) {
          psi = s;
          dpsi = -gh / (s * s);
        }
      }
      T gq[3] = {T(0), T(0), T(0)}, ge = T(0);
      for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
        T d[3];
        for (int j = 0; j < 3; ++j) d[j] = xi[nbr[p] * 3 + j] - xq[q * 3 + j];
        pair_geometry(o, d, extent, true, g);
        // dL/da (a enters each tap and psi) and dL/dw_c
        T dLda = o.window ? dpsi : T(0);
        T gd[3] = {T(0), T(0), T(0)};
        for (int c = 0; c < C; ++c) {
          const T Gc = G[p * C + c] / psi;
          dLda += Gc * g.w[c];
          for (int j = 0; j < 3; ++j) gd[j] += Gc * g.a * g.dw[c * 3 + j];
        }
        for (int j = 0; j < 3; ++j) {
          gd[j] += dLda * g.da[j];
          g_pair[p * 3 + j] = gd[j];
          gq[j] -= gd[j];
          ge -= gd[j] * d[j];
        }
      }
      for (int j = 0; j < 3; ++j) go[q * 3 + j] = gq[j];
      g_ext_q[q] = ge / extent;  // coef depends on d only through d / extent
    }
  });
  T* gi = g_inp.data_ptr<T>();
  for (int64_t p = 0; p < P; ++p)
    for (int j = 0; j < 3; ++j) gi[nbr[p] * 3 + j] += g_pair[p * 3 + j];
  T* gx = g_ext.data_ptr<T>();
  if (in.per_query_extent) {
    for (int64_t q = 0; q < in.num_out; ++q) gx[q] = g_ext_q[q];
  } else {
    T s = T(0);
    for (int64_t q = 0; q < in.num_out; ++q) s += g_ext_q[q];
    gx[0] = s;
  }
}

std::tuple<at::Tensor, at::Tensor> cconv_geometry_cpu(const at::Tensor& inp_positions, const at::Tensor& out_positions,
                                                      const at::Tensor& extents, const at::Tensor& neighbors_index,
                                                      const at::Tensor& neighbors_row_splits,
                                                      at::IntArrayRef kernel_size, c10::string_view interpolation,
                                                      c10::string_view mapping, bool align_corners,
                                                      c10::string_view window, bool normalize) {
  const auto o = parse_geometry_options(kernel_size, interpolation, mapping, align_corners, window, normalize);
  const auto in = check_inputs(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits);
  const int C = taps_per_point(o.interpolation);
  const int64_t P = neighbors_index.size(0);
  auto cidx = at::empty({P, C}, inp_positions.options().dtype(at::kInt));
  auto cw = at::empty({P, C}, inp_positions.options());
  AT_DISPATCH_FLOATING_TYPES(inp_positions.scalar_type(), "cconv_geometry",
                             [&] { geometry_forward<scalar_t>(o, in, cidx, cw); });
  return {cw, cidx};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> cconv_geometry_backward_cpu(
    const at::Tensor& grad_corner_weight, const at::Tensor& inp_positions, const at::Tensor& out_positions,
    const at::Tensor& extents, const at::Tensor& neighbors_index, const at::Tensor& neighbors_row_splits,
    at::IntArrayRef kernel_size, c10::string_view interpolation, c10::string_view mapping, bool align_corners,
    c10::string_view window, bool normalize) {
  const auto o = parse_geometry_options(kernel_size, interpolation, mapping, align_corners, window, normalize);
  const auto in = check_inputs(inp_positions, out_positions, extents, neighbors_index, neighbors_row_splits);
  const int C = taps_per_point(o.interpolation);
  TORCH_CHECK(grad_corner_weight.dim() == 2 && grad_corner_weight.size(0) == neighbors_index.size(0) &&
                  grad_corner_weight.size(1) == C,
              "grad_corner_weight must be [P, ", C, "]");
  const auto G = grad_corner_weight.to(inp_positions.scalar_type()).contiguous();
  auto g_inp = at::zeros_like(in.inp);
  auto g_out = at::zeros_like(in.out);
  auto g_ext = at::zeros_like(in.ext);
  AT_DISPATCH_FLOATING_TYPES(inp_positions.scalar_type(), "cconv_geometry_backward",
                             [&] { geometry_backward<scalar_t>(o, in, G, g_inp, g_out, g_ext); });
  return {g_inp, g_out, g_ext.view(extents.sizes())};
}

}  // namespace

TORCH_LIBRARY_IMPL(lfcc, CPU, m) {
  m.impl("cconv_geometry", &cconv_geometry_cpu);
  m.impl("cconv_geometry_backward", &cconv_geometry_backward_cpu);
}

}  // namespace lfcc
