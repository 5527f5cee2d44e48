// The AVX2 and AVX-512 kernels of panel_gemm.h. Compiled for their instruction sets by function
// attributes, not build flags, so a portable build (LFCC_PORTABLE=1) keeps them and the op picks
// one at run time (cpu_features.h).
#include "panel_gemm.h"

#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cstring>
#include <optional>

#include "../cpu_features.h"

#ifdef LFCC_X86_64
#include <immintrin.h>
#endif

namespace lfcc {

constexpr int64_t kPanel = 16;  // columns per panel: two ymm or one zmm register
constexpr int64_t kTileRows = 6;  // 6 x 2 accumulators + 2 B loads + 1 broadcast fit in 16 registers
constexpr int64_t kTileRows512 = 12;  // 12 x 2 of 32 zmm registers
constexpr int64_t kDepth = 256;  // k per pass: the tile's A rows (6 or 12 KiB) stay in L1 across the panels

void pack_panels(const float* B, int64_t ldb, int64_t K, int64_t N, float* panels) {
  for (int64_t n = 0; n < N; n += kPanel)
    for (int64_t k = 0; k < K; ++k) std::copy(B + k * ldb + n, B + k * ldb + n + kPanel, panels + n * K + k * kPanel);
}

at::Tensor pack_panels(const at::Tensor& B) {
  TORCH_CHECK(B.dim() == 2 && B.size(1) % kPanel == 0 && B.scalar_type() == at::kFloat,
              "pack_panels takes float32 [K, N] with N % 16 == 0");
  const auto rows = B.contiguous();
  auto panels = at::empty({B.size(1) / kPanel, B.size(0), kPanel}, B.options());
  pack_panels(rows.data_ptr<float>(), B.size(1), B.size(0), B.size(1), panels.data_ptr<float>());
  return panels;
}

at::Tensor pack_panels_bf16(const at::Tensor& B) {
  TORCH_CHECK(B.dim() == 2 && B.size(0) % 2 == 0 && B.size(1) % kPanel == 0 && B.scalar_type() == at::kFloat,
              "pack_panels_bf16 takes float32 [K, N] with K even and N % 16 == 0");
  const int64_t K = B.size(0), N = B.size(1);
  const auto rows = B.contiguous();
  const float* b = rows.data_ptr<float>();
  auto panels = at::empty({N / kPanel, K / 2, kPanel, 2}, B.options().dtype(at::kBFloat16));
  // a k-pair's two bf16 values of column j as one 32-bit word, the even k in the low half: written
  // whole, c10's rounding vectorises (one element at a time into the pairs, it left the packing
  // single-threaded at ~0.7 ms per frame)
  uint32_t* p = reinterpret_cast<uint32_t*>(panels.data_ptr<c10::BFloat16>());
  const auto bits = [](float x) { return uint32_t(c10::detail::round_to_nearest_even(x)); };
  at::parallel_for(0, K / 2, 256, [&](int64_t kb, int64_t ke) {
    for (int64_t kp = kb; kp < ke; ++kp)
      for (int64_t n = 0; n < N; n += kPanel) {
        const float* even = b + 2 * kp * N + n;
        uint32_t* dst = p + (n * K) / 2 + kp * kPanel;
        for (int64_t j = 0; j < kPanel; ++j) dst[j] = bits(even[j]) | bits(even[N + j]) << 16;
      }
  });
  return panels;
}

#ifdef LFCC_X86_64

bool panel_gemm_supported() { return cpu_features().avx2_fma; }

bool panel_gemm_preferred(int64_t n) { return panel_gemm_supported() && n % kPanel == 0; }

namespace {

// One R x 16 tile (R <= 6) over k < depth (panel_stride unused: one panel). The accumulators are
// named locals: GCC keeps an array of __m256 in memory, which halves the throughput.
#define LFCC_ROWS6(X) X(0) X(1) X(2) X(3) X(4) X(5)
#define LFCC_Y_ZERO(r) __m256 c##r##0 = _mm256_setzero_ps(), c##r##1 = _mm256_setzero_ps();
#define LFCC_Y_LOAD(r) if (r < R) { c##r##0 = _mm256_loadu_ps(C + r * ldc); c##r##1 = _mm256_loadu_ps(C + r * ldc + 8); }
#define LFCC_Y_FMA(r) if (r < R) { const __m256 a = _mm256_broadcast_ss(A + r * a_row + k * a_col); \
    c##r##0 = _mm256_fmadd_ps(a, b0, c##r##0); c##r##1 = _mm256_fmadd_ps(a, b1, c##r##1); }
#define LFCC_Y_STORE(r) if (r < R) { _mm256_storeu_ps(C + r * ldc, c##r##0); _mm256_storeu_ps(C + r * ldc + 8, c##r##1); }
template <int R, int>
__attribute__((target("avx2,fma"))) inline void tile(const float* A, int64_t a_row, int64_t a_col, const float* P,
                                                       int64_t, int64_t depth, float* C, int64_t ldc, bool accumulate) {
  LFCC_ROWS6(LFCC_Y_ZERO)
  if (accumulate) { LFCC_ROWS6(LFCC_Y_LOAD) }
  for (int64_t k = 0; k < depth; ++k) {
    const __m256 b0 = _mm256_loadu_ps(P + k * kPanel), b1 = _mm256_loadu_ps(P + k * kPanel + 8);
    LFCC_ROWS6(LFCC_Y_FMA)
  }
  LFCC_ROWS6(LFCC_Y_STORE)
}

// With AVX-512: one R x 32 tile (R <= 12) over two adjacent panels (NP = 2; the last one alone
// where N % 32 == 16), each 16 columns one zmm register: 24 accumulators, 2 B loads and 1 broadcast
// of the 32 registers. The same FMA chain per element as the AVX2 tile, so the same bits.
#define LFCC_ROWS12(X) X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11)
#define LFCC_Z_ZERO(r) __m512 c##r##0 = _mm512_setzero_ps(), c##r##1 = _mm512_setzero_ps();
#define LFCC_Z_LOAD(r) if (r < R) { c##r##0 = _mm512_loadu_ps(C + r * ldc); \
    if (NP == 2) c##r##1 = _mm512_loadu_ps(C + r * ldc + 16); }
#define LFCC_Z_FMA(r) if (r < R) { const __m512 a = _mm512_set1_ps(A[r * a_row + k * a_col]); \
    c##r##0 = _mm512_fmadd_ps(a, b0, c##r##0); if (NP == 2) c##r##1 = _mm512_fmadd_ps(a, b1, c##r##1); }
#define LFCC_Z_STORE(r) if (r < R) { _mm512_storeu_ps(C + r * ldc, c##r##0); \
    if (NP == 2) _mm512_storeu_ps(C + r * ldc + 16, c##r##1); }
template <int R, int NP>
__attribute__((target("avx512f"))) inline void tile512(const float* A, int64_t a_row, int64_t a_col,
                                                        const float* P, int64_t panel_stride, int64_t depth,
                                                        float* C, int64_t ldc, bool accumulate) {
  LFCC_ROWS12(LFCC_Z_ZERO)
  if (accumulate) { LFCC_ROWS12(LFCC_Z_LOAD) }
  for (int64_t k = 0; k < depth; ++k) {
    const __m512 b0 = _mm512_loadu_ps(P + k * kPanel);
    const __m512 b1 = NP == 2 ? _mm512_loadu_ps(P + panel_stride + k * kPanel) : b0;
    LFCC_ROWS12(LFCC_Z_FMA)
  }
  LFCC_ROWS12(LFCC_Z_STORE)
}
#undef LFCC_ROWS6
#undef LFCC_Y_ZERO
#undef LFCC_Y_LOAD
#undef LFCC_Y_FMA
#undef LFCC_Y_STORE

// A tile: rows x (panels * 16) of C from A's rows and `panels` panels panel_stride apart.
using Tile = void (*)(const float*, int64_t, int64_t, const float*, int64_t, int64_t, float*, int64_t, bool);
constexpr Tile kTiles[kTileRows + 1] = {nullptr, tile<1, 1>, tile<2, 1>, tile<3, 1>, tile<4, 1>, tile<5, 1>, tile<6, 1>};
template <int NP>
constexpr Tile kTiles512[kTileRows512 + 1] = {
    nullptr, tile512<1, NP>, tile512<2, NP>, tile512<3, NP>, tile512<4, NP>, tile512<5, NP>, tile512<6, NP>,
    tile512<7, NP>, tile512<8, NP>, tile512<9, NP>, tile512<10, NP>, tile512<11, NP>, tile512<12, NP>};

bool has_avx512() { return cpu_features().avx512f; }

// bf16 with AVX512-BF16: one R x 32 tile (R <= 12) over two adjacent panels (NP = 2; the last
// alone where N % 32 == 16) and k-pairs [0, pairs): vdpbf16ps adds a[2j] * b[2j] + a[2j + 1] * b[2j + 1]
// into lane j, with a = the row's pair A[m, 2kp .. 2kp + 1] broadcast and b = the panel's 16 columns
// of that pair. Each C element is one chain over the pairs in order, as in the fp32 tiles.
#define LFCC_H_DOT(r) if (r < R) { int32_t pair; std::memcpy(&pair, A + r * lda + 2 * kp, sizeof pair); \
    const __m512bh a = reinterpret_cast<__m512bh>(_mm512_set1_epi32(pair)); \
    c##r##0 = _mm512_dpbf16_ps(c##r##0, a, b0); if (NP == 2) c##r##1 = _mm512_dpbf16_ps(c##r##1, a, b1); }
template <int R, int NP>
__attribute__((target("avx512f,avx512bf16"))) inline void tile_bf16(const c10::BFloat16* A, int64_t lda,
                                                                    const c10::BFloat16* P, int64_t panel_stride,
                                                                    int64_t pairs, float* C, int64_t ldc) {
  LFCC_ROWS12(LFCC_Z_ZERO)
  for (int64_t kp = 0; kp < pairs; ++kp) {
    const __m512bh b0 = reinterpret_cast<__m512bh>(_mm512_loadu_si512(P + kp * 2 * kPanel));
    const __m512bh b1 = NP == 2 ? reinterpret_cast<__m512bh>(_mm512_loadu_si512(P + panel_stride + kp * 2 * kPanel)) : b0;
    LFCC_ROWS12(LFCC_H_DOT)
  }
  LFCC_ROWS12(LFCC_Z_STORE)
}
#undef LFCC_H_DOT
#undef LFCC_ROWS12
#undef LFCC_Z_ZERO
#undef LFCC_Z_LOAD
#undef LFCC_Z_FMA
#undef LFCC_Z_STORE
using TileBf16 = void (*)(const c10::BFloat16*, int64_t, const c10::BFloat16*, int64_t, int64_t, float*, int64_t);
template <int NP>
constexpr TileBf16 kTilesBf16[kTileRows512 + 1] = {
    nullptr, tile_bf16<1, NP>, tile_bf16<2, NP>, tile_bf16<3, NP>, tile_bf16<4, NP>, tile_bf16<5, NP>, tile_bf16<6, NP>,
    tile_bf16<7, NP>, tile_bf16<8, NP>, tile_bf16<9, NP>, tile_bf16<10, NP>, tile_bf16<11, NP>, tile_bf16<12, NP>};

// The tiles of one instruction set: up to `rows` x `panels` panels each; pick(r, np) the r x np one.
struct Tiling {
  int64_t rows, panels;
  Tile (*pick)(int64_t r, int64_t np);
};
constexpr Tiling kAvx2{kTileRows, 1, [](int64_t r, int64_t) { return kTiles[r]; }};
constexpr Tiling kAvx512{kTileRows512, 2, [](int64_t r, int64_t np) { return np == 2 ? kTiles512<2>[r] : kTiles512<1>[r]; }};

}  // namespace

int64_t panel_tile_rows() { return has_avx512() ? kTileRows512 : kTileRows; }

void panel_gemm(const float* A, int64_t a_row, int64_t a_col, const float* panels, int64_t K, int64_t N,
                float* C, int64_t ldc, int64_t M, bool accumulate, bool avx512) {
  const Tiling& t = avx512 && has_avx512() ? kAvx512 : kAvx2;
  for (int64_t k0 = 0; k0 < K; k0 += kDepth) {
    const int64_t depth = std::min(kDepth, K - k0);
    const bool acc = accumulate || k0 > 0;
    for (int64_t m = 0; m < M; m += t.rows) {
      const int64_t rows = std::min(t.rows, M - m);
      const float* a = A + m * a_row + k0 * a_col;
      for (int64_t n = 0; n < N; n += t.panels * kPanel) {
        const int64_t np = std::min(t.panels, (N - n) / kPanel);
        t.pick(rows, np)(a, a_row, a_col, panels + n * K + k0 * kPanel, K * kPanel, depth, C + m * ldc + n, ldc, acc);
      }
    }
  }
}

bool panel_gemm_bf16_supported() {
  return panel_gemm_supported() && has_avx512() && cpu_features().avx512bf16;
}

void panel_gemm_bf16(const c10::BFloat16* A, int64_t lda, const c10::BFloat16* panels, int64_t K, int64_t N,
                     float* C, int64_t ldc, int64_t M) {
  TORCH_CHECK(panel_gemm_bf16_supported(), "panel_gemm_bf16 needs AVX512-BF16 (check panel_gemm_bf16_supported first)");
  // one pass over K per tile: measured 1.3-1.4x faster here than passes of kDepth (8k rows, K = 4096 and
  // 6144, on AVX512-BF16 without AMX)
  for (int64_t m = 0; m < M; m += kTileRows512) {
    const int64_t rows = std::min(kTileRows512, M - m);
    for (int64_t n = 0; n < N; n += 2 * kPanel) {
      const TileBf16 tile = (N - n) / kPanel >= 2 ? kTilesBf16<2>[rows] : kTilesBf16<1>[rows];
      tile(A + m * lda, lda, panels + n * K, K * kPanel, K / 2, C + m * ldc + n, ldc);
    }
  }
}

#else

bool panel_gemm_supported() { return false; }
bool panel_gemm_preferred(int64_t) { return false; }
int64_t panel_tile_rows() { return 1; }

void panel_gemm(const float*, int64_t, int64_t, const float*, int64_t, int64_t, float*, int64_t, int64_t, bool, bool) {
  TORCH_CHECK(false, "panel_gemm needs an x86-64 CPU with AVX2 (check panel_gemm_supported first)");
}
bool panel_gemm_bf16_supported() { return false; }
void panel_gemm_bf16(const c10::BFloat16*, int64_t, const c10::BFloat16*, int64_t, int64_t, float*, int64_t, int64_t) {
  TORCH_CHECK(false, "panel_gemm_bf16 needs an x86-64 CPU with AVX512-BF16 (check panel_gemm_bf16_supported first)");
}

#endif

namespace {

// fn(m0, rows) over M rows in parallel, split only between whole register tiles of `tile` rows: a
// row's bits do not depend on the split
template <typename Fn>
void parallel_over_tiles(int64_t M, int64_t tile, const Fn& fn) {
  at::parallel_for(0, (M + tile - 1) / tile, 1, [&](int64_t t0, int64_t t1) {
    fn(t0 * tile, std::min(M, t1 * tile) - t0 * tile);
  });
}

at::Tensor panel_mm_cpu(const at::Tensor& a, const at::Tensor& b, const std::optional<at::Tensor>& c, bool avx512) {
  TORCH_CHECK(panel_gemm_supported(), "lfcc::panel_mm needs an x86-64 CPU with AVX2 and FMA (and ATEN_CPU_CAPABILITY other than default)");
  TORCH_CHECK(a.dim() == 2 && b.dim() == 2 && a.size(1) == b.size(0), "panel_mm takes a [M, K] and b [K, N], got ",
              a.sizes(), " and ", b.sizes());
  TORCH_CHECK(a.scalar_type() == at::kFloat && b.scalar_type() == at::kFloat, "panel_mm takes float32");
  const int64_t M = a.size(0), K = a.size(1), N = b.size(1);
  TORCH_CHECK(N % kPanel == 0, "panel_mm needs N % 16 == 0, got N = ", N);
  TORCH_CHECK(!c || c->sizes() == at::IntArrayRef({M, N}), "c must be [M, N] = [", M, ", ", N, "], got ",
              c->sizes());
  auto out = at::empty({M, N}, b.options());
  if (c) out.copy_(*c);
  if (M == 0 || N == 0) return out;
  if (K == 0) return c ? out : out.zero_();
  const at::Tensor panels = pack_panels(b);
  parallel_over_tiles(M, panel_tile_rows(), [&](int64_t m0, int64_t rows) {
    panel_gemm(a.data_ptr<float>() + m0 * a.stride(0), a.stride(0), a.stride(1), panels.data_ptr<float>(), K, N,
               out.data_ptr<float>() + m0 * N, N, rows, c.has_value(), avx512);
  });
  return out;
}

at::Tensor panel_mm_bf16_cpu(const at::Tensor& a, const at::Tensor& b) {
  TORCH_CHECK(panel_gemm_bf16_supported(), "lfcc::panel_mm_bf16 needs an x86-64 CPU with AVX-512 and AVX512-BF16");
  TORCH_CHECK(a.dim() == 2 && b.dim() == 2 && a.size(1) == b.size(0), "panel_mm_bf16 takes a [M, K] and b [K, N], got ",
              a.sizes(), " and ", b.sizes());
  TORCH_CHECK((a.scalar_type() == at::kFloat || a.scalar_type() == at::kBFloat16) && b.scalar_type() == at::kFloat,
              "panel_mm_bf16 takes a float32 or bfloat16 and b float32 (it rounds them to bf16)");
  const int64_t M = a.size(0), K = a.size(1), N = b.size(1);
  TORCH_CHECK(N % kPanel == 0 && K % 2 == 0, "panel_mm_bf16 needs N % 16 == 0 and K even, got K = ", K, ", N = ", N);
  if (M == 0 || N == 0 || K == 0) return at::zeros({M, N}, b.options());
  auto out = at::empty({M, N}, b.options());
  // a's rows as they are where they are bf16 with unit column stride (the bench pads them)
  at::Tensor rows = a.to(at::kBFloat16);
  if (rows.stride(1) != 1) rows = rows.contiguous();
  const int64_t lda = rows.stride(0);
  const at::Tensor panels = pack_panels_bf16(b);
  parallel_over_tiles(M, kTileRows512, [&](int64_t m0, int64_t count) {
    panel_gemm_bf16(rows.data_ptr<c10::BFloat16>() + m0 * lda, lda, panels.data_ptr<c10::BFloat16>(), K, N,
                    out.data_ptr<float>() + m0 * N, N, count);
  });
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(lfcc, CPU, m) {
  m.impl("panel_mm", &panel_mm_cpu);
  m.impl("panel_mm_bf16", &panel_mm_bf16_cpu);
}

}  // namespace lfcc
