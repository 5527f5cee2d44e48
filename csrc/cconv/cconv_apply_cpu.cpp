// lfcc::cconv_apply, its backward and lfcc::cconv_tap_order on the CPU (semantics in cconv.h): the
// inputs' checks, the choice of path and the kernels' registrations. The paths (apply_cpu.h):
//   - patches (apply_patches_cpu.cpp): per block of output rows a patch of im2col rows
//     (patch_rows.h), then its GEMMs; float32 and float64, forward and backward;
//   - features first (apply_features_first_cpu.cpp): G = f @ W' first, for 4 Cout <= Cin;
//   - bf16 (apply_bf16_cpu.cpp): the patches' forward with bf16 GEMMs, inference only.
#include <ATen/ATen.h>
#include <torch/library.h>

#include <array>
#include <tuple>

#include "apply_cpu.h"
#include "cconv.h"
#include "panel_gemm.h"

namespace lfcc {
namespace detail {

// The geometry's per-pair tensors: corner_index int32 and corner_weight, both [P, C].
void check_corners(const at::Tensor& corner_index, const at::Tensor& corner_weight, const at::Tensor& neighbors_index) {
  TORCH_CHECK(corner_index.scalar_type() == at::kInt, "corner_index must be int32");
  TORCH_CHECK(corner_index.dim() == 2 && corner_index.size(0) == neighbors_index.size(0) &&
                  corner_weight.sizes() == corner_index.sizes(),
              "corner_index and corner_weight must both be [P, C] with P = len(neighbors_index)");
}

namespace {

ApplyInputs check_apply(const at::Tensor& filters, const at::Tensor& inp_features, const at::Tensor& corner_index,
                        const at::Tensor& corner_weight, const at::Tensor& neighbors_index,
                        const at::Tensor& neighbors_row_splits) {
  TORCH_CHECK(filters.dim() == 5, "filters must be [kz, ky, kx, Cin, Cout]");
  TORCH_CHECK(inp_features.dim() == 2 && inp_features.size(1) == filters.size(3),
              "inp_features must be [Nin, Cin] with Cin = filters.shape[3] = ", filters.size(3));
  const auto dt = filters.scalar_type();
  TORCH_CHECK(dt == at::kFloat || dt == at::kDouble, "filters must be float32 or float64");
  TORCH_CHECK(inp_features.scalar_type() == dt && corner_weight.scalar_type() == dt,
              "filters, features and corner weights must share one dtype");
  check_corners(corner_index, corner_weight, neighbors_index);
  const int64_t nq = neighbors_row_splits.size(0) - 1;
  check_neighbors(neighbors_index, neighbors_row_splits, inp_features.size(0), nq);
  const int64_t taps = filters.size(0) * filters.size(1) * filters.size(2);
  // detached: the GEMMs below run inside an op that autograd already wraps
  return {filters.detach().contiguous().view({taps * filters.size(3), filters.size(4)}),
          inp_features.contiguous(),
          corner_index.contiguous(),
          corner_weight.contiguous(),
          neighbors_index,
          neighbors_row_splits,
          nq,
          filters.size(3),
          filters.size(4),
          taps,
          corner_index.size(1)};
}

// Attaches cconv_tap_order's tensors (all three or none) after checking they fit the geometry's shapes.
void attach_tap_order(ApplyInputs& in, const c10::optional<at::Tensor>& tap_splits,
                      const c10::optional<at::Tensor>& tap_weight, const c10::optional<at::Tensor>& tap_neighbor) {
  const int given = tap_splits.has_value() + tap_weight.has_value() + tap_neighbor.has_value();
  if (given == 0) return;
  TORCH_CHECK(given == 3, "tap_splits, tap_weight and tap_neighbor come together (cconv_tap_order's three outputs)");
  TORCH_CHECK(in.cw.scalar_type() == at::kFloat, "a tap order serves float32 corner weights; got ",
              in.cw.scalar_type());
  const int64_t E = in.cidx.numel();
  TORCH_CHECK(tap_splits->scalar_type() == at::kInt && tap_splits->dim() == 2 && tap_splits->size(0) == in.num_out &&
                  tap_splits->size(1) == in.taps + 1,
              "tap_splits must be int32 [Nq, taps + 1] = [", in.num_out, ", ", in.taps + 1, "]");
  TORCH_CHECK(tap_weight->scalar_type() == at::kFloat && tap_weight->dim() == 1 && tap_weight->size(0) == E,
              "tap_weight must be float32 [P * C] = [", E, "]");
  TORCH_CHECK(tap_neighbor->scalar_type() == at::kInt && tap_neighbor->dim() == 1 && tap_neighbor->size(0) == E,
              "tap_neighbor must be int32 [P * C] = [", E, "]");
  in.tap_splits = tap_splits->contiguous();
  in.tap_weight = tap_weight->contiguous();
  in.tap_neighbor = tap_neighbor->contiguous();
}

// The forward of Cin 3 (the obstacles' normals) as Cin 4 with a zero fourth channel where float32 rows of 4
// are built two taps per FMA (patch_rows_cpu.cpp; AVX2): the zero channel's columns add nothing to the
// GEMM's sums, and build_row's three scalar FMAs per corner ran the obstacle layer slower
// (csrc/README.md). Not for Cout 1, which as Cin 4 would run features first.
void widen_three_channels(ApplyInputs& in) {
  if (!(in.cin == 3 && in.cout > 1 && in.feat.scalar_type() == at::kFloat && panel_gemm_supported())) return;
  in.feat = at::constant_pad_nd(in.feat, {0, 1});
  in.W2d = at::constant_pad_nd(in.W2d.view({in.taps, 3, in.cout}), {0, 0, 0, 1}).view({in.taps * 4, in.cout});
  in.cin = 4;
}

}  // namespace

at::Tensor cconv_apply_cpu(const at::Tensor& filters, const at::Tensor& inp_features, const at::Tensor& corner_index,
                           const at::Tensor& corner_weight, const at::Tensor& neighbors_index,
                           const at::Tensor& neighbors_row_splits, bool bf16,
                           const c10::optional<at::Tensor>& tap_splits, const c10::optional<at::Tensor>& tap_weight,
                           const c10::optional<at::Tensor>& tap_neighbor) {
  auto in = check_apply(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits);
  attach_tap_order(in, tap_splits, tap_weight, tap_neighbor);
  TORCH_CHECK(!bf16 || filters.scalar_type() == at::kFloat, "bf16=True takes float32 filters, features and "
              "corner weights (it rounds them for the GEMMs); got ", filters.scalar_type());
  auto out = at::empty({in.num_out, in.cout}, filters.options());
  if (in.num_out == 0) return out;
  widen_three_channels(in);
  if (bf16 && !features_first(in)) {
    apply_forward_bf16(in, out);
    return out;
  }
  AT_DISPATCH_FLOATING_TYPES(filters.scalar_type(), "cconv_apply", [&] {
    if (features_first(in)) apply_forward_features_first<scalar_t>(in, out);
    else apply_forward<scalar_t>(in, out);
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> cconv_apply_backward_cpu(
    const at::Tensor& grad_out, const at::Tensor& filters, const at::Tensor& inp_features,
    const at::Tensor& corner_index, const at::Tensor& corner_weight, const at::Tensor& neighbors_index,
    const at::Tensor& neighbors_row_splits, std::array<bool, 3> output_mask, const c10::optional<at::Tensor>& tap_splits,
    const c10::optional<at::Tensor>& tap_weight, const c10::optional<at::Tensor>& tap_neighbor) {
  auto in = check_apply(filters, inp_features, corner_index, corner_weight, neighbors_index, neighbors_row_splits);
  attach_tap_order(in, tap_splits, tap_weight, tap_neighbor);
  TORCH_CHECK(grad_out.dim() == 2 && grad_out.size(0) == in.num_out && grad_out.size(1) == in.cout,
              "grad_out must be [Nq, Cout]");
  const auto gout = grad_out.detach().to(filters.scalar_type()).contiguous();
  auto gW = output_mask[0] ? at::zeros_like(filters) : at::Tensor();
  auto gF = output_mask[1] ? at::zeros_like(inp_features) : at::Tensor();
  auto gCW = output_mask[2] ? at::zeros_like(corner_weight) : at::Tensor();
  if (in.num_out > 0)
    AT_DISPATCH_FLOATING_TYPES(filters.scalar_type(), "cconv_apply_backward", [&] {
      auto kernel = features_first(in) ? apply_backward_features_first<scalar_t> : apply_backward<scalar_t>;
      kernel(in, gout, output_mask[0], output_mask[1], output_mask[2], gW, gF, gCW);
    });
  return {gW, gF, gCW};
}

}  // namespace detail

TORCH_LIBRARY_IMPL(lfcc, CPU, m) {
  m.impl("cconv_tap_order", &detail::cconv_tap_order_cpu);
  m.impl("cconv_apply", &detail::cconv_apply_cpu);
  m.impl("cconv_apply_backward", &detail::cconv_apply_backward_cpu);
}

}  // namespace lfcc
