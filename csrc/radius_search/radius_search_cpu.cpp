// CPU kernel of lfcc::radius_search (semantics in radius_search.h).
#include "radius_search.h"

#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>
#include <vector>

#include "../cpu_features.h"

#ifdef LFCC_X86_64
#include <immintrin.h>
#endif

namespace lfcc {
namespace {

constexpr int64_t kMaxCellsPerAxis = int64_t(1) << 20;
// Cells of edge about radius / kReach; a query scans (2 kReach + 1)^3 cells. kReach = 2
// (125 smaller cells) measured no faster than 27 cells of edge radius here.
constexpr int64_t kReach = 1;

template <typename T>
class CellGrid {
 public:
  CellGrid(const T* pts, int64_t n, double reach) : n_points_(n) {
    double lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
    for (int a = 0; a < 3; ++a) {
      lo[a] = n ? pts[a] : 0.0;
      hi[a] = lo[a];
    }
    for (int64_t i = 0; i < n; ++i)
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], double(pts[i * 3 + a]));
        hi[a] = std::max(hi[a], double(pts[i * 3 + a]));
      }
    double span = 0;
    for (int a = 0; a < 3; ++a) span = std::max(span, hi[a] - lo[a]);
    // cells no smaller than the reach (cell_reach), and few enough per axis for 64-bit keys
    cell_ = std::max(reach / double(kReach), span / double(kMaxCellsPerAxis - 2 * kReach));
    if (!(cell_ > 0)) cell_ = 1;
    int64_t ncells = 1;
    for (int a = 0; a < 3; ++a) {
      origin_[a] = lo[a];
      dims_[a] = int64_t(std::floor((hi[a] - lo[a]) / cell_)) + 1;
      ncells *= dims_[a];
    }
    dense_ = ncells <= 8 * n + 65536;
    std::vector<int64_t> key(n);
    for (int64_t i = 0; i < n; ++i) key[i] = point_cell_key(pts + i * 3);
    // stable counting / comparison sort by cell key
    order_.resize(n);
    if (dense_) {
      cell_start_.assign(ncells + 1, 0);
      for (int64_t i = 0; i < n; ++i) ++cell_start_[key[i] + 1];
      for (int64_t c = 0; c < ncells; ++c) cell_start_[c + 1] += cell_start_[c];
      std::vector<int64_t> fill(cell_start_.begin(), cell_start_.end() - 1);
      for (int64_t i = 0; i < n; ++i) order_[fill[key[i]]++] = i;
    } else {
      for (int64_t i = 0; i < n; ++i) order_[i] = i;
      std::stable_sort(order_.begin(), order_.end(), [&](int64_t a, int64_t b) { return key[a] < key[b]; });
      sorted_keys_.resize(n);
      for (int64_t i = 0; i < n; ++i) sorted_keys_[i] = key[order_[i]];
    }
    for (int a = 0; a < 3; ++a) {  // by axis, 8 values of slack past the end for scan_run_avx2
      sorted_axis_[a].assign(n + 8, T(0));
      for (int64_t i = 0; i < n; ++i) sorted_axis_[a][i] = pts[order_[i] * 3 + a];
    }
  }

  // Calls fn(first, last) for each run [first, last) of sorted points in the cells that can hold
  // points within the radius of q, in the scan's order (one run per (z, y) row of cells).
  template <typename Fn>
  inline void for_each_candidate_run(const T* q, Fn&& fn) const {
    if (n_points_ == 0) return;
    int64_t c[3];
    for (int a = 0; a < 3; ++a) {
      const double f = std::floor((double(q[a]) - origin_[a]) / cell_);
      c[a] = int64_t(std::min(std::max(f, -double(kReach + 1)), double(dims_[a] + kReach)));
    }
    const int64_t x0 = std::max<int64_t>(c[0] - kReach, 0), x1 = std::min<int64_t>(c[0] + kReach, dims_[0] - 1);
    if (x0 > x1) return;
    for (int64_t z = c[2] - kReach; z <= c[2] + kReach; ++z) {
      if (z < 0 || z >= dims_[2]) continue;
      for (int64_t y = c[1] - kReach; y <= c[1] + kReach; ++y) {
        if (y < 0 || y >= dims_[1]) continue;
        const int64_t base = (z * dims_[1] + y) * dims_[0];
        int64_t b, e;
        if (dense_) {
          b = cell_start_[base + x0];
          e = cell_start_[base + x1 + 1];
        } else {
          b = std::lower_bound(sorted_keys_.begin(), sorted_keys_.end(), base + x0) - sorted_keys_.begin();
          e = std::upper_bound(sorted_keys_.begin() + b, sorted_keys_.end(), base + x1) - sorted_keys_.begin();
        }
        if (b < e) fn(b, e);
      }
    }
  }
  const T* sorted_axis(int a) const { return sorted_axis_[a].data(); }
  int64_t original_index(int64_t s) const { return order_[s]; }

 private:
  void point_cell(const T* p, int64_t* c) const {
    for (int a = 0; a < 3; ++a)
      c[a] = std::min(std::max(int64_t(std::floor((double(p[a]) - origin_[a]) / cell_)), int64_t(0)), dims_[a] - 1);
  }
  int64_t point_cell_key(const T* p) const {
    int64_t c[3];
    point_cell(p, c);
    return (c[2] * dims_[1] + c[1]) * dims_[0] + c[0];
  }

  int64_t n_points_;
  double origin_[3];
  double cell_;
  int64_t dims_[3];
  bool dense_;
  std::vector<int64_t> cell_start_, sorted_keys_, order_;
  std::vector<T> sorted_axis_[3];  // the points' x, y and z in sorted order
};

#ifdef LFCC_X86_64
// For each 8-bit mask, the lanes of its set bits in order: left-packs a vector's hits.
struct PackTable {
  alignas(32) int32_t lanes[256][8] = {};
  PackTable() {
    for (int m = 0; m < 256; ++m)
      for (int l = 0, k = 0; l < 8; ++l)
        if (m >> l & 1) lanes[m][k++] = l;
  }
};

// The hits of query q among sorted points [b, e) (by axis: x, y, z, with slack past the end), 8 per
// AVX2 vector: their sorted positions into pos and squared distances into d2 (room for e - b + 8 each);
// returns how many. The same operations as the scalar scan in the same order (squared_norm, the test
// !(d2 > r2), the exact self test), so the same pairs, order and distances.
__attribute__((target("avx2"))) int64_t scan_run_avx2(const float* const* axis, int64_t b, int64_t e, const float* q,
                                                      float r2, bool ignore_query_point, int32_t* pos, float* d2) {
  static const PackTable table;
  const __m256 qx = _mm256_set1_ps(q[0]), qy = _mm256_set1_ps(q[1]), qz = _mm256_set1_ps(q[2]);
  const __m256 radius2 = _mm256_set1_ps(r2);
  const __m256i iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  int64_t count = 0;
  for (int64_t s = b; s < e; s += 8) {
    const __m256 x = _mm256_loadu_ps(axis[0] + s), y = _mm256_loadu_ps(axis[1] + s), z = _mm256_loadu_ps(axis[2] + s);
    const __m256 dx = _mm256_sub_ps(x, qx), dy = _mm256_sub_ps(y, qy), dz = _mm256_sub_ps(z, qz);
    const __m256 dist2 = _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_add_ps(_mm256_mul_ps(dy, dy), _mm256_mul_ps(dz, dz)));
    __m256 hit = _mm256_cmp_ps(dist2, radius2, _CMP_NGT_UQ);
    if (ignore_query_point) {
      const __m256 self = _mm256_and_ps(_mm256_and_ps(_mm256_cmp_ps(x, qx, _CMP_EQ_OQ), _mm256_cmp_ps(y, qy, _CMP_EQ_OQ)),
                                        _mm256_cmp_ps(z, qz, _CMP_EQ_OQ));
      hit = _mm256_andnot_ps(self, hit);
    }
    const int in_run = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(int32_t(std::min<int64_t>(e - s, 8))), iota)));
    const int m = _mm256_movemask_ps(hit) & in_run;
    const __m256i lanes = _mm256_load_si256(reinterpret_cast<const __m256i*>(table.lanes[m]));
    _mm256_storeu_ps(d2 + count, _mm256_permutevar8x32_ps(dist2, lanes));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(pos + count), _mm256_add_epi32(_mm256_set1_epi32(int32_t(s)), lanes));
    count += __builtin_popcount(unsigned(m));
  }
  return count;
}
#endif

// Cell edge for radius r: the largest per-axis |p - q| of a pair that passes the
// rounded test squared_norm(d) <= r * r (under 2 ulps over r), plus the double
// rounding of cell coordinates (under 2^-30 cells at 2^20 cells per axis), so every
// such pair lies within the 27 cells scanned.
template <typename T>
double cell_reach(T r) {
  return double(r) * (1 + 16 * double(std::numeric_limits<T>::epsilon()) + std::ldexp(1.0, -30));
}

template <typename T>
void search(const at::Tensor& points, const at::Tensor& queries, double radius, bool ignore_query_point,
            at::Tensor& row_splits, at::Tensor& indices, at::Tensor& sqdist) {
  const int64_t n = points.size(0), m = queries.size(0);
  const T* pts = points.data_ptr<T>();
  const T* qs = queries.data_ptr<T>();
  const T r = T(radius), r2 = r * r;
  const CellGrid<T> grid(pts, n, cell_reach(r));
  const T* axis[3] = {grid.sorted_axis(0), grid.sorted_axis(1), grid.sorted_axis(2)};
  // float32 on an AVX2 CPU: 8 candidates per vector (scan_run_avx2), else one at a time
  const bool vector_scan = std::is_same<T, float>::value && cpu_features().avx2_fma && n < (int64_t(1) << 31) - 8;
  auto visit = [&](int64_t qi, std::vector<int64_t>& idx, std::vector<T>& d2s, std::vector<int32_t>& pos,
                   std::vector<T>& run_d2) {
    const T* q = qs + 3 * qi;
    grid.for_each_candidate_run(q, [&](int64_t b, int64_t e) {
#ifdef LFCC_X86_64
      if constexpr (std::is_same<T, float>::value) {
        if (vector_scan) {
          if (pos.size() < size_t(e - b + 8)) {
            pos.resize(e - b + 8);
            run_d2.resize(e - b + 8);
          }
          const int64_t hits = scan_run_avx2(axis, b, e, q, r2, ignore_query_point, pos.data(), run_d2.data());
          for (int64_t j = 0; j < hits; ++j) {
            idx.push_back(grid.original_index(pos[j]));
            d2s.push_back(run_d2[j]);
          }
          return;
        }
      }
#endif
      for (int64_t s = b; s < e; ++s) {
        const T p[3] = {axis[0][s], axis[1][s], axis[2][s]};
        const T d[3] = {p[0] - q[0], p[1] - q[1], p[2] - q[2]};
        const T d2 = squared_norm(d);
        if (d2 > r2) continue;
        if (ignore_query_point && p[0] == q[0] && p[1] == q[1] && p[2] == q[2]) continue;
        idx.push_back(grid.original_index(s));
        d2s.push_back(d2);
      }
    });
  };
  // One pass over the candidates: each chunk of queries keeps its hits, then copies
  // them to their CSR place once the row splits are known.
  int64_t* rs = row_splits.data_ptr<int64_t>();
  rs[0] = 0;
  const int64_t grain = 256;
  const int64_t nchunks = (m + grain - 1) / grain;
  std::vector<std::vector<int64_t>> chunk_idx(nchunks);
  std::vector<std::vector<T>> chunk_d2(nchunks);
  at::parallel_for(0, nchunks, 1, [&](int64_t cb, int64_t ce) {
    std::vector<int32_t> pos;
    std::vector<T> run_d2;
    for (int64_t c = cb; c < ce; ++c) {
      auto& idx = chunk_idx[c];
      auto& d2s = chunk_d2[c];
      for (int64_t qi = c * grain; qi < std::min(m, (c + 1) * grain); ++qi) {
        const size_t before = idx.size();
        visit(qi, idx, d2s, pos, run_d2);
        rs[qi + 1] = int64_t(idx.size() - before);
      }
    }
  });
  for (int64_t qi = 0; qi < m; ++qi) rs[qi + 1] += rs[qi];
  indices.resize_({rs[m]});
  sqdist.resize_({rs[m]});
  int64_t* out_idx = indices.data_ptr<int64_t>();
  T* out_d2 = sqdist.data_ptr<T>();
  at::parallel_for(0, nchunks, 1, [&](int64_t cb, int64_t ce) {
    for (int64_t c = cb; c < ce; ++c) {
      const int64_t start = rs[c * grain];
      std::copy(chunk_idx[c].begin(), chunk_idx[c].end(), out_idx + start);
      std::copy(chunk_d2[c].begin(), chunk_d2[c].end(), out_d2 + start);
    }
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor> radius_search_cpu(const at::Tensor& points, const at::Tensor& queries,
                                                                 double radius, bool ignore_query_point) {
  TORCH_CHECK(points.dim() == 2 && points.size(1) == 3, "points must be [N, 3], got ", points.sizes());
  TORCH_CHECK(queries.dim() == 2 && queries.size(1) == 3, "queries must be [M, 3], got ", queries.sizes());
  TORCH_CHECK(points.scalar_type() == queries.scalar_type(), "points and queries must share one dtype");
  TORCH_CHECK(points.scalar_type() == at::kFloat || points.scalar_type() == at::kDouble,
              "points must be float32 or float64");
  TORCH_CHECK(std::isfinite(radius) && radius >= 0, "radius must be finite and >= 0, got ", radius);
  const auto p = points.contiguous(), q = queries.contiguous();
  auto row_splits = at::empty({q.size(0) + 1}, p.options().dtype(at::kLong));
  auto indices = at::empty({0}, p.options().dtype(at::kLong));
  auto sqdist = at::empty({0}, p.options());
  AT_DISPATCH_FLOATING_TYPES(p.scalar_type(), "radius_search",
                             [&] { search<scalar_t>(p, q, radius, ignore_query_point, row_splits, indices, sqdist); });
  return {row_splits, indices, sqdist};
}

TORCH_LIBRARY_IMPL(lfcc, CPU, m) { m.impl("radius_search", &radius_search_cpu); }

}  // namespace lfcc
