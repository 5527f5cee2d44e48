// lfcc::cconv_apply_antisymmetric and its backward on the CPU (semantics in cconv.h). The op is linear in
// the antisymmetric part A of the filters and in the features, so it is two runs of cconv_apply's kernels
// on A, with every path they choose (patches, features first, the register-tile GEMMs):
//   out = apply(A, f, pairs) + apply(A, h, pairs with each neighbour replaced by the row's own query),
// the second term reading h[q] once per pair of row q. Its backward is the two terms' backward summed;
// the filters' gradient is the antisymmetric part of A's, since dA/dW is that (linear, self-adjoint) map.
#include <ATen/ATen.h>
#include <torch/library.h>

#include <array>
#include <tuple>

#include "apply_cpu.h"

namespace lfcc {
namespace detail {
namespace {

// (W - W mirrored in its three spatial axes) / 2: with a symmetric grid and an odd mapping the mirrored tap
// is where -d lands, so this is (W(d) - W(-d)) / 2 (cconv.h).
at::Tensor antisymmetric_part(const at::Tensor& filters) {
  const auto W = filters.detach();
  return (W - W.flip({0, 1, 2})) * 0.5;
}

// [P] int64: the query (row) of every pair, the "neighbour" whose features the h term reads.
at::Tensor query_rows(const at::Tensor& neighbors_row_splits) {
  const int64_t nq = neighbors_row_splits.size(0) - 1;
  return at::repeat_interleave(neighbors_row_splits.slice(0, 1) - neighbors_row_splits.slice(0, 0, nq));
}

void check_out_features(const at::Tensor& filters, const at::Tensor& out_features,
                        const at::Tensor& neighbors_row_splits) {
  TORCH_CHECK(neighbors_row_splits.dim() == 1 && neighbors_row_splits.size(0) >= 1,
              "neighbors_row_splits must be a 1-D int64 tensor of length Nq + 1");
  const int64_t nq = neighbors_row_splits.size(0) - 1;
  TORCH_CHECK(filters.dim() == 5 && out_features.dim() == 2 && out_features.size(0) == nq &&
                  out_features.size(1) == filters.size(3),
              "out_features must be [Nq, Cin] = [", nq, ", ", filters.dim() == 5 ? filters.size(3) : -1, "]");
  TORCH_CHECK(out_features.scalar_type() == filters.scalar_type(), "out_features must share the filters' dtype");
}

const c10::optional<at::Tensor> kNone;

at::Tensor cconv_apply_antisymmetric_cpu(const at::Tensor& filters, const at::Tensor& inp_features,
                                         const at::Tensor& out_features, const at::Tensor& corner_index,
                                         const at::Tensor& corner_weight, const at::Tensor& neighbors_index,
                                         const at::Tensor& neighbors_row_splits) {
  check_out_features(filters, out_features, neighbors_row_splits);
  const auto A = antisymmetric_part(filters);
  auto out = cconv_apply_cpu(A, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits,
                             false, kNone, kNone, kNone);
  out += cconv_apply_cpu(A, out_features, corner_index, corner_weight, query_rows(neighbors_row_splits),
                         neighbors_row_splits, false, kNone, kNone, kNone);
  return out;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> cconv_apply_antisymmetric_backward_cpu(
    const at::Tensor& grad_out, const at::Tensor& filters, const at::Tensor& inp_features,
    const at::Tensor& out_features, const at::Tensor& corner_index, const at::Tensor& corner_weight,
    const at::Tensor& neighbors_index, const at::Tensor& neighbors_row_splits, std::array<bool, 4> output_mask) {
  check_out_features(filters, out_features, neighbors_row_splits);
  const bool need_w = output_mask[0], need_cw = output_mask[3];
  const auto A = antisymmetric_part(filters);
  auto f_term = cconv_apply_backward_cpu(grad_out, A, inp_features, corner_index, corner_weight, neighbors_index,
                                         neighbors_row_splits, {need_w, output_mask[1], need_cw}, kNone, kNone, kNone);
  at::Tensor gA = std::get<0>(f_term), gH, gCW = std::get<2>(f_term);
  if (need_w || output_mask[2] || need_cw) {
    auto h_term = cconv_apply_backward_cpu(grad_out, A, out_features, corner_index, corner_weight,
                                           query_rows(neighbors_row_splits), neighbors_row_splits,
                                           {need_w, output_mask[2], need_cw}, kNone, kNone, kNone);
    if (need_w) gA += std::get<0>(h_term);
    if (need_cw) gCW += std::get<2>(h_term);
    gH = std::get<1>(h_term);
  }
  return {need_w ? antisymmetric_part(gA) : at::Tensor(), std::get<1>(f_term), gH, gCW};
}

}  // namespace
}  // namespace detail

TORCH_LIBRARY_IMPL(lfcc, CPU, m) {
  m.impl("cconv_apply_antisymmetric", &detail::cconv_apply_antisymmetric_cpu);
  m.impl("cconv_apply_antisymmetric_backward", &detail::cconv_apply_antisymmetric_backward_cpu);
}

}  // namespace lfcc
