// Coordinate mappings of the continuous convolution and their Jacobians.
//
// Input: p, a relative position scaled to the unit ball, p = 2 (x_i - x) / extent.
// Output: q in the cube [-0.5, 0.5]^3 and, when J != nullptr, J = dq/dp
// (row-major 3x3). Semantics follow Open3D's CoordinateTransformation.h.
//
// The maps are continuous and positively homogeneous of degree 1, so their
// Jacobians are bounded, but they are not differentiable on a few sets. There we
// return the Jacobian that central finite differences along the coordinate axes
// give, so gradients stay finite and gradcheck holds even on those sets:
//   - the centre (p = 0, and the Open3D cut-off |p|^2 < 1e-12): 0.5 I;
//   - the z axis (x = y = 0) in the cylinder->cube step: identity in (x, y);
//   - the kinks |x| = |y| (cylinder->cube) and 5/4 z^2 = x^2 + y^2
//     (ball->cylinder): the mean of the Jacobians of the two branches;
//   - ties of max|p_k| (radial): half the derivative of max|p_k| per tied axis.
#pragma once

#include <cmath>

namespace lfcc {

enum class Mapping { kBallToCubeVolumePreserving = 0, kBallToCubeRadial = 1, kIdentity = 2 };

namespace detail {

// atan(x) for |x| <= 1. In float32: Cephes' atanf (one reduction by pi/4, a degree-9 odd
// polynomial, ~2e-7 relative error), whose every operation geometry_avx2.h repeats lane by lane,
// so the scalar and vector geometry give the same bits; in float64 std::atan.
inline float atan_unit(float x) {
  const float ax = std::abs(x);
  const bool big = ax > 0.4142135623730950f;  // tan(pi/8)
  const float xr = big ? (ax - 1.f) / (ax + 1.f) : ax;
  const float z = xr * xr;
  const float poly = (((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z -
                      3.33329491539e-1f) * z * xr + xr;
  return std::copysign((big ? 0.78539816339744830962f : 0.f) + poly, x);
}
inline double atan_unit(double x) { return std::atan(x); }

template <typename T>
inline void set_identity(T* J, T s) {
  for (int k = 0; k < 9; ++k) J[k] = T(0);
  J[0] = J[4] = J[8] = s;
}

// Ball -> cylinder, "case A" (5/4 z^2 > x^2 + y^2): the polar caps.
template <typename T>
inline void cylinder_cap(const T* p, T n, T* c, T* J) {
  const T az = std::abs(p[2]);
  const T sz = p[2] >= T(0) ? T(1) : T(-1);
  const T den = n + az;
  const T s = std::sqrt(T(3) * n / den);
  c[0] = p[0] * s;
  c[1] = p[1] * s;
  c[2] = std::copysign(n, p[2]);
  if (!J) return;
  const T dg_dn = T(3) * az / (den * den);
  const T dg_daz = -T(3) * n / (den * den);
  T ds[3];
  for (int j = 0; j < 3; ++j) ds[j] = (dg_dn * p[j] / n + (j == 2 ? dg_daz * sz : T(0))) / (T(2) * s);
  for (int j = 0; j < 3; ++j) {
    J[0 * 3 + j] = (j == 0 ? s : T(0)) + p[0] * ds[j];
    J[1 * 3 + j] = (j == 1 ? s : T(0)) + p[1] * ds[j];
    J[2 * 3 + j] = sz * p[j] / n;
  }
}

// Ball -> cylinder, "case B": the mantle.
template <typename T>
inline void cylinder_mantle(const T* p, T n, T* c, T* J) {
  const T r = std::sqrt(p[0] * p[0] + p[1] * p[1]);
  const T s = n / r;
  c[0] = p[0] * s;
  c[1] = p[1] * s;
  c[2] = T(1.5) * p[2];
  if (!J) return;
  T ds[3];
  for (int j = 0; j < 3; ++j) ds[j] = p[j] / (n * r) - (j < 2 ? n * p[j] / (r * r * r) : T(0));
  for (int j = 0; j < 3; ++j) {
    J[0 * 3 + j] = (j == 0 ? s : T(0)) + p[0] * ds[j];
    J[1 * 3 + j] = (j == 1 ? s : T(0)) + p[1] * ds[j];
    J[2 * 3 + j] = (j == 2 ? T(1.5) : T(0));
  }
}

// Cylinder -> cube in the (x, y) plane, branch where |b| <= |a| for (a, b) =
// (x, y) (swap = false) or (y, x) (swap = true). K is the 2x2 Jacobian of
// (x', y') with respect to (x, y).
template <typename T>
inline void square_branch(T X, T Y, bool swap, T* out, T* K) {
  const T a = swap ? Y : X, b = swap ? X : Y;
  const T rho2 = X * X + Y * Y;
  const T rho = std::sqrt(rho2);
  const T sa = a >= T(0) ? T(1) : T(-1);
  const T t = std::copysign(rho, a);
  const T theta = atan_unit(b / a);
  const T k = T(4.0 / M_PI);
  const T va = t, vb = t * k * theta;
  out[swap ? 1 : 0] = va;
  out[swap ? 0 : 1] = vb;
  if (!K) return;
  // derivatives with respect to (a, b)
  const T dt_da = sa * a / rho, dt_db = sa * b / rho;
  const T dth_da = -b / rho2, dth_db = a / rho2;
  const T dvb_da = k * (theta * dt_da + t * dth_da);
  const T dvb_db = k * (theta * dt_db + t * dth_db);
  if (!swap) {
    K[0] = dt_da; K[1] = dt_db;
    K[2] = dvb_da; K[3] = dvb_db;
  } else {  // a = Y, b = X; rows (x', y') = (vb, va); columns (x, y) = (b, a)
    K[0] = dvb_db; K[1] = dvb_da;
    K[2] = dt_db; K[3] = dt_da;
  }
}

template <typename T>
inline void volume_preserving(const T* p, T* q, T* J) {
  const T r2 = p[0] * p[0] + p[1] * p[1];
  const T n2 = r2 + p[2] * p[2];
  if (n2 < T(1e-12)) {
    q[0] = q[1] = q[2] = T(0);
    if (J) set_identity(J, T(0.5));
    return;
  }
  const T n = std::sqrt(n2);
  T c[3], Jc[9];
  const T cap = T(5.0 / 4) * p[2] * p[2];
  if (cap > r2) {
    cylinder_cap(p, n, c, J ? Jc : nullptr);
  } else {
    cylinder_mantle(p, n, c, J ? Jc : nullptr);
    if (J && cap == r2) {
      T c2[3], Jc2[9];
      cylinder_cap(p, n, c2, Jc2);
      for (int k = 0; k < 9; ++k) Jc[k] = T(0.5) * (Jc[k] + Jc2[k]);
    }
  }
  T K[4] = {T(1), T(0), T(0), T(1)};
  T s[2];
  const T rho2 = c[0] * c[0] + c[1] * c[1];
  if (rho2 < T(1e-12)) {
    s[0] = s[1] = T(0);
  } else {
    const bool x_major = std::abs(c[1]) <= std::abs(c[0]);
    square_branch(c[0], c[1], !x_major, s, J ? K : nullptr);
    if (J && std::abs(c[1]) == std::abs(c[0])) {
      T s2[2], K2[4];
      square_branch(c[0], c[1], true, s2, K2);
      for (int k = 0; k < 4; ++k) K[k] = T(0.5) * (K[k] + K2[k]);
    }
  }
  q[0] = T(0.5) * s[0];
  q[1] = T(0.5) * s[1];
  q[2] = T(0.5) * c[2];
  if (!J) return;
  for (int j = 0; j < 3; ++j) {
    J[0 * 3 + j] = T(0.5) * (K[0] * Jc[0 * 3 + j] + K[1] * Jc[1 * 3 + j]);
    J[1 * 3 + j] = T(0.5) * (K[2] * Jc[0 * 3 + j] + K[3] * Jc[1 * 3 + j]);
    J[2 * 3 + j] = T(0.5) * Jc[2 * 3 + j];
  }
}

template <typename T>
inline void radial(const T* p, T* q, T* J) {
  const T ax = std::abs(p[0]), ay = std::abs(p[1]), az = std::abs(p[2]);
  const T m = std::max(ax, std::max(ay, az));
  if (m < T(1e-8)) {
    q[0] = q[1] = q[2] = T(0);
    if (J) set_identity(J, T(0.5));
    return;
  }
  const T n = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
  const T f = T(0.5) * n / m;
  for (int j = 0; j < 3; ++j) q[j] = f * p[j];
  if (!J) return;
  // dm/dp: sign of the largest component; at a tie, moving one tied component
  // changes m on one side only, so central differences along that axis see half
  const T a[3] = {ax, ay, az};
  int ties = 0;
  for (int l = 0; l < 3; ++l) ties += a[l] == m;
  T df[3];
  for (int l = 0; l < 3; ++l) {
    const T dm = a[l] == m ? (p[l] >= T(0) ? T(1) : T(-1)) / T(ties > 1 ? 2 : 1) : T(0);
    df[l] = T(0.5) * (p[l] / (n * m) - n * dm / (m * m));
  }
  for (int j = 0; j < 3; ++j)
    for (int l = 0; l < 3; ++l) J[j * 3 + l] = (j == l ? f : T(0)) + p[j] * df[l];
}

}  // namespace detail

// q = Lambda(p) and, if J != nullptr, J = dq/dp.
template <typename T>
inline void map_to_cube(Mapping mapping, const T* p, T* q, T* J) {
  switch (mapping) {
    case Mapping::kBallToCubeVolumePreserving:
      detail::volume_preserving(p, q, J);
      return;
    case Mapping::kBallToCubeRadial:
      detail::radial(p, q, J);
      return;
    case Mapping::kIdentity:
      for (int j = 0; j < 3; ++j) q[j] = T(0.5) * p[j];
      if (J) detail::set_identity(J, T(0.5));
      return;
  }
}

}  // namespace lfcc
