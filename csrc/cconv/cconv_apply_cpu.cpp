// CPU kernels of lfcc::cconv_apply and its backward (semantics in cconv.h).
//
// Forward, per block of output rows sized to stay in L2: patch[r, tap*Cin + ci] =
// sum over the row's pairs and taps of coef * f[nbr, ci]; then out = patch @ W with
// W viewed as [taps*Cin, Cout] (one GEMM per block, single-threaded inside the
// parallel region). Backward: dPatch = gout @ W^T per block gives both the feature
// gradient (scattered into per-thread buffers) and the corner-weight gradient
// (dot products); the filter gradient is patch^T @ gout accumulated per thread.
// In fp32 on an AVX2 or AVX-512 CPU these GEMMs, and the features-first one, run on
// panel_gemm.h's register tiles (blocks of whole tiles; patch rows padded by patch_stride against
// L1 set conflicts); in float64 or elsewhere on at::mm (MKL). Where Cin is 64 or 96 a row's
// entries are first sorted by tap (TapOrder), so each tap's sum is built in registers; given
// cconv_tap_order's tensors (one sort per geometry, shared by its layers) the rows read those instead.
// Rows of 4 channels add two taps per 8-wide FMA (build_row_4); the forward of 3 channels runs as 4 with a
// zero channel. Forward blocks go to whichever thread is free (parallel_blocks).
//
// With far fewer output than input channels the work is cheaper the other way round
// ("features first"): G = f @ W' with W' = [Cin, taps*Cout], then out[q] = sum over
// pairs and taps of coef * G[nbr, tap, :]. The network's last layer (64 -> 3) is such a case
// (its float32 gather in SSE on x86-64).
//
// bf16 (inference only): each patch row is still built in fp32 (sums of many pairs), then
// rounded to bf16 (from the registers, with AVX512-BF16). With AVX512-BF16 and no AMX the rows go
// into an L2-sized block, as in fp32, multiplied there by panel_gemm_bf16's tiles (W packed once
// per call). Elsewhere (AMX, where oneDNN is far faster, or no native bf16) they go into a block of
// up to 16 MiB; W2d is rounded once per call; the block's GEMM runs on bf16 (oneDNN,
// multithreaded) with fp32 accumulation and its [rows, Cout] result is widened
// into the fp32 output. The features-first path stays fp32: its GEMM (K = Cin = 64, [Nin,
// taps*Cout]) is small, and the layer it serves is the one that writes dx.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

#include "cconv.h"
#include "panel_gemm.h"

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <cpuid.h>
#include <immintrin.h>
// A lambda does not inherit the target of the function it is written in: the lambdas inside targeted
// functions name it themselves, or a -march=native build on a CPU without the feature fails.
#define AVX2_FMA __attribute__((target("avx2,fma")))
#define AVX512F __attribute__((target("avx512f")))
#define AVX512_BF16 __attribute__((target("avx512f,avx512bf16")))
#endif

namespace lfcc {
namespace {

struct ApplyInputs {
  at::Tensor W2d, feat, cidx, cw, nbr, rs;
  int64_t num_out, cin, cout, taps, C;
  at::Tensor tap_splits, tap_weight, tap_neighbor;  // cconv_tap_order's, or undefined
};

// The geometry's per-pair tensors: corner_index int32 and corner_weight, both [P, C].
void check_corners(const at::Tensor& corner_index, const at::Tensor& corner_weight, const at::Tensor& neighbors_index) {
  TORCH_CHECK(corner_index.scalar_type() == at::kInt, "corner_index must be int32");
  TORCH_CHECK(corner_index.dim() == 2 && corner_index.size(0) == neighbors_index.size(0) &&
                  corner_weight.sizes() == corner_index.sizes(),
              "corner_index and corner_weight must both be [P, C] with P = len(neighbors_index)");
}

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

int64_t rows_per_block(int64_t row_bytes) {
  return std::max<int64_t>(1, std::min<int64_t>(64, (int64_t(1) << 19) / std::max<int64_t>(row_bytes, 1)));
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

// Whether the CPU rounds to bf16 itself (AVX512-BF16's vcvtneps2bf16, which flushes denormal
// inputs, |x| < 1.2e-38, to zero), as round_to_bf16 and the tap-ordered bf16 rows do.
bool native_bf16_rounding() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  static const bool cpu = __builtin_cpu_supports("avx512bf16");
  return cpu;
#else
  return false;
#endif
}

// y = x rounded to bf16 (to nearest even), 16 at a time where native_bf16_rounding
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("avx512f,avx512bf16"))) void round_to_bf16_avx512(const float* x, c10::BFloat16* y, int64_t n) {
  int64_t k = 0;
  for (; k + 16 <= n; k += 16)
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(y + k), reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(_mm512_loadu_ps(x + k))));
  for (; k < n; ++k) y[k] = c10::BFloat16(x[k]);
}
#endif
void round_to_bf16(const float* x, c10::BFloat16* y, int64_t n) {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (native_bf16_rounding()) return round_to_bf16_avx512(x, y, n);
#endif
  for (int64_t k = 0; k < n; ++k) y[k] = c10::BFloat16(x[k]);
}

// A patch row's (pair, corner) entries grouped by tap: tap t's are [begin[t], begin[t + 1]) of w
// (their weights) and nbr (their neighbours), so that each tap's sum stays in registers and is stored
// once: adding every entry into the row in memory instead made ~2 cycles of load, FMA and store per 8
// floats (the row is 16 or 24 KiB, beside the neighbours' features in L1).
struct TapRow {
  const int32_t* begin;
  const float* w;
  const int32_t* nbr;
};

// Row r's entries sorted by tap into begin [taps + 1], w and nbr [the row's pairs * C]: a stable
// counting sort, so a tap's entries keep their (pair, corner) order and its sum the bits of build_row's.
// next: scratch of taps entries. Src: rs, nbr, cidx, cw (float32), C and taps, as PatchSource has them.
// The range check is one vectorised max, and C = 8 (linear interpolation) a compile-time loop: the
// check's scalar compare-and-accumulate took a quarter of the sort's time.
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
bool writes_whole_row(int64_t cin) { return cin == 64 || cin == 96; }

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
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
// 8-wide sums for the same FMAs in the same order (the same bits); conv1 and conv2 ran 0.96x in bf16
// (in fp32, where the GEMM reads the row back from memory, 16-wide sums made no difference).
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

// A bf16 row of Cin 64 or 96 (writes_whole_row) on a CPU with AVX512-BF16.
void build_bf16_row(const PatchSource<float>& s, int64_t r, TapOrder& order, c10::BFloat16* row) {
  if (s.cin == 64) return build_row_by_tap_bf16<4>(s, r, order, row);
  return build_row_by_tap_bf16<6>(s, r, order, row);
}

// Row r added into `row` for Cin 4 (the fluid's first layer), linear interpolation: a pair's corners
// c = 2m and 2m + 1 differ in x only, so where their taps are adjacent (all but a clamped border) one
// 8-wide FMA adds both, [w_2m x4, w_2m+1 x4] * [f, f]; each tap still gets one FMA per entry in
// (pair, corner) order, zero weights included, as the tap-ordered rows add them. That halves the
// loads and stores into the row, this loop's cost: one 4-wide FMA per corner ran the layer 1.15x
// slower at 8k. (Masked to 3 lanes for the obstacles' Cin 3 it ran 1.2-1.4x slower than build_row:
// masked stores are slow on AMD's Zen 4.)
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

// A row in float32 (zeroed first unless writes_whole_row), Cin 64 and 96 by tap.
void build_row_avx2(const PatchSource<float>& s, int64_t r, float* __restrict__ row, TapOrder& order) {
  switch (s.cin) {
    case 64: return build_row_by_tap<8>(s, r, order, row);
    case 96: return build_row_by_tap<12>(s, r, order, row);
    case 3: return build_row<float, 3>(s, r, row);
    case 4: return build_row_4(s, r, row);
    default: return build_row<float>(s, r, row);
  }
}
#endif

// One patch row (zeroed by the caller unless fast_rows and writes_whole_row); fast_rows:
// build_row_avx2 (float32 on an AVX2 CPU; it keeps build_row for a Cin other than 64 and 96)
template <typename T>
inline void build_row_on(const PatchSource<T>& s, int64_t r, T* __restrict__ row, bool fast_rows, TapOrder& order) {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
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

// The forward's GEMMs in bf16 (see the top of this file); float32 inputs only. A few large GEMMs,
// each multithreaded by oneDNN over a block of up to 16 MiB of bf16 patch whose rows are built in
// parallel: one single-threaded GEMM per L2-sized block, as fp32 runs them, reordered W for AMX on
// every call and ran at ~5x the bf16 GEMM floor.
void apply_forward_bf16(const ApplyInputs& in, at::Tensor& out) {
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
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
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

// Whether the fp32 GEMMs of a layer with n output columns run on panel_gemm.h's kernel.
template <typename T>
bool use_panels(int64_t n) {
  return std::is_same<T, float>::value && panel_gemm_preferred(n);
}

// Rows per block: rows_per_block, rounded down to whole register tiles for panel_gemm.
int64_t block_rows(bool panels, int64_t row_bytes) {
  if (!panels) return rows_per_block(row_bytes);
  const int64_t tile = panel_tile_rows();
  return std::max(tile, rows_per_block(row_bytes) / tile * tile);
}

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
// Whether the CPU has AMX-BF16 (CPUID leaf 7, EDX bit 22), where oneDNN's large bf16 GEMMs win.
bool has_amx_bf16() {
  static const bool cpu = [] {
    unsigned a, b, c, d;
    return __get_cpuid_count(7, 0, &a, &b, &c, &d) && (d >> 22 & 1u);
  }();
  return cpu;
}

// Whether the bf16 forward runs as the fp32 one does, each L2-sized block of bf16 rows multiplied
// where it was built by panel_gemm_bf16 (AVX512-BF16 without AMX; Cin 64 or 96, Cout % 16 == 0).
bool bf16_panels(const ApplyInputs& in) {
  return panel_gemm_bf16_supported() && !has_amx_bf16() && writes_whole_row(in.cin) && in.cout % 16 == 0;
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

template <typename T>
void apply_forward(const ApplyInputs& in, at::Tensor& out) {
  const int64_t KC = in.taps * in.cin;
  const bool panels = use_panels<T>(in.cout);
  const int64_t B = block_rows(panels, KC * sizeof(T));
  const int64_t nblocks = (in.num_out + B - 1) / B;
  const at::Tensor Wp = panels ? pack_panels(in.W2d) : at::Tensor();
  const int64_t ld = patch_stride(panels, KC);
  parallel_blocks(
      nblocks, [&] { return std::vector<T>(B * ld); },
      [&](int64_t blk, std::vector<T>& patch) {
        const int64_t r0 = blk * B, r1 = std::min(in.num_out, r0 + B);
        build_patch<T>(in, r0, r1, ld, patch.data(), panels);
        if (panels)
          panel_gemm(reinterpret_cast<const float*>(patch.data()), ld, 1, Wp.data_ptr<float>(), KC, in.cout,
                     out.data_ptr<float>() + r0 * in.cout, in.cout, r1 - r0, false);
        else
          block_mm<T>(patch.data(), r1 - r0, B, KC, in.W2d, out.narrow(0, r0, r1 - r0));
      });
}

template <typename T>
void apply_backward(const ApplyInputs& in, const at::Tensor& gout, bool need_w, bool need_f, bool need_cw,
                    at::Tensor& gW, at::Tensor& gF, at::Tensor& gCW) {
  const int64_t KC = in.taps * in.cin, cin = in.cin, C = in.C;
  const bool panels = use_panels<T>(in.cout) && use_panels<T>(KC);
  const int64_t B = block_rows(panels, KC * sizeof(T));
  const int64_t nblocks = (in.num_out + B - 1) / B;
  const int nthreads = std::max(1, at::get_num_threads());
  const at::Tensor Wtp = panels && (need_f || need_cw) ? pack_panels(in.W2d.t()) : at::Tensor();
  const int64_t ld = patch_stride(panels, KC);
  const auto opts = in.W2d.options();
  // per-thread accumulators: blocks of rows share input points and filter taps
  at::Tensor gW_t = need_w ? at::zeros({nthreads, KC, in.cout}, opts) : at::Tensor();
  at::Tensor gF_t = need_f ? at::zeros({nthreads, in.feat.size(0), cin}, opts) : at::Tensor();
  const int64_t* rs = in.rs.data_ptr<int64_t>();
  const int64_t* nbr = in.nbr.data_ptr<int64_t>();
  const int32_t* cidx = in.cidx.data_ptr<int32_t>();
  const T* cw = in.cw.data_ptr<T>();
  const T* feat = in.feat.data_ptr<T>();
  T* gcw = need_cw ? gCW.data_ptr<T>() : nullptr;
  at::parallel_for(0, nblocks, 1, [&](int64_t b, int64_t e) {
    const int tid = at::get_thread_num();
    std::vector<T> buf(B * ld);
    std::vector<float> gout_panels(panels ? B * in.cout : 0);
    T* gf = need_f ? gF_t.select(0, tid).data_ptr<T>() : nullptr;
    for (int64_t blk = b; blk < e; ++blk) {
      const int64_t r0 = blk * B, r1 = std::min(in.num_out, r0 + B), rows = r1 - r0;
      auto bv = at::from_blob(buf.data(), {rows, KC}, {ld, 1}, opts);
      auto gv = gout.narrow(0, r0, rows);
      if (need_w) {
        build_patch<T>(in, r0, r1, ld, buf.data(), panels);
        auto gw = gW_t.select(0, tid);
        if (panels) {  // gW += patch^T @ gout: A = the patch read transposed, K = the block's rows
          const float* g = reinterpret_cast<const float*>(gv.data_ptr<T>());
          pack_panels(g, in.cout, rows, in.cout, gout_panels.data());
          panel_gemm(reinterpret_cast<const float*>(buf.data()), 1, ld, gout_panels.data(), rows, in.cout,
                     reinterpret_cast<float*>(gw.data_ptr<T>()), in.cout, KC, true);
        } else {
          at::addmm_out(gw, gw, bv.t(), gv);
        }
      }
      if (!(need_f || need_cw)) continue;
      if (panels)  // dPatch = gout @ W^T
        panel_gemm(reinterpret_cast<const float*>(gv.data_ptr<T>()), in.cout, 1, Wtp.data_ptr<float>(), in.cout,
                   KC, reinterpret_cast<float*>(buf.data()), ld, rows, false);
      else
        at::mm_out(bv, gv, in.W2d.t());
      for (int64_t r = r0; r < r1; ++r) {
        const T* __restrict__ drow = buf.data() + (r - r0) * ld;
        for (int64_t p = rs[r]; p < rs[r + 1]; ++p) {
          const int64_t i = nbr[p];
          const T* __restrict__ f = feat + i * cin;
          for (int64_t c = 0; c < C; ++c) {
            const T* __restrict__ d = drow + int64_t(cidx[p * C + c]) * cin;
            if (need_cw) {
              T s = T(0);
              for (int64_t k = 0; k < cin; ++k) s += d[k] * f[k];
              gcw[p * C + c] = s;
            }
            if (need_f) {
              const T w = cw[p * C + c];
              if (w == T(0)) continue;
              T* __restrict__ g = gf + i * cin;
              for (int64_t k = 0; k < cin; ++k) g[k] += w * d[k];
            }
          }
        }
      }
    }
  });
  if (need_w) gW.copy_(gW_t.sum(0).view(gW.sizes()));
  if (need_f) gF.copy_(gF_t.sum(0));
}

// W viewed as [Cin, taps * Cout]
at::Tensor features_first_filters(const ApplyInputs& in) {
  return in.W2d.view({in.taps, in.cin, in.cout}).permute({1, 0, 2}).reshape({in.cin, in.taps * in.cout});
}

// G = feat @ Wp in single-threaded GEMMs of a fixed 64 rows: a multithreaded mm splits the rows by
// their count, and MKL's AVX-512 kernels round a row by its place in the block, either giving a row
// bits that depend on which input points the call has. panel_gemm's rows do not; block_mm's tail
// is padded to the 64 rows.
template <typename T>
at::Tensor features_first_products(const ApplyInputs& in, const at::Tensor& Wp) {
  const int64_t n = in.feat.size(0), cin = in.cin, TC = Wp.size(1), B = 64;
  // 4 values of slack past the end: gather_products_sse reads a tap's 3 channels as 4
  auto G = at::empty({n * TC + 4}, Wp.options()).narrow(0, 0, n * TC).view({n, TC});
  const T* feat = in.feat.data_ptr<T>();
  const bool panels = use_panels<T>(TC);
  const at::Tensor Wpp = panels ? pack_panels(Wp) : at::Tensor();
  at::parallel_for(0, (n + B - 1) / B, 1, [&](int64_t b, int64_t e) {
    std::vector<T> block(B * cin);
    for (int64_t blk = b; blk < e; ++blk) {
      const int64_t r0 = blk * B, rows = std::min(n, r0 + B) - r0;
      if (panels) {
        panel_gemm(reinterpret_cast<const float*>(feat + r0 * cin), cin, 1, Wpp.data_ptr<float>(), cin, TC,
                   reinterpret_cast<float*>(G.data_ptr<T>()) + r0 * TC, TC, rows, false);
        continue;
      }
      T* src = const_cast<T*>(feat + r0 * cin);  // block_mm writes only past `rows`: the tail's copy
      if (rows < B) src = static_cast<T*>(std::memcpy(block.data(), src, sizeof(T) * rows * cin));
      block_mm<T>(src, rows, B, cin, Wp, G.narrow(0, r0, rows));
    }
  });
  return G;
}

// out[q] = sum over q's pairs p and taps c of cw * G[nbr[p], cidx, :] for rows [b, e); Cout > 0: a
// compile-time in.cout (3 in the network's last layer), the sums kept in registers
template <typename T, int Cout = 0>
void gather_products(const ApplyInputs& in, const T* __restrict__ g, int64_t b, int64_t e, T* __restrict__ o) {
  const int64_t cout = Cout > 0 ? Cout : in.cout, TC = in.taps * cout, C = in.C;
  const PatchSource<T> s(in);
  const int64_t *rs = s.rs, *nbr = s.nbr;
  const int32_t* cidx = s.cidx;
  const T* cw = s.cw;
  std::vector<T> sums(Cout > 0 ? 0 : cout);
  T acc[Cout > 0 ? Cout : 1];
  T* __restrict__ oq = Cout > 0 ? acc : sums.data();
  for (int64_t q = b; q < e; ++q) {
    std::fill(oq, oq + cout, T(0));
    for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
      const T* gi = g + nbr[p] * TC;
      for (int64_t c = 0; c < C; ++c) {
        const T w = cw[p * C + c];
        const T* __restrict__ src = gi + int64_t(cidx[p * C + c]) * cout;
        for (int64_t k = 0; k < cout; ++k) oq[k] += w * src[k];
      }
    }
    std::copy(oq, oq + cout, o + q * cout);
  }
}

#if defined(__x86_64__)
// gather_products for float32 and Cout = 3 (the network's last layer): each tap one 4-wide SSE
// load (G has slack past its end), one sum per tap slot c so the additions do not wait on each
// other, the slots added once per row (another order than gather_products: float32 only)
template <int C>
void gather_products_sse(const ApplyInputs& in, const float* __restrict__ g, int64_t b, int64_t e,
                         float* __restrict__ o) {
  const int64_t TC = in.taps * 3;
  const PatchSource<float> s(in);
  const int64_t *rs = s.rs, *nbr = s.nbr;
  const int32_t* cidx = s.cidx;
  const float* cw = s.cw;
  for (int64_t q = b; q < e; ++q) {
    __m128 acc[C];
    for (int c = 0; c < C; ++c) acc[c] = _mm_setzero_ps();
    for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
      const float* gi = g + nbr[p] * TC;
      for (int c = 0; c < C; ++c)
        acc[c] = _mm_add_ps(acc[c], _mm_mul_ps(_mm_set1_ps(cw[p * C + c]), _mm_loadu_ps(gi + cidx[p * C + c] * 3)));
    }
    for (int width = C / 2; width > 0; width /= 2)
      for (int c = 0; c < width; ++c) acc[c] = _mm_add_ps(acc[c], acc[c + width]);
    alignas(16) float sum[4];
    _mm_store_ps(sum, acc[0]);
    std::copy(sum, sum + 3, o + q * 3);
  }
}
#endif

template <typename T>
void apply_forward_features_first(const ApplyInputs& in, at::Tensor& out) {
  const at::Tensor G = features_first_products<T>(in, features_first_filters(in));
  auto gather = in.cout == 3 ? gather_products<T, 3> : gather_products<T>;
#if defined(__x86_64__)
  if constexpr (std::is_same<T, float>::value)
    if (in.cout == 3) gather = in.C == 8 ? gather_products_sse<8> : gather_products_sse<1>;
#endif
  at::parallel_for(0, in.num_out, 256, [&](int64_t b, int64_t e) {
    gather(in, G.data_ptr<T>(), b, e, out.data_ptr<T>());
  });
}

template <typename T>
void apply_backward_features_first(const ApplyInputs& in, const at::Tensor& gout, bool need_w, bool need_f,
                                   bool need_cw, at::Tensor& gW, at::Tensor& gF, at::Tensor& gCW) {
  const int64_t TC = in.taps * in.cout, cout = in.cout, C = in.C;
  const int nthreads = std::max(1, at::get_num_threads());
  const auto Wp = features_first_filters(in);
  const at::Tensor G = need_cw ? at::mm(in.feat, Wp) : at::Tensor();
  const bool need_dG = need_w || need_f;
  at::Tensor dG_t = need_dG ? at::zeros({nthreads, in.feat.size(0), TC}, in.W2d.options()) : at::Tensor();
  const T* g = need_cw ? G.data_ptr<T>() : nullptr;
  const T* go = gout.data_ptr<T>();
  const int64_t* rs = in.rs.data_ptr<int64_t>();
  const int64_t* nbr = in.nbr.data_ptr<int64_t>();
  const int32_t* cidx = in.cidx.data_ptr<int32_t>();
  const T* cw = in.cw.data_ptr<T>();
  T* gcw = need_cw ? gCW.data_ptr<T>() : nullptr;
  at::parallel_for(0, in.num_out, 256, [&](int64_t b, int64_t e) {
    T* dG = need_dG ? dG_t.select(0, at::get_thread_num()).data_ptr<T>() : nullptr;
    for (int64_t q = b; q < e; ++q) {
      const T* __restrict__ gq = go + q * cout;
      for (int64_t p = rs[q]; p < rs[q + 1]; ++p) {
        for (int64_t c = 0; c < C; ++c) {
          const int64_t off = nbr[p] * TC + int64_t(cidx[p * C + c]) * cout;
          if (need_cw) {
            T s = T(0);
            for (int64_t k = 0; k < cout; ++k) s += g[off + k] * gq[k];
            gcw[p * C + c] = s;
          }
          if (need_dG) {
            const T w = cw[p * C + c];
            T* __restrict__ d = dG + off;
            for (int64_t k = 0; k < cout; ++k) d[k] += w * gq[k];
          }
        }
      }
    }
  });
  if (!need_dG) return;
  const auto dG = dG_t.sum(0);
  if (need_f) gF.copy_(at::mm(dG, Wp.t()));
  if (need_w)
    gW.copy_(at::mm(in.feat.t(), dG).view({in.cin, in.taps, in.cout}).permute({1, 0, 2}).reshape(gW.sizes()));
}

// Measured at 8k particles: features first wins for 64 -> 3, loses for 96 -> 64 (the
// gather then reads a [Nin, taps*Cout] array far larger than cache).
bool features_first(const ApplyInputs& in) { return 4 * in.cout <= in.cin; }

// The forward of Cin 3 (the obstacles' normals) as Cin 4 with a zero fourth channel where float32 rows of 4
// are built two taps per FMA (build_row_4; AVX2): the zero channel's columns add nothing to the GEMM's
// sums. build_row's three scalar FMAs per corner ran the obstacle layer ~1.35x slower. Not for Cout 1,
// which as Cin 4 would run features first.
void widen_three_channels(ApplyInputs& in) {
  if (!(in.cin == 3 && in.cout > 1 && in.feat.scalar_type() == at::kFloat && panel_gemm_supported())) return;
  in.feat = at::constant_pad_nd(in.feat, {0, 1});
  in.W2d = at::constant_pad_nd(in.W2d.view({in.taps, 3, in.cout}), {0, 0, 0, 1}).view({in.taps * 4, in.cout});
  in.cin = 4;
}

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
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
    if (bf16_panels(in)) {
      apply_forward_bf16_panels(in, out);
      return out;
    }
#endif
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

// Every row's entries in tap order (sort_row_by_tap), for applies on this geometry to share.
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

}  // namespace

TORCH_LIBRARY_IMPL(lfcc, CPU, m) {
  m.impl("cconv_tap_order", &cconv_tap_order_cpu);
  m.impl("cconv_apply", &cconv_apply_cpu);
  m.impl("cconv_apply_backward", &cconv_apply_backward_cpu);
}

}  // namespace lfcc
