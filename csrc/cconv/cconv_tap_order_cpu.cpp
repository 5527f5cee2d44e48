// The CPU kernel of lfcc::cconv_tap_order (semantics in cconv.h): every row's entries sorted by tap
// (sort_row_by_tap, patch_rows.h) once per geometry, for the float32 applies on it to share instead of
// each sorting every row again. Registered with the apply's kernels in cconv_apply_cpu.cpp.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <limits>
#include <vector>

#include "apply_cpu.h"
#include "cconv.h"
#include "patch_rows.h"

namespace lfcc {
namespace detail {

std::tuple<at::Tensor, at::Tensor, at::Tensor> cconv_tap_order_cpu(const at::Tensor& corner_index,
                                                                   const at::Tensor& corner_weight,
                                                                   const at::Tensor& neighbors_index,
                                                                   const at::Tensor& neighbors_row_splits, int64_t taps) {
  TORCH_CHECK(taps >= 1, "taps must be >= 1 (kz * ky * kx), got ", taps);
  TORCH_CHECK(corner_weight.scalar_type() == at::kFloat, "a tap order serves float32 corner weights; got ",
              corner_weight.scalar_type());
  check_corners(corner_index, corner_weight, neighbors_index);
  const int64_t nq = neighbors_row_splits.size(0) - 1;
  TORCH_CHECK(nq >= 0, "neighbors_row_splits must have num_out + 1 entries");
  check_neighbors(neighbors_index, neighbors_row_splits, std::numeric_limits<int32_t>::max(), nq);
  const auto cidx = corner_index.contiguous();
  const auto cw = corner_weight.contiguous();
  struct {
    const int64_t *rs, *nbr;
    const int32_t* cidx;
    const float* cw;
    int64_t C, taps;
  } src{neighbors_row_splits.data_ptr<int64_t>(), neighbors_index.data_ptr<int64_t>(), cidx.data_ptr<int32_t>(),
        cw.data_ptr<float>(), corner_index.size(1), taps};
  auto splits = at::empty({nq, taps + 1}, cidx.options());
  auto weight = at::empty({cidx.numel()}, cw.options());
  auto neighbor = at::empty({cidx.numel()}, cidx.options());
  at::parallel_for(0, nq, 64, [&](int64_t b, int64_t e) {
    std::vector<int32_t> next(taps);
    for (int64_t r = b; r < e; ++r) {
      const int64_t e0 = src.rs[r] * src.C;
      sort_row_by_tap(src, r, splits.data_ptr<int32_t>() + r * (taps + 1), next.data(),
                      weight.data_ptr<float>() + e0, neighbor.data_ptr<int32_t>() + e0);
    }
  });
  return {splits, weight, neighbor};
}

}  // namespace detail
}  // namespace lfcc
