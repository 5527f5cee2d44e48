// One row of cconv_apply's patch (the im2col matrix): patch[r, tap * Cin + ci] = sum over row r's pairs
// and corners of coef * f[nbr, ci]. The portable builders are here; the AVX2 / AVX-512 ones, which
// sum a row's entries tap by tap in registers, are in patch_rows_cpu.cpp. A row's entries are grouped
// by tap with sort_row_by_tap, per row or once per geometry (cconv_tap_order_cpu.cpp).
#pragma once

#include <ATen/ATen.h>

#include <algorithm>
#include <cstring>
#include <type_traits>
#include <vector>

#include "../cpu_features.h"
#include "apply_cpu.h"

namespace lfcc {
namespace detail {

// row r of the im2col matrix, added into `row` (zeroed by the caller); Cin > 0: a compile-time
// s.cin (the network's first layers have 3 and 4 channels), so its loop unrolls into registers
template <typename T, int Cin = 0>
inline void build_row(const PatchSource<T>& s, int64_t r, T* __restrict__ row) {
  const int64_t cin = Cin > 0 ? Cin : s.cin, C = s.C;
  for (int64_t p = s.rs[r]; p < s.rs[r + 1]; ++p) {
    const T* __restrict__ f = s.feat + s.nbr[p] * cin;
    for (int64_t c = 0; c < C; ++c) {
      const T w = s.cw[p * C + c];
      if (w == T(0)) continue;
      T* __restrict__ dst = row + int64_t(s.cidx[p * C + c]) * cin;
      for (int64_t k = 0; k < cin; ++k) dst[k] += w * f[k];
    }
  }
}

// A patch row's (pair, corner) entries grouped by tap: tap t's are [begin[t], begin[t + 1]) of w
// (their weights) and nbr (their neighbours), so that each tap's sum stays in registers and is stored
// once, instead of every entry being added into the row in memory (the row is 16 or 24 KiB, beside
// the neighbours' features in L1).
struct TapRow {
  const int32_t* begin;
  const float* w;
  const int32_t* nbr;
};

// Row r's entries sorted by tap into begin [taps + 1], w and nbr [the row's pairs * C]: a stable
// counting sort, so a tap's entries keep their (pair, corner) order and its sum the bits of build_row's.
// next: scratch of taps entries. Src: rs, nbr, cidx, cw (float32), C and taps, as PatchSource has them.
// The range check is one vectorised max, not a scalar compare-and-accumulate, and C = 8 (linear
// interpolation) a compile-time loop.
template <typename Src>
void sort_row_by_tap(const Src& s, int64_t r, int32_t* __restrict__ b, int32_t* __restrict__ nx,
                     float* __restrict__ wd, int32_t* __restrict__ nd) {
  const int64_t p0 = s.rs[r], np = s.rs[r + 1] - p0, C = s.C, n = np * C;
  const int32_t* __restrict__ ci = s.cidx + p0 * C;
  const float* __restrict__ cw = s.cw + p0 * C;
  const int64_t* __restrict__ nbr = s.nbr + p0;
  std::fill(b, b + s.taps + 1, 0);
  uint32_t top = 0;  // a max over unsigned values (vectorised): negative indices count as too large
  for (int64_t e = 0; e < n; ++e) top = std::max(top, uint32_t(ci[e]));
  TORCH_CHECK(n == 0 || top < uint32_t(s.taps), "corner_index must lie in [0, taps) = [0, ", s.taps,
              "): a geometry of another kernel_size?");
  for (int64_t e = 0; e < n; ++e) ++b[ci[e] + 1];
  for (int64_t t = 0; t < s.taps; ++t) b[t + 1] += b[t];
  std::copy(b, b + s.taps, nx);
  auto scatter = [&](auto corners) {
    constexpr int64_t K = decltype(corners)::value;
    const int64_t CC = K > 0 ? K : C;
    for (int64_t p = 0; p < np; ++p) {
      const int32_t j = int32_t(nbr[p]);
      for (int64_t c = 0; c < CC; ++c) {
        const int32_t k = nx[ci[p * CC + c]]++;
        wd[k] = cw[p * CC + c];
        nd[k] = j;
      }
    }
  };
  if (C == 8) scatter(std::integral_constant<int64_t, 8>());
  else scatter(std::integral_constant<int64_t, 0>());
}

// Row r's TapRow: cconv_tap_order's, else sorted into this scratch; the neighbours' features
// prefetched for the sums that follow.
struct TapOrder {
  std::vector<int32_t> begin, next, nbr;
  std::vector<float> w;

  TapRow row(const PatchSource<float>& s, int64_t r) {
    const int64_t p0 = s.rs[r];
    for (int64_t p = p0; p < s.rs[r + 1]; ++p)
      for (int64_t l = 0; l < s.cin; l += 16) __builtin_prefetch(s.feat + s.nbr[p] * s.cin + l);
    if (s.tap_splits) return {s.tap_splits + r * (s.taps + 1), s.tap_weight + p0 * s.C, s.tap_neighbor + p0 * s.C};
    const int64_t n = (s.rs[r + 1] - p0) * s.C;
    begin.resize(s.taps + 1);
    next.resize(s.taps);
    w.resize(n);
    nbr.resize(n);
    sort_row_by_tap(s, r, begin.data(), next.data(), w.data(), nbr.data());
    return {begin.data(), w.data(), nbr.data()};
  }
};

// Whether build_row_avx2 writes every entry of a row (so the row needs no zeroing).
inline bool writes_whole_row(int64_t cin) { return cin == 64 || cin == 96; }

#ifdef LFCC_X86_64
// A row in float32 on an AVX2 CPU (zeroed first unless writes_whole_row): Cin 64 and 96 by tap, 4 two
// taps per 8-wide FMA, 3 and others as build_row.
void build_row_avx2(const PatchSource<float>& s, int64_t r, float* __restrict__ row, TapOrder& order);

// A bf16 row of Cin 64 or 96 (writes_whole_row) on a CPU with AVX512-BF16: the tap sums rounded to
// bf16 (to nearest even) from the registers.
void build_bf16_row(const PatchSource<float>& s, int64_t r, TapOrder& order, c10::BFloat16* row);
#endif

// One patch row (zeroed by the caller unless fast_rows and writes_whole_row); fast_rows:
// build_row_avx2 (float32 on an AVX2 CPU; it keeps build_row for a Cin other than 64 and 96)
template <typename T>
inline void build_row_on(const PatchSource<T>& s, int64_t r, T* __restrict__ row, bool fast_rows, TapOrder& order) {
#ifdef LFCC_X86_64
  if constexpr (std::is_same<T, float>::value)
    if (fast_rows) return build_row_avx2(s, r, row, order);
#endif
  switch (s.cin) {
    case 3: return build_row<T, 3>(s, r, row);
    case 4: return build_row<T, 4>(s, r, row);
    default: return build_row<T>(s, r, row);
  }
}

// patch rows [r0, r1) of the im2col matrix, ld floats apart
template <typename T>
void build_patch(const ApplyInputs& in, int64_t r0, int64_t r1, int64_t ld, T* __restrict__ patch,
                 bool fast_rows = false) {
  const PatchSource<T> src(in);
  TapOrder order;
  if (!(fast_rows && writes_whole_row(in.cin))) std::memset(patch, 0, sizeof(T) * (r1 - r0) * ld);
  for (int64_t r = r0; r < r1; ++r) build_row_on<T>(src, r, patch + (r - r0) * ld, fast_rows, order);
}

}  // namespace detail
}  // namespace lfcc
