// The features-first path of lfcc::cconv_apply (cconv.h), for layers of far fewer output than input
// channels (features_first, apply_cpu.h), where the work is cheaper the other way round: G = f @ W'
// with W' = [Cin, taps*Cout], then out[q] = sum over pairs and taps of coef * G[nbr, tap, :]. The
// network's last layer (64 -> 3) is such a case (its float32 gather in SSE). It stays fp32 under
// bf16: its GEMM (K = Cin = 64, [Nin, taps*Cout]) is small, and the layer it serves writes dx.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <cstring>
#include <type_traits>
#include <vector>

#include "apply_cpu.h"
#include "panel_gemm.h"

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace lfcc {
namespace detail {
namespace {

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

}  // namespace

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

template void apply_forward_features_first<float>(const ApplyInputs&, at::Tensor&);
template void apply_forward_features_first<double>(const ApplyInputs&, at::Tensor&);
template void apply_backward_features_first<float>(const ApplyInputs&, const at::Tensor&, bool, bool, bool,
                                                   at::Tensor&, at::Tensor&, at::Tensor&);
template void apply_backward_features_first<double>(const ApplyInputs&, const at::Tensor&, bool, bool, bool,
                                                    at::Tensor&, at::Tensor&, at::Tensor&);

}  // namespace detail
}  // namespace lfcc
