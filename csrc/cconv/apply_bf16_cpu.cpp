// The bf16 forward of lfcc::cconv_apply (inference only; semantics in cconv.h) and the choice between
// its two routes. Each patch row is still built in fp32 (sums of many pairs), then rounded to bf16
// (from the registers, with AVX512-BF16).
//   - With AVX512-BF16 and no AMX (bf16_panels): the rows go into an L2-sized block, as in fp32,
//     multiplied there by panel_gemm_bf16's tiles (W packed once per call).
//   - Elsewhere (AMX, where oneDNN is far faster, or no native bf16): they go into a block of up to
//     16 MiB; W2d is rounded once per call; the block's GEMM runs on bf16 (oneDNN, multithreaded)
//     with fp32 accumulation and its [rows, Cout] result is widened into the fp32 output.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <vector>

#include "../cpu_features.h"
#include "apply_cpu.h"
#include "panel_gemm.h"
#include "patch_rows.h"

#ifdef LFCC_X86_64
#include <immintrin.h>
#endif

namespace lfcc {
namespace detail {
namespace {

// Whether the CPU rounds to bf16 itself (AVX512-BF16's vcvtneps2bf16, which flushes denormal
// inputs, |x| < 1.2e-38, to zero), as round_to_bf16 and the tap-ordered bf16 rows do.
bool native_bf16_rounding() { return cpu_reports().avx512bf16; }

// y = x rounded to bf16 (to nearest even), 16 at a time where native_bf16_rounding
#ifdef LFCC_X86_64
__attribute__((target("avx512f,avx512bf16"))) void round_to_bf16_avx512(const float* x, c10::BFloat16* y, int64_t n) {
  int64_t k = 0;
  for (; k + 16 <= n; k += 16)
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(y + k), reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(_mm512_loadu_ps(x + k))));
  for (; k < n; ++k) y[k] = c10::BFloat16(x[k]);
}
#endif
void round_to_bf16(const float* x, c10::BFloat16* y, int64_t n) {
#ifdef LFCC_X86_64
  if (native_bf16_rounding()) return round_to_bf16_avx512(x, y, n);
#endif
  for (int64_t k = 0; k < n; ++k) y[k] = c10::BFloat16(x[k]);
}

// The bf16 forward on oneDNN: a few large GEMMs, each multithreaded by oneDNN over a block of up to
// 16 MiB of bf16 patch whose rows are built in parallel. Not one single-threaded GEMM per L2-sized
// block, as fp32 runs them: at::mm then reorders W for AMX on every call (csrc/README.md).
void apply_forward_bf16_onednn(const ApplyInputs& in, at::Tensor& out) {
  const int64_t KC = in.taps * in.cin;
  const int64_t B = std::min(in.num_out, std::max<int64_t>(64, (int64_t(1) << 24) / (KC * sizeof(c10::BFloat16))));
  const auto W = in.W2d.to(at::kBFloat16);
  const PatchSource<float> src(in);
  const bool fast_rows = panel_gemm_supported();
  const bool native_rows = fast_rows && writes_whole_row(in.cin) && native_bf16_rounding();
  auto patch = at::empty({B, KC}, W.options());
  c10::BFloat16* P = patch.data_ptr<c10::BFloat16>();
  for (int64_t r0 = 0; r0 < in.num_out; r0 += B) {
    const int64_t rows = std::min(B, in.num_out - r0);
    at::parallel_for(0, rows, 16, [&](int64_t b, int64_t e) {
      TapOrder order;
      std::vector<float> row(native_rows ? 0 : KC);
      for (int64_t i = b; i < e; ++i) {
#ifdef LFCC_X86_64
        if (native_rows) {
          build_bf16_row(src, r0 + i, order, P + i * KC);
          continue;
        }
#endif
        if (!(fast_rows && writes_whole_row(in.cin))) std::fill(row.begin(), row.end(), 0.f);
        build_row_on<float>(src, r0 + i, row.data(), fast_rows, order);
        round_to_bf16(row.data(), P + i * KC, KC);
      }
    });
    out.narrow(0, r0, rows).copy_(at::mm(patch.narrow(0, 0, rows), W));
  }
}

#ifdef LFCC_X86_64
// Whether the bf16 forward runs as the fp32 one does, each L2-sized block of bf16 rows multiplied
// where it was built by panel_gemm_bf16 (AVX512-BF16 without AMX; Cin 64 or 96, Cout % 16 == 0).
bool bf16_panels(const ApplyInputs& in) {
  return panel_gemm_bf16_supported() && !cpu_features().amx_bf16 && writes_whole_row(in.cin) && in.cout % 16 == 0;
}

// The bf16 forward on bf16_panels: W packed once, blocks of rows in parallel, no patch in memory.
void apply_forward_bf16_panels(const ApplyInputs& in, at::Tensor& out) {
  const int64_t KC = in.taps * in.cin;
  const int64_t B = block_rows(true, KC * sizeof(c10::BFloat16));
  const int64_t ld = patch_stride<c10::BFloat16>(true, KC);
  const int64_t nblocks = (in.num_out + B - 1) / B;
  const at::Tensor Wp = pack_panels_bf16(in.W2d);
  const PatchSource<float> src(in);
  struct State {
    TapOrder order;
    std::vector<c10::BFloat16> patch;
  };
  parallel_blocks(
      nblocks, [&] { return State{TapOrder(), std::vector<c10::BFloat16>(B * ld)}; },
      [&](int64_t blk, State& st) {
        const int64_t r0 = blk * B, r1 = std::min(in.num_out, r0 + B);
        for (int64_t r = r0; r < r1; ++r) build_bf16_row(src, r, st.order, st.patch.data() + (r - r0) * ld);
        panel_gemm_bf16(st.patch.data(), ld, Wp.data_ptr<c10::BFloat16>(), KC, in.cout,
                        out.data_ptr<float>() + r0 * in.cout, in.cout, r1 - r0);
      });
}
#endif

}  // namespace

void apply_forward_bf16(const ApplyInputs& in, at::Tensor& out) {
#ifdef LFCC_X86_64
  if (bf16_panels(in)) return apply_forward_bf16_panels(in, out);
#endif
  apply_forward_bf16_onednn(in, out);
}

}  // namespace detail
}  // namespace lfcc
