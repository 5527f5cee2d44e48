// CPU kernel of lfcc::radius_search (semantics in radius_search.h).
#include "radius_search.h"

#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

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
    sorted_pts_.resize(3 * n);
    for (int64_t i = 0; i < n; ++i)
      for (int a = 0; a < 3; ++a) sorted_pts_[3 * i + a] = pts[order_[i] * 3 + a];
  }

  // Calls fn(sorted_position, original_index) for every point in the cells that
  // can hold points within the radius of q.
  template <typename Fn>
  inline void for_each_candidate(const T* q, Fn&& fn) const {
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
        for (int64_t s = b; s < e; ++s) fn(&sorted_pts_[3 * s], order_[s]);
      }
    }
  }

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
  std::vector<T> sorted_pts_;
};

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
  auto visit = [&](int64_t qi, auto&& emit) {
    const T* q = qs + 3 * qi;
    grid.for_each_candidate(q, [&](const T* p, int64_t idx) {
      const T d[3] = {p[0] - q[0], p[1] - q[1], p[2] - q[2]};
      const T d2 = squared_norm(d);
      if (d2 > r2) return;
      if (ignore_query_point && p[0] == q[0] && p[1] == q[1] && p[2] == q[2]) return;
      emit(idx, d2);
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
    for (int64_t c = cb; c < ce; ++c) {
      auto& idx = chunk_idx[c];
      auto& d2s = chunk_d2[c];
      for (int64_t qi = c * grain; qi < std::min(m, (c + 1) * grain); ++qi) {
        const size_t before = idx.size();
        visit(qi, [&](int64_t i, T d2) {
          idx.push_back(i);
          d2s.push_back(d2);
        });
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
