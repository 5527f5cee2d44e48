// The float32 / float64 path of lfcc::cconv_apply (cconv.h): per block of output rows sized to stay in
// L2, patch[r, tap*Cin + ci] = sum over the row's pairs and taps of coef * f[nbr, ci] (patch_rows.h);
// then out = patch @ W with W viewed as [taps*Cin, Cout] (one GEMM per block, single-threaded inside
// the parallel region). Backward: dPatch = gout @ W^T per block gives both the feature gradient
// (scattered into per-thread buffers) and the corner-weight gradient (dot products); the filter
// gradient is patch^T @ gout accumulated per thread. In fp32 where panel_gemm_preferred these GEMMs
// run on panel_gemm.h's register tiles (blocks of whole tiles, patch rows patch_stride apart);
// elsewhere on at::mm (MKL). Forward blocks go to whichever thread is free (parallel_blocks).
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <vector>

#include "apply_cpu.h"
#include "panel_gemm.h"
#include "patch_rows.h"

namespace lfcc {
namespace detail {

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

template void apply_forward<float>(const ApplyInputs&, at::Tensor&);
template void apply_forward<double>(const ApplyInputs&, at::Tensor&);
template void apply_backward<float>(const ApplyInputs&, const at::Tensor&, bool, bool, bool, at::Tensor&, at::Tensor&,
                                    at::Tensor&);
template void apply_backward<double>(const ApplyInputs&, const at::Tensor&, bool, bool, bool, at::Tensor&,
                                     at::Tensor&, at::Tensor&);

}  // namespace detail
}  // namespace lfcc
