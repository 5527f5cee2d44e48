// fp32 GEMM for the apply op's blocks: C[M, N] (+)= A[M, K] @ B[K, N] in register tiles of FMAs,
// B packed once per call into 16-column panels. Tiles: 6 x 16 on AVX2 (16 ymm registers), 12 x 32
// on AVX-512 (32 zmm registers), picked at run time.
//
// Why not at::mm: the op's GEMMs are many small ones ([~20 rows, taps*Cin] @ [taps*Cin, 64]
// per block of output rows, the block just built in cache), and MKL packs both operands on every
// call. Measured (docs/bench/history.md): on an AMD EPYC (AVX2) MKL's single-threaded sgemm reaches
// ~65 GFLOP/s on that shape, the AVX2 tiles ~85; on an Intel Xeon (AVX-512) the AVX2 tiles lose to
// MKL (frame forward+backward 1.10-1.20x its time) and the AVX-512 tiles win or tie (forward
// 0.83-0.99x, forward+backward 0.92-1.02x). The op uses at::mm where the CPU lacks AVX2 or
// N % 16 != 0, and in float64.
//
// Rounding: each C[m, n] is one chain of fused multiply-adds over k = 0 .. K-1 in order
// (resumed from C where accumulate), in both tile shapes, so a row's value depends only on that
// row of A, not on M, on its place in the block or on the instruction set. The chunked network
// relies on that: MKL's AVX-512 sgemm rounds a row by its place in the block.
//
// lfcc::panel_mm(a, b, c=None, avx512=True) -> c + a @ b exposes the kernel to the tests and to the
// bench's GEMM floor (in parallel over blocks of rows).
#pragma once

#include <ATen/ATen.h>

#include <cstdint>

namespace lfcc {

// The CPU runs the kernel: cpu_features().avx2_fma (cpu_features.h).
bool panel_gemm_supported();

// The apply op's fp32 GEMMs with n output columns run on it: supported and n % 16 == 0.
bool panel_gemm_preferred(int64_t n);

// Rows per register tile: a block of a multiple of it runs no partial tile (12 with AVX-512, else 6).
int64_t panel_tile_rows();

// B [K, N] float32 (any strides) -> panels [N / 16, K, 16], contiguous.
at::Tensor pack_panels(const at::Tensor& B);

// The same into a caller's buffer of K * N floats, from B row-major with row stride ldb.
void pack_panels(const float* B, int64_t ldb, int64_t K, int64_t N, float* panels);

// C[m, n] (+)= sum_k A(m, k) * B[k, n] for m < M, with A(m, k) = A[m * a_row + k * a_col] (so a
// transposed A is a_row = 1, a_col = its row length), `panels` = pack_panels(B) of K rows and N
// columns, C row-major with row stride ldc. accumulate: add to C, else overwrite it. avx512: the
// AVX-512 tiles where the CPU has them (false: the AVX2 ones, for the tests; the same bits).
void panel_gemm(const float* A, int64_t a_row, int64_t a_col, const float* panels, int64_t K, int64_t N,
                float* C, int64_t ldc, int64_t M, bool accumulate, bool avx512 = true);

// bf16 operands, fp32 sums (AVX512-BF16, without AMX: the apply op's bf16 forward). The CPU runs it.
bool panel_gemm_bf16_supported();

// B [K, N] float32, K even, N % 16 == 0 -> bf16 (rounded to nearest even) panels [N / 16, K / 2, 16, 2]:
// each 16-column panel holds, per pair of rows of B, the pair of every column side by side.
at::Tensor pack_panels_bf16(const at::Tensor& B);

// C[m, n] = sum_k A[m * lda + k] * B[k, n] for m < M (overwritten), A bf16 row-major with K even,
// `panels` = pack_panels_bf16(B). Each C element is one chain of k-pair dot products in order (each
// pair's two products added one after the other, rounded to fp32), so a row's value depends only on
// that row of A.
void panel_gemm_bf16(const c10::BFloat16* A, int64_t lda, const c10::BFloat16* panels, int64_t K, int64_t N,
                     float* C, int64_t ldc, int64_t M);

}  // namespace lfcc
