// The AVX2 and AVX-512 builders of patch_rows.h: rows of 64 and 96 channels summed tap by tap in
// registers (from their entries in tap order), in float32 or rounded to bf16 from the registers, and
// rows of 4 channels two taps per 8-wide FMA. Each adds a row's entries in build_row's order, so a row
// keeps build_row's bits. Compiled for their instruction sets by function attributes (cpu_features.h).
#include "patch_rows.h"

#ifdef LFCC_X86_64
#include <immintrin.h>

namespace lfcc {
namespace detail {
namespace {

// A row's tap sums from its entries in tap order, Cin = V * the vector's width: acc = each tap's sum
// over its entries, then store(t, acc).
template <typename Vec, int V, typename Set1, typename Load, typename Fma, typename Store>
__attribute__((always_inline)) inline void sum_taps(const PatchSource<float>& s, const TapRow& tr, Set1 set1, Load load,
                                                    Fma fma, Store store) {
  constexpr int width = sizeof(Vec) / sizeof(float);
  for (int64_t t = 0; t < s.taps; ++t) {
    Vec acc[V];
#pragma GCC unroll 16
    for (int v = 0; v < V; ++v) acc[v] = set1(0.f);
    for (int32_t k = tr.begin[t]; k < tr.begin[t + 1]; ++k) {
      const Vec w = set1(tr.w[k]);
      const float* __restrict__ f = s.feat + int64_t(tr.nbr[k]) * (width * V);
#pragma GCC unroll 16
      for (int v = 0; v < V; ++v) acc[v] = fma(w, load(f + width * v), acc[v]);
    }
    store(t, acc);
  }
}

// sum_taps on 8-wide AVX2 registers (Cin = 8 * V), each tap's sums handed to store(t, acc)
template <int V, typename Store>
__attribute__((target("avx2,fma"), always_inline)) inline void sum_taps_avx2(const PatchSource<float>& s,
                                                                             const TapRow& tr, Store store) {
  sum_taps<__m256, V>(
      s, tr, [](float x) AVX2_FMA { return _mm256_set1_ps(x); }, [](const float* p) AVX2_FMA { return _mm256_loadu_ps(p); },
      [](__m256 a, __m256 b, __m256 c) AVX2_FMA { return _mm256_fmadd_ps(a, b, c); }, store);
}

// sum_taps on 16-wide AVX-512 registers (Cin = 16 * V)
template <int V, typename Store>
__attribute__((target("avx512f"), always_inline)) inline void sum_taps_avx512(const PatchSource<float>& s,
                                                                              const TapRow& tr, Store store) {
  sum_taps<__m512, V>(
      s, tr, [](float x) AVX512F { return _mm512_set1_ps(x); }, [](const float* p) AVX512F { return _mm512_loadu_ps(p); },
      [](__m512 a, __m512 b, __m512 c) AVX512F { return _mm512_fmadd_ps(a, b, c); }, store);
}

// Row r of the im2col matrix, Cin = 8 * V, every tap written (no zeroing needed).
template <int V>
__attribute__((target("avx2,fma"))) void build_row_by_tap(const PatchSource<float>& s, int64_t r, TapOrder& order,
                                                          float* __restrict__ row) {
  const TapRow tr = order.row(s, r);
  sum_taps_avx2<V>(s, tr, [&](int64_t t, const __m256* acc) AVX2_FMA {
#pragma GCC unroll 16
    for (int v = 0; v < V; ++v) _mm256_storeu_ps(row + (t * V + v) * 8, acc[v]);
  });
}

// The same rounded to bf16 (to nearest even, as round_to_bf16) straight from the registers: a
// round trip through memory (two 32-byte stores read back as one 64-byte load) cannot be forwarded.
// Cin = 16 * V: AVX512-BF16 implies AVX-512, so these sums are 16-wide, half the instructions of
// 8-wide sums for the same FMAs in the same order (the same bits). fp32 keeps the 8-wide sums: there
// the GEMM reads the row back from memory and 16-wide sums gained nothing (csrc/README.md).
template <int V>
__attribute__((target("avx512f,avx512bf16"))) void build_row_by_tap_bf16(const PatchSource<float>& s, int64_t r,
                                                                         TapOrder& order,
                                                                         c10::BFloat16* __restrict__ row) {
  const TapRow tr = order.row(s, r);
  sum_taps_avx512<V>(s, tr, [&](int64_t t, const __m512* acc) AVX512_BF16 {
#pragma GCC unroll 16
    for (int v = 0; v < V; ++v)
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(row + (t * V + v) * 16),
                          reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(acc[v])));
  });
}

// Row r added into `row` for Cin 4 (the fluid's first layer), linear interpolation: a pair's corners
// c = 2m and 2m + 1 differ in x only, so where their taps are adjacent (all but a clamped border) one
// 8-wide FMA adds both, [w_2m x4, w_2m+1 x4] * [f, f]; each tap still gets one FMA per entry in
// (pair, corner) order, zero weights included, as the tap-ordered rows add them. That halves the
// loads and stores into the row, this loop's cost. (Not masked to 3 lanes for the obstacles' Cin 3:
// masked stores are slow on AMD's Zen 4; those run as Cin 4, cconv_apply_cpu.cpp.)
__attribute__((target("avx2,fma"))) void build_row_4_linear(const PatchSource<float>& s, int64_t r, float* __restrict__ row) {
  const int64_t p0 = s.rs[r], p1 = s.rs[r + 1];
  const int32_t* __restrict__ cidx = s.cidx;
  const float* __restrict__ cw = s.cw;
  const float* __restrict__ feat = s.feat;
  const int64_t* __restrict__ nbr = s.nbr;
  const __m256i lo = _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1);
  const __m256i two = _mm256_set1_epi32(2);
  for (int64_t p = p0; p < p1; ++p) {
    const __m256 f = _mm256_broadcast_ps(reinterpret_cast<const __m128*>(feat + nbr[p] * 4));
    const __m256 w8 = _mm256_loadu_ps(cw + p * 8);
    const int32_t* ci = cidx + p * 8;
    __m256i sel = lo;
#pragma GCC unroll 4
    for (int m = 0; m < 4; ++m) {
      const int32_t t0 = ci[2 * m], t1 = ci[2 * m + 1];
      const __m256 w = _mm256_permutevar8x32_ps(w8, sel);
      sel = _mm256_add_epi32(sel, two);
      if (t1 == t0 + 1) {
        float* dst = row + int64_t(t0) * 4;
        _mm256_storeu_ps(dst, _mm256_fmadd_ps(w, f, _mm256_loadu_ps(dst)));
      } else {
        float* d0 = row + int64_t(t0) * 4;
        _mm_storeu_ps(d0, _mm_fmadd_ps(_mm256_castps256_ps128(w), _mm256_castps256_ps128(f), _mm_loadu_ps(d0)));
        float* d1 = row + int64_t(t1) * 4;
        _mm_storeu_ps(d1, _mm_fmadd_ps(_mm256_extractf128_ps(w, 1), _mm256_castps256_ps128(f), _mm_loadu_ps(d1)));
      }
    }
  }
}
// Row r added into `row` for Cin 4: C = 8 as above, else C = 1 (nearest), one 4-wide FMA per pair.
__attribute__((target("avx2,fma"))) void build_row_4(const PatchSource<float>& s, int64_t r, float* __restrict__ row) {
  if (s.C == 8) return build_row_4_linear(s, r, row);
  for (int64_t p = s.rs[r]; p < s.rs[r + 1]; ++p) {
    const __m128 f = _mm_loadu_ps(s.feat + s.nbr[p] * 4);
    float* dst = row + int64_t(s.cidx[p]) * 4;
    _mm_storeu_ps(dst, _mm_fmadd_ps(_mm_set1_ps(s.cw[p]), f, _mm_loadu_ps(dst)));
  }
}

}  // namespace

void build_bf16_row(const PatchSource<float>& s, int64_t r, TapOrder& order, c10::BFloat16* row) {
  if (s.cin == 64) return build_row_by_tap_bf16<4>(s, r, order, row);
  return build_row_by_tap_bf16<6>(s, r, order, row);
}

void build_row_avx2(const PatchSource<float>& s, int64_t r, float* __restrict__ row, TapOrder& order) {
  switch (s.cin) {
    case 64: return build_row_by_tap<8>(s, r, order, row);
    case 96: return build_row_by_tap<12>(s, r, order, row);
    case 3: return build_row<float, 3>(s, r, row);
    case 4: return build_row_4(s, r, row);
    default: return build_row<float>(s, r, row);
  }
}

}  // namespace detail
}  // namespace lfcc

#endif
