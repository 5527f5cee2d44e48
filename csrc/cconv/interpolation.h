// Filter-grid coordinates and interpolation weights of the continuous convolution.
//
// grid_coordinate: cube coordinate q in [-0.5, 0.5] -> grid coordinate u along one
// axis of K cells (Open3D semantics):
//   align_corners: u = (q + 0.5) (K - 1)         (outer voxel centres on the boundary)
//   otherwise:     u = q K + K/2 - (K even ? 0.5 : 0)
//
// interpolate: u = (ux, uy, uz) -> the filter taps touched, as flat indices
// iz*Ky*Kx + iy*Kx + ix, with weights and, when dw != nullptr, dw/du (3 per tap).
//   kLinear:       8 taps, i0 = clamp(floor(u), 0, K-1), i1 = min(i0+1, K-1),
//                  fraction clamped to [0, 1] (coordinate clamping);
//   kLinearBorder: 8 taps, zero outside the grid (weight 0, index 0);
//   kNearest:      1 tap, clamp(round(u), 0, K-1), weight 1.
// Tap order: bit 0 = x, bit 1 = y, bit 2 = z of (i0, i1), as in Open3D.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace lfcc {

enum class Interpolation { kLinear = 0, kLinearBorder = 1, kNearest = 2 };

inline int taps_per_point(Interpolation mode) { return mode == Interpolation::kNearest ? 1 : 8; }

template <typename T>
inline T grid_scale(int K, bool align_corners) {
  return align_corners ? T(K - 1) : T(K);
}

template <typename T>
inline T grid_coordinate(T q, int K, bool align_corners) {
  if (align_corners) return (q + T(0.5)) * T(K - 1);
  return q * T(K) + T(K / 2) - (K % 2 == 0 ? T(0.5) : T(0));
}

// K = {Kx, Ky, Kz}
template <typename T>
inline void interpolate(Interpolation mode, const T* u, const int* K, int32_t* idx, T* w, T* dw) {
  if (mode == Interpolation::kNearest) {
    int i[3];
    for (int a = 0; a < 3; ++a) i[a] = std::min(std::max(int(std::round(u[a])), 0), K[a] - 1);
    idx[0] = (i[2] * K[1] + i[1]) * K[0] + i[0];
    w[0] = T(1);
    if (dw) dw[0] = dw[1] = dw[2] = T(0);
    return;
  }
  int i0[3], i1[3];
  T f[3], df[3];
  bool inside0[3], inside1[3];
  for (int a = 0; a < 3; ++a) {
    const T fl = std::floor(u[a]);
    if (mode == Interpolation::kLinear) {
      i0[a] = std::min(std::max(int(fl), 0), K[a] - 1);
      i1[a] = std::min(i0[a] + 1, K[a] - 1);
      const T raw = u[a] - T(i0[a]);
      f[a] = std::min(std::max(raw, T(0)), T(1));
      df[a] = (raw >= T(0) && raw <= T(1)) ? T(1) : T(0);
      inside0[a] = inside1[a] = true;
    } else {
      i0[a] = int(fl);
      i1[a] = i0[a] + 1;
      f[a] = u[a] - fl;
      df[a] = T(1);
      inside0[a] = i0[a] >= 0 && i0[a] < K[a];
      inside1[a] = i1[a] >= 0 && i1[a] < K[a];
    }
  }
  for (int c = 0; c < 8; ++c) {
    const int bx = c & 1, by = (c >> 1) & 1, bz = (c >> 2) & 1;
    const int b[3] = {bx, by, bz};
    bool inside = true;
    int ii[3];
    T fac[3], dfac[3];
    for (int a = 0; a < 3; ++a) {
      ii[a] = b[a] ? i1[a] : i0[a];
      inside = inside && (b[a] ? inside1[a] : inside0[a]);
      fac[a] = b[a] ? f[a] : T(1) - f[a];
      dfac[a] = b[a] ? df[a] : -df[a];
    }
    if (!inside) {
      idx[c] = 0;
      w[c] = T(0);
      if (dw) dw[3 * c] = dw[3 * c + 1] = dw[3 * c + 2] = T(0);
      continue;
    }
    idx[c] = (ii[2] * K[1] + ii[1]) * K[0] + ii[0];
    w[c] = fac[0] * fac[1] * fac[2];
    if (dw) {
      dw[3 * c + 0] = dfac[0] * fac[1] * fac[2];
      dw[3 * c + 1] = fac[0] * dfac[1] * fac[2];
      dw[3 * c + 2] = fac[0] * fac[1] * dfac[2];
    }
  }
}

}  // namespace lfcc
