// What the files of lfcc::cconv_apply's CPU kernels (semantics in cconv.h; the file map in
// csrc/README.md) share: the checked inputs, the raw pointers a patch row reads, how output rows are
// cut into blocks, and each path's entry point, which cconv_apply_cpu.cpp chooses between.
#pragma once

#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cstring>
#include <tuple>
#include <type_traits>

#include "panel_gemm.h"

namespace lfcc {
namespace detail {

// cconv_apply's inputs after check_apply (cconv_apply_cpu.cpp): W2d is the filters viewed as
// [taps * Cin, Cout], num_out the output rows, C the corners per pair.
struct ApplyInputs {
  at::Tensor W2d, feat, cidx, cw, nbr, rs;
  int64_t num_out, cin, cout, taps, C;
  at::Tensor tap_splits, tap_weight, tap_neighbor;  // cconv_tap_order's, or undefined
};

// The geometry's per-pair tensors: corner_index int32 and corner_weight, both [P, C] (cconv_apply_cpu.cpp).
void check_corners(const at::Tensor& corner_index, const at::Tensor& corner_weight, const at::Tensor& neighbors_index);

// block(blk, state) for blk in [0, n) on at::parallel_for's threads, each with its own state from
// make_state(), each claiming the next block when it finishes one: on a shared host a thread that
// is slowed for a while then takes fewer blocks instead of keeping the other waiting at the end.
// For blocks whose results do not depend on which thread ran them (the forwards).
template <typename MakeState, typename Block>
void parallel_blocks(int64_t n, const MakeState& make_state, const Block& block) {
  std::atomic<int64_t> next{0};
  at::parallel_for(0, n, 1, [&](int64_t, int64_t) {
    auto state = make_state();
    for (int64_t blk; (blk = next.fetch_add(1, std::memory_order_relaxed)) < n;) block(blk, state);
  });
}

inline int64_t rows_per_block(int64_t row_bytes) {
  return std::max<int64_t>(1, std::min<int64_t>(64, (int64_t(1) << 19) / std::max<int64_t>(row_bytes, 1)));
}

// Whether the fp32 GEMMs of a layer with n output columns run on panel_gemm.h's kernel.
template <typename T>
bool use_panels(int64_t n) {
  return std::is_same<T, float>::value && panel_gemm_preferred(n);
}

// Rows per block: rows_per_block, rounded down to whole register tiles for panel_gemm.
inline int64_t block_rows(bool panels, int64_t row_bytes) {
  if (!panels) return rows_per_block(row_bytes);
  const int64_t tile = panel_tile_rows();
  return std::max(tile, rows_per_block(row_bytes) / tile * tile);
}

// The row stride of a block of patch rows (row_length entries each) for panel_gemm: one cache line
// more where a row is a multiple of 4 KiB, so a tile's rows do not share one set of the L1 cache
// (taps * Cin = 64 * 96 or 64 * 64 floats are).
template <typename T = float>
int64_t patch_stride(bool panels, int64_t row_length) {
  constexpr int64_t line = 64 / sizeof(T);
  return panels && (row_length * sizeof(T)) % 4096 == 0 ? row_length + line : row_length;
}

// out_rows = patch[:rows] @ W with `patch` holding B rows (those past `rows` zeroed here). Every GEMM
// has B rows: MKL rounds a row differently when M < 4 (its small-M path), so a short tail block
// would make a row's value depend on how the output rows were split into calls; with a fixed M
// the chunked network (pipeline/model/cconv_net.py ChunkedGeometry) reproduces the whole frame's bits.
template <typename T>
void block_mm(T* patch, int64_t rows, int64_t B, int64_t KC, const at::Tensor& W, at::Tensor out_rows) {
  const auto opts = W.options();
  if (rows == B && out_rows.scalar_type() == W.scalar_type()) {
    at::mm_out(out_rows, at::from_blob(patch, {B, KC}, opts), W);
    return;
  }
  std::memset(patch + rows * KC, 0, sizeof(T) * (B - rows) * KC);
  out_rows.copy_(at::mm(at::from_blob(patch, {B, KC}, opts), W).narrow(0, 0, rows));
}

// The apply inputs the patch (and the features-first gather) reads, as raw pointers taken once per block.
template <typename T>
struct PatchSource {
  const int64_t *rs, *nbr;
  const int32_t* cidx;
  const T *cw, *feat;
  int64_t cin, C, taps;
  // the entries in tap order (cconv_tap_order), or nullptr: each row then sorts its own
  const int32_t *tap_splits = nullptr, *tap_neighbor = nullptr;
  const float* tap_weight = nullptr;
  explicit PatchSource(const ApplyInputs& in)
      : rs(in.rs.data_ptr<int64_t>()), nbr(in.nbr.data_ptr<int64_t>()), cidx(in.cidx.data_ptr<int32_t>()),
        cw(in.cw.data_ptr<T>()), feat(in.feat.data_ptr<T>()), cin(in.cin), C(in.C), taps(in.taps) {
    if (!in.tap_splits.defined()) return;
    tap_splits = in.tap_splits.data_ptr<int32_t>();
    tap_weight = in.tap_weight.data_ptr<float>();
    tap_neighbor = in.tap_neighbor.data_ptr<int32_t>();
  }
};

// The paths, T float or double. apply_patches_cpu.cpp: a patch of rows per block, then its GEMMs.
template <typename T>
void apply_forward(const ApplyInputs& in, at::Tensor& out);
template <typename T>
void apply_backward(const ApplyInputs& in, const at::Tensor& gout, bool need_w, bool need_f, bool need_cw,
                    at::Tensor& gW, at::Tensor& gF, at::Tensor& gCW);

// apply_bf16_cpu.cpp: the forward's GEMMs on bf16 operands (float32 inputs, inference only).
void apply_forward_bf16(const ApplyInputs& in, at::Tensor& out);

// apply_features_first_cpu.cpp: G = f @ W' first, then each output row gathers its pairs' products.
// Chosen where 4 Cout <= Cin: it wins for the network's last layer (64 -> 3) and loses for 96 -> 64,
// where the gather reads a [Nin, taps * Cout] array far larger than cache (csrc/README.md).
inline bool features_first(const ApplyInputs& in) { return 4 * in.cout <= in.cin; }
template <typename T>
void apply_forward_features_first(const ApplyInputs& in, at::Tensor& out);
template <typename T>
void apply_backward_features_first(const ApplyInputs& in, const at::Tensor& gout, bool need_w, bool need_f,
                                   bool need_cw, at::Tensor& gW, at::Tensor& gF, at::Tensor& gCW);

// cconv_apply_cpu.cpp: the kernels of lfcc::cconv_apply and its backward (also what the antisymmetric
// apply, apply_antisymmetric_cpu.cpp, runs its two terms on).
at::Tensor cconv_apply_cpu(const at::Tensor& filters, const at::Tensor& inp_features, const at::Tensor& corner_index,
                           const at::Tensor& corner_weight, const at::Tensor& neighbors_index,
                           const at::Tensor& neighbors_row_splits, bool bf16,
                           const c10::optional<at::Tensor>& tap_splits, const c10::optional<at::Tensor>& tap_weight,
                           const c10::optional<at::Tensor>& tap_neighbor);
std::tuple<at::Tensor, at::Tensor, at::Tensor> cconv_apply_backward_cpu(
    const at::Tensor& grad_out, const at::Tensor& filters, const at::Tensor& inp_features,
    const at::Tensor& corner_index, const at::Tensor& corner_weight, const at::Tensor& neighbors_index,
    const at::Tensor& neighbors_row_splits, std::array<bool, 3> output_mask, const c10::optional<at::Tensor>& tap_splits,
    const c10::optional<at::Tensor>& tap_weight, const c10::optional<at::Tensor>& tap_neighbor);

// cconv_tap_order_cpu.cpp: the kernel of lfcc::cconv_tap_order (registered in cconv_apply_cpu.cpp).
std::tuple<at::Tensor, at::Tensor, at::Tensor> cconv_tap_order_cpu(const at::Tensor& corner_index,
                                                                   const at::Tensor& corner_weight,
                                                                   const at::Tensor& neighbors_index,
                                                                   const at::Tensor& neighbors_row_splits, int64_t taps);

}  // namespace detail
}  // namespace lfcc
