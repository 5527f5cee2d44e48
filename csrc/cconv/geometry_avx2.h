// The float32 forward geometry of eight neighbour pairs at once (AVX2), for the network's own
// options: mapping ball_to_cube_volume_preserving, interpolation linear or linear_border, either
// align_corners, poly6 window or none.
//
// Each lane repeats pair_geometry's float32 operations (cconv.h, mapping.h, interpolation.h) in
// the same order, with the same rounding: no fused multiply-adds, correctly rounded division and
// square root, atan_unit's polynomial, branches as blends (std::min / std::max by their
// comparisons), so a pair gets the scalar path's bits whatever its lane or its group.
//
//   geometry8(o, d[3][8], e[8], w[8][8], idx[8][8], a[8]):
//     d: relative positions x_nbr - x_q by axis, e: extents; lane j is one pair.
//     w[j][c] = a_j * w_c(u(d_j)) and idx[j][c] its flat tap (c < 8, Open3D's tap order), a[j] the
//     window: row j of each output is what pair_geometry gives pair j (before psi).
#pragma once

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>

#include <cstdint>

#include "cconv.h"

namespace lfcc {

// Whether geometry8 covers these options (else pair_geometry runs alone).
inline bool geometry8_covers(const GeometryOptions& o) {
  return o.mapping == Mapping::kBallToCubeVolumePreserving && o.interpolation != Interpolation::kNearest;
}

namespace avx2 {

#define LFCC_AVX2 __attribute__((target("avx2,fma"), always_inline)) inline

LFCC_AVX2 __m256 sel(__m256 m, __m256 a, __m256 b) { return _mm256_blendv_ps(b, a, m); }  // m ? a : b
LFCC_AVX2 __m256i sel(__m256 m, __m256i a, __m256i b) {
  return _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(b), _mm256_castsi256_ps(a), m));
}
LFCC_AVX2 __m256 f(float x) { return _mm256_set1_ps(x); }
LFCC_AVX2 __m256 sign_mask() { return f(-0.f); }
LFCC_AVX2 __m256 abs(__m256 x) { return _mm256_andnot_ps(sign_mask(), x); }
LFCC_AVX2 __m256 copysign(__m256 mag, __m256 sgn) {
  return _mm256_or_ps(abs(mag), _mm256_and_ps(sign_mask(), sgn));
}
LFCC_AVX2 __m256 lt(__m256 a, __m256 b) { return _mm256_cmp_ps(a, b, _CMP_LT_OQ); }
LFCC_AVX2 __m256 add(__m256 a, __m256 b) { return _mm256_add_ps(a, b); }
LFCC_AVX2 __m256 sub(__m256 a, __m256 b) { return _mm256_sub_ps(a, b); }
LFCC_AVX2 __m256 mul(__m256 a, __m256 b) { return _mm256_mul_ps(a, b); }
LFCC_AVX2 __m256 div(__m256 a, __m256 b) { return _mm256_div_ps(a, b); }

// atan_unit (mapping.h)
LFCC_AVX2 __m256 atan_unit(__m256 x) {
  const __m256 ax = abs(x);
  const __m256 big = _mm256_cmp_ps(ax, f(0.4142135623730950f), _CMP_GT_OQ);
  const __m256 xr = sel(big, div(sub(ax, f(1.f)), add(ax, f(1.f))), ax);
  const __m256 z = mul(xr, xr);
  __m256 poly = sub(mul(f(8.05374449538e-2f), z), f(1.38776856032e-1f));
  poly = add(mul(poly, z), f(1.99777106478e-1f));
  poly = sub(mul(poly, z), f(3.33329491539e-1f));
  poly = add(mul(mul(poly, z), xr), xr);
  return copysign(add(sel(big, f(0.78539816339744830962f), f(0.f)), poly), x);
}

// detail::volume_preserving without its Jacobian
LFCC_AVX2 void volume_preserving(const __m256* p, __m256* q) {
  const __m256 r2 = add(mul(p[0], p[0]), mul(p[1], p[1]));
  const __m256 n2 = add(r2, mul(p[2], p[2]));
  const __m256 n = _mm256_sqrt_ps(n2);
  const __m256 cap = _mm256_cmp_ps(mul(mul(f(1.25f), p[2]), p[2]), r2, _CMP_GT_OQ);
  const __m256 s_cap = _mm256_sqrt_ps(div(mul(f(3.f), n), add(n, abs(p[2]))));
  const __m256 s_mantle = div(n, _mm256_sqrt_ps(r2));
  const __m256 s = sel(cap, s_cap, s_mantle);
  const __m256 c0 = mul(p[0], s), c1 = mul(p[1], s);
  const __m256 c2 = sel(cap, copysign(n, p[2]), mul(f(1.5f), p[2]));
  // square_branch: swap where !(|c1| <= |c0|)
  const __m256 rho2 = add(mul(c0, c0), mul(c1, c1));
  const __m256 swap = _mm256_cmp_ps(abs(c1), abs(c0), _CMP_NLE_UQ);
  const __m256 a = sel(swap, c1, c0), b = sel(swap, c0, c1);
  const __m256 t = copysign(_mm256_sqrt_ps(rho2), a);
  const __m256 vb = mul(mul(t, f(float(4.0 / M_PI))), atan_unit(div(b, a)));
  const __m256 on_axis = lt(rho2, f(1e-12f)), centre = lt(n2, f(1e-12f));
  const __m256 zero = f(0.f);
  q[0] = sel(centre, zero, mul(f(0.5f), sel(on_axis, zero, sel(swap, vb, t))));
  q[1] = sel(centre, zero, mul(f(0.5f), sel(on_axis, zero, sel(swap, t, vb))));
  q[2] = sel(centre, zero, mul(f(0.5f), c2));
}

// grid_coordinate
LFCC_AVX2 __m256 grid_coordinate(__m256 q, int K, bool align_corners) {
  if (align_corners) return mul(add(q, f(0.5f)), f(float(K - 1)));
  return sub(add(mul(q, f(float(K))), f(float(K / 2))), f(K % 2 == 0 ? 0.5f : 0.f));
}

// 8 x 8 transpose: rows of lanes in, rows of pairs out
LFCC_AVX2 void transpose8(__m256* r) {
  __m256 t[8], u[8];
  for (int k = 0; k < 8; k += 2) {
    t[k] = _mm256_unpacklo_ps(r[k], r[k + 1]);
    t[k + 1] = _mm256_unpackhi_ps(r[k], r[k + 1]);
  }
  for (int k = 0; k < 8; k += 4)
    for (int h = 0; h < 2; ++h) {
      u[k + h] = _mm256_shuffle_ps(t[k + h], t[k + h + 2], _MM_SHUFFLE(1, 0, 1, 0));
      u[k + h + 2] = _mm256_shuffle_ps(t[k + h], t[k + h + 2], _MM_SHUFFLE(3, 2, 3, 2));
    }
  // u[0..3]: input rows 0-3 of columns 0, 2, 1, 3 (low halves) and 4, 6, 5, 7 (high); u[4..7]: rows 4-7
  const int order[4] = {0, 2, 1, 3};
  for (int k = 0; k < 4; ++k) {
    r[k] = _mm256_permute2f128_ps(u[order[k]], u[4 + order[k]], 0x20);
    r[k + 4] = _mm256_permute2f128_ps(u[order[k]], u[4 + order[k]], 0x31);
  }
}

__attribute__((target("avx2,fma"))) inline void geometry8(const GeometryOptions& o, const float (*d)[8],
                                                          const float* e, float (*w)[8], int32_t (*idx)[8],
                                                          float* a_out) {
  const __m256 dv[3] = {_mm256_loadu_ps(d[0]), _mm256_loadu_ps(d[1]), _mm256_loadu_ps(d[2])};
  const __m256 ev = _mm256_loadu_ps(e);
  const __m256 inv_e = div(f(1.f), ev);
  __m256 p[3], q[3];
  for (int j = 0; j < 3; ++j) p[j] = mul(mul(f(2.f), dv[j]), inv_e);
  volume_preserving(p, q);
  // interpolate: per axis the two taps' indices and weights
  const bool border = o.interpolation == Interpolation::kLinearBorder;
  __m256i i0[3], i1[3];
  __m256 f0[3], f1[3], in0[3], in1[3];
  const __m256i izero = _mm256_setzero_si256(), ione = _mm256_set1_epi32(1);
  for (int ax = 0; ax < 3; ++ax) {
    const __m256 u = grid_coordinate(q[ax], o.K[ax], o.align_corners);
    const __m256 fl = _mm256_floor_ps(u);
    const __m256i ifl = _mm256_cvttps_epi32(fl);
    const __m256i kmax = _mm256_set1_epi32(o.K[ax] - 1);
    __m256 frac;
    if (border) {
      i0[ax] = ifl;
      i1[ax] = _mm256_add_epi32(ifl, ione);
      frac = sub(u, fl);
      const __m256i K = _mm256_set1_epi32(o.K[ax]);
      auto inside = [&](__m256i i) {
        return _mm256_castsi256_ps(_mm256_andnot_si256(_mm256_cmpgt_epi32(izero, i), _mm256_cmpgt_epi32(K, i)));
      };
      in0[ax] = inside(i0[ax]);
      in1[ax] = inside(i1[ax]);
    } else {
      i0[ax] = _mm256_min_epi32(_mm256_max_epi32(ifl, izero), kmax);
      i1[ax] = _mm256_min_epi32(_mm256_add_epi32(i0[ax], ione), kmax);
      const __m256 raw = sub(u, _mm256_cvtepi32_ps(i0[ax]));
      const __m256 lo = sel(lt(raw, f(0.f)), f(0.f), raw);  // std::max(raw, 0)
      frac = sel(lt(f(1.f), lo), f(1.f), lo);               // std::min(lo, 1)
    }
    f1[ax] = frac;
    f0[ax] = sub(f(1.f), frac);
  }
  __m256 a = f(1.f);
  if (o.window) {
    const __m256 R = mul(f(0.5f), ev);
    const __m256 r2 = add(mul(dv[0], dv[0]), add(mul(dv[1], dv[1]), mul(dv[2], dv[2])));  // squared_norm
    const __m256 t = sub(f(1.f), div(r2, mul(R, R)));
    a = sel(_mm256_cmp_ps(t, f(0.f), _CMP_GT_OQ), mul(mul(t, t), t), f(0.f));
  }
  _mm256_storeu_ps(a_out, a);
  const __m256i Kx = _mm256_set1_epi32(o.K[0]), Ky = _mm256_set1_epi32(o.K[1]);
  __m256 wc[8], ic[8];
  for (int c = 0; c < 8; ++c) {
    const int b[3] = {c & 1, (c >> 1) & 1, (c >> 2) & 1};
    __m256i ii[3];
    __m256 fac[3];
    for (int ax = 0; ax < 3; ++ax) {
      ii[ax] = b[ax] ? i1[ax] : i0[ax];
      fac[ax] = b[ax] ? f1[ax] : f0[ax];
    }
    __m256i flat = _mm256_add_epi32(
        _mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(ii[2], Ky), ii[1]), Kx), ii[0]);
    __m256 wv = mul(mul(fac[0], fac[1]), fac[2]);
    if (border) {
      const __m256 inside = _mm256_and_ps(_mm256_and_ps(b[0] ? in1[0] : in0[0], b[1] ? in1[1] : in0[1]),
                                          b[2] ? in1[2] : in0[2]);
      flat = sel(inside, flat, izero);
      wv = sel(inside, wv, f(0.f));
    }
    wc[c] = mul(a, wv);
    ic[c] = _mm256_castsi256_ps(flat);
  }
  transpose8(wc);
  transpose8(ic);
  for (int j = 0; j < 8; ++j) {
    _mm256_storeu_ps(w[j], wc[j]);
    _mm256_storeu_ps(reinterpret_cast<float*>(idx[j]), ic[j]);
  }
}

#undef LFCC_AVX2

}  // namespace avx2
}  // namespace lfcc
#endif
