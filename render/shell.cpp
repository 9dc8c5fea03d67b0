// The binary shell (Bosma 2000, ch. 8.1, 8.3) and its macro-cell hierarchy.
//
// A hit is a sign change of F - iso (CONVENTIONS.md), so a cell is kept iff
// the bound [lo, hi] of F over it has lo < iso < hi for some iso-value.
//  - Trilinear: F is a convex combination of the cell's eight corners, so
//    [lo, hi] is their range. Built word-parallel (ch. 8.1): threshold two
//    bit planes per iso (v > iso, v < iso), OR each over the four sample
//    rows and the two columns of a cell with 64-bit words, AND the two.
//  - Any other filter: the samples i-1..i+2 per axis (clamped), whose
//    range has mid-point c and half-range r, bound F by c +- L r, L the
//    Lebesgue constant (F - c = sum w (D - c) with sum w = 1, sum |w| <= L^3
//    for the per-axis constant L of a separable filter).
//    Their min/max is reduced separably, one slab of cells at a time.
#include "render/shell.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

#include <algorithm>
#include <bit>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace isocast {

namespace {

int words_for(int bits) { return (bits + 63) / 64; }
int clamp_index(int i, int size) { return i < 0 ? 0 : (i >= size ? size - 1 : i); }

// Threshold n <= 64 samples into two bit words: above (v > iso) and below
// (v < iso). NaN samples are neither.
void threshold_word(const float* p, int n, float iso, std::uint64_t* above, std::uint64_t* below) {
  std::uint64_t a = 0, b = 0;
  int t = 0;
#if defined(__SSE2__)
  const __m128 q = _mm_set1_ps(iso);
  // 16 samples at a time: compare, pack the 0/-1 lanes to bytes, one movemask.
  auto mask16 = [](__m128 c0, __m128 c1, __m128 c2, __m128 c3) {
    const __m128i w01 = _mm_packs_epi32(_mm_castps_si128(c0), _mm_castps_si128(c1));
    const __m128i w23 = _mm_packs_epi32(_mm_castps_si128(c2), _mm_castps_si128(c3));
    return static_cast<std::uint64_t>(_mm_movemask_epi8(_mm_packs_epi16(w01, w23)));
  };
  for (; t + 16 <= n; t += 16) {
    const __m128 v0 = _mm_loadu_ps(p + t), v1 = _mm_loadu_ps(p + t + 4);
    const __m128 v2 = _mm_loadu_ps(p + t + 8), v3 = _mm_loadu_ps(p + t + 12);
    a |= mask16(_mm_cmpgt_ps(v0, q), _mm_cmpgt_ps(v1, q), _mm_cmpgt_ps(v2, q), _mm_cmpgt_ps(v3, q)) << t;
    b |= mask16(_mm_cmplt_ps(v0, q), _mm_cmplt_ps(v1, q), _mm_cmplt_ps(v2, q), _mm_cmplt_ps(v3, q)) << t;
  }
  for (; t + 4 <= n; t += 4) {
    const __m128 v = _mm_loadu_ps(p + t);
    a |= static_cast<std::uint64_t>(_mm_movemask_ps(_mm_cmpgt_ps(v, q))) << t;
    b |= static_cast<std::uint64_t>(_mm_movemask_ps(_mm_cmplt_ps(v, q))) << t;
  }
#endif
  for (; t < n; ++t) {
    a |= static_cast<std::uint64_t>(p[t] > iso) << t;
    b |= static_cast<std::uint64_t>(p[t] < iso) << t;
  }
  *above = a;
  *below = b;
}

// The same for int16 samples: converted to float (exact) 16 at a time, so
// the comparisons are those of a float grid of the same values.
void threshold_word(const std::int16_t* p, int n, float iso, std::uint64_t* above, std::uint64_t* below) {
  float f[64];
  for (int t = 0; t < n; ++t) f[t] = p[t];
  threshold_word(f, n, iso, above, below);
}

// Mask of the valid cell bits in the last word of a row of `cells` cells.
std::uint64_t last_word_mask(int cells) {
  const int rem = cells & 63;
  return rem == 0 ? ~std::uint64_t{0} : (std::uint64_t{1} << rem) - 1;
}

bool keeps_trilinear_bound(const Filter& filter) {
  return filter.taps() == 2 && filter.lebesgue_constant() == 1.0 && filter.conditions().reproduces_constants;
}

}  // namespace

class ShellBuilder {
 public:
  ShellBuilder(const Grid& grid, const Filter& filter, Shell* shell) : g_(grid), filter_(filter), s_(*shell) {}

  void run(std::vector<float> isos) {
    const auto start = std::chrono::steady_clock::now();
    set_isos(std::move(isos));
    allocate();
    if (!s_.bits_.empty() && !s_.isos_.empty()) {
      if (keeps_trilinear_bound(filter_))
        build_trilinear();
      else
        build_bounded();
    }
    build_macro();
    fill_stats(start);
  }

 private:
  // Sort, de-duplicate, reject non-finite iso-values.
  void set_isos(std::vector<float> isos) {
    for (float q : isos)
      if (!std::isfinite(q)) throw std::invalid_argument("shell: iso-value must be finite, got " + std::to_string(q));
    std::sort(isos.begin(), isos.end());
    isos.erase(std::unique(isos.begin(), isos.end()), isos.end());
    s_.isos_ = std::move(isos);
  }

  // Cells per axis (zero on an axis of one sample), row-padded bit words
  // and macro-cells.
  void allocate() {
    s_.cx_ = std::max(g_.nx - 1, 0);
    s_.cy_ = std::max(g_.ny - 1, 0);
    s_.cz_ = std::max(g_.nz - 1, 0);
    s_.wpr_ = words_for(s_.cx_);
    s_.bits_.assign(static_cast<std::size_t>(s_.wpr_) * s_.cy_ * s_.cz_, 0);
    const int m = Shell::kMacro;
    s_.mx_ = (s_.cx_ + m - 1) / m;
    s_.my_ = (s_.cy_ + m - 1) / m;
    s_.mz_ = (s_.cz_ + m - 1) / m;
    s_.macro_.assign(static_cast<std::size_t>(s_.mx_) * s_.my_ * s_.mz_, 0);
  }

  std::uint64_t* cell_row(int j, int k) { return s_.bits_.data() + (j + static_cast<std::int64_t>(s_.cy_) * k) * s_.wpr_; }

  // Trilinear, step 1: threshold every sample row into above/below planes
  // for the iso-values [q0, q1) (layout: row, iso, above/below, word).
  void threshold_planes(int q0, int q1, int swpr, std::vector<std::uint64_t>* planes) const {
    const int nq = q1 - q0;
    const std::int64_t rows = static_cast<std::int64_t>(g_.ny) * g_.nz;
    planes->assign(static_cast<std::size_t>(rows) * nq * 2 * swpr, 0);
    tbb::parallel_for(tbb::blocked_range<std::int64_t>(0, rows), [&](const tbb::blocked_range<std::int64_t>& r) {
      g_.visit([&](const auto* samples) {
        for (std::int64_t row = r.begin(); row != r.end(); ++row) {
          const auto* v = samples + row * g_.nx;
          for (int q = 0; q < nq; ++q) {
            std::uint64_t* above = planes->data() + (row * nq + q) * 2 * swpr;
            std::uint64_t* below = above + swpr;
            for (int w = 0; w < swpr; ++w)
              threshold_word(v + 64 * w, std::min(64, g_.nx - 64 * w), s_.isos_[q0 + q], above + w, below + w);
          }
        }
      });
    });
  }

  // Trilinear: iso-values in batches whose planes fit in about 64 MB.
  void build_trilinear() {
    const int swpr = words_for(g_.nx), nq = static_cast<int>(s_.isos_.size());
    const double plane_bytes = 2.0 * sizeof(std::uint64_t) * swpr * g_.ny * g_.nz;
    const int batch = std::clamp(static_cast<int>((64 << 20) / plane_bytes), 1, nq);
    std::vector<std::uint64_t> planes;
    for (int q0 = 0; q0 < nq; q0 += batch) {
      const int q1 = std::min(nq, q0 + batch);
      threshold_planes(q0, q1, swpr, &planes);
      combine_planes(q1 - q0, swpr, planes);
    }
  }

  // Trilinear, step 2: per cell row, OR the planes of its four sample rows,
  // then each bit with its right neighbour (the carry comes from the next
  // word); a cell is in when some corner is above AND some corner below.
  void combine_planes(int nq, int swpr, const std::vector<std::uint64_t>& planes) {
    auto plane = [&](int j, int k, int q, int side) {
      return planes.data() + ((j + static_cast<std::int64_t>(g_.ny) * k) * nq + q) * 2 * swpr + side * swpr;
    };
    const std::uint64_t tail = last_word_mask(s_.cx_);
    tbb::parallel_for(tbb::blocked_range<int>(0, s_.cz_), [&](const tbb::blocked_range<int>& r) {
      for (int k = r.begin(); k != r.end(); ++k)
        for (int j = 0; j < s_.cy_; ++j) {
          std::uint64_t* out = cell_row(j, k);
          for (int q = 0; q < nq; ++q) {
            const std::uint64_t* p[2][4];  // [above/below][the four sample rows]
            for (int side = 0; side < 2; ++side) {
              p[side][0] = plane(j, k, q, side);
              p[side][1] = plane(j + 1, k, q, side);
              p[side][2] = plane(j, k + 1, q, side);
              p[side][3] = plane(j + 1, k + 1, q, side);
            }
            auto rows_or = [&](int side, int w) {
              return w < swpr ? p[side][0][w] | p[side][1][w] | p[side][2][w] | p[side][3][w] : 0;
            };
            std::uint64_t cur[2] = {rows_or(0, 0), rows_or(1, 0)};
            for (int w = 0; w < s_.wpr_; ++w) {
              const std::uint64_t next[2] = {rows_or(0, w + 1), rows_or(1, w + 1)};
              const std::uint64_t above = cur[0] | (cur[0] >> 1) | (next[0] << 63);
              const std::uint64_t below = cur[1] | (cur[1] >> 1) | (next[1] << 63);
              out[w] |= above & below;
              cur[0] = next[0];
              cur[1] = next[1];
            }
          }
          out[s_.wpr_ - 1] &= tail;
        }
    });
  }

  // Other filters, step 1: the min/max over the filter's support window in
  // i and j (clamped) of one sample slab, one entry per cell (i, j):
  // separable, along i per sample row, then along j over those rows.
  void xy_bounds(int slab, std::vector<float>* mn, std::vector<float>* mx, std::vector<float>* rmn,
                 std::vector<float>* rmx) const {
    const int taps = filter_.taps(), a = taps / 2 - 1;
    const int cx = s_.cx_, cy = s_.cy_;
    rmn->resize(static_cast<std::size_t>(cx) * g_.ny);
    rmx->resize(rmn->size());
    g_.visit([&](const auto* samples) {
      for (int j = 0; j < g_.ny; ++j) {
        const auto* src = samples + g_.index(0, j, slab);
        float* omn = rmn->data() + std::size_t(j) * cx;
        float* omx = rmx->data() + std::size_t(j) * cx;
        if (taps == 4)
          window_row<4>(src, g_.nx, cx, omn, omx);
        else
          window_row<2>(src, g_.nx, cx, omn, omx);
      }
    });
    mn->resize(static_cast<std::size_t>(cx) * cy);
    mx->resize(mn->size());
    for (int j = 0; j < cy; ++j) {
      float* omn = mn->data() + std::size_t(j) * cx;
      float* omx = mx->data() + std::size_t(j) * cx;
      for (int t = 0; t < taps; ++t) {
        const std::size_t row = std::size_t(clamp_index(j - a + t, g_.ny)) * cx;
        if (t == 0) {
          std::copy_n(rmn->data() + row, cx, omn);
          std::copy_n(rmx->data() + row, cx, omx);
        } else {
          combine(omn, omx, rmn->data() + row, rmx->data() + row, cx);
        }
      }
    }
  }

  // out[i] = min/max of src[clamp(i - a + t)], t < taps, for i < n_out; the
  // interior without clamping and with a fixed tap count, so it vectorises.
  template <int kTaps, class T>
  static void window_row(const T* __restrict src, int n, int n_out, float* __restrict mn,
                         float* __restrict mx) {
    constexpr int a = kTaps / 2 - 1;
    const int lo = std::min(a, n_out), hi = std::max(lo, std::min(n_out, n - kTaps + a + 1));
    auto edge = [&](int i) {
      float l = src[clamp_index(i - a, n)], h = l;
      for (int t = 1; t < kTaps; ++t) {
        l = std::min(l, static_cast<float>(src[clamp_index(i - a + t, n)]));
        h = std::max(h, static_cast<float>(src[clamp_index(i - a + t, n)]));
      }
      mn[i] = l;
      mx[i] = h;
    };
    for (int i = 0; i < lo; ++i) edge(i);
    for (int i = lo; i < hi; ++i) {
      float l = src[i - a], h = l;
      for (int t = 1; t < kTaps; ++t) {
        l = std::min(l, static_cast<float>(src[i - a + t]));
        h = std::max(h, static_cast<float>(src[i - a + t]));
      }
      mn[i] = l;
      mx[i] = h;
    }
    for (int i = hi; i < n_out; ++i) edge(i);
  }

  static void combine(float* __restrict mn, float* __restrict mx, const float* __restrict smn,
                      const float* __restrict smx, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i) {
      mn[i] = std::min(mn[i], smn[i]);
      mx[i] = std::max(mx[i], smx[i]);
    }
  }

  // Other filters, step 2: per chunk of cell slabs, keep a ring of the
  // taps() xy-bounds planes a slab needs, reduce them along k, widen by the
  // Lebesgue constant and keep the cell if an iso-value lies strictly inside.
  void build_bounded() {
    const int taps = filter_.taps(), a = taps / 2 - 1;
    const std::size_t plane_size = static_cast<std::size_t>(s_.cx_) * s_.cy_;
    // Chunks of at least 8 slabs: each chunk recomputes taps - 1 planes.
    const int grain = std::max(8, s_.cz_ / 16);
    tbb::parallel_for(tbb::blocked_range<int>(0, s_.cz_, grain), [&](const tbb::blocked_range<int>& r) {
      std::vector<float> ring_mn[Filter::kMaxTaps], ring_mx[Filter::kMaxTaps], rmn, rmx;
      int ring_slab[Filter::kMaxTaps];
      std::fill(ring_slab, ring_slab + taps, -1);
      std::vector<float> mn(plane_size), mx(plane_size);
      std::vector<std::uint8_t> keep;
      for (int k = r.begin(); k != r.end(); ++k) {
        // Bring the planes of sample slabs k-a .. k-a+taps-1 into the ring.
        for (int t = 0; t < taps; ++t) {
          const int s = clamp_index(k - a + t, g_.nz), slot = (k - a + t + taps) % taps;
          if (ring_slab[slot] != s) {
            xy_bounds(s, &ring_mn[slot], &ring_mx[slot], &rmn, &rmx);
            ring_slab[slot] = s;
          }
        }
        // Reduce along k.
        std::copy(ring_mn[0].begin(), ring_mn[0].end(), mn.begin());
        std::copy(ring_mx[0].begin(), ring_mx[0].end(), mx.begin());
        for (int t = 1; t < taps; ++t) combine(mn.data(), mx.data(), ring_mn[t].data(), ring_mx[t].data(), plane_size);
        for (int j = 0; j < s_.cy_; ++j)
          set_bounded_row(cell_row(j, k), mn.data() + std::size_t(j) * s_.cx_, mx.data() + std::size_t(j) * s_.cx_,
                          &keep);
      }
    }, tbb::simple_partitioner());
  }

  // The cell bound from its support range: c +- L r with a partition of
  // unity, else +- L max|D|, where L is the 3D constant of the separable
  // filter, sum |wx wy wz| = (sum |w|)^3, the cube of the per-axis one; kept when an iso-value lies strictly inside.
  // First a branch-free pass (it vectorises): not all below the lowest nor
  // all above the highest iso-value; then, with several, the candidates
  // must not lie between two consecutive ones; then the bits are packed.
  void set_bounded_row(std::uint64_t* out, const float* mn, const float* mx,
                       std::vector<std::uint8_t>* keep_buf) const {
    const double L1 = filter_.lebesgue_constant(), L = L1 * L1 * L1;
    const bool unity = filter_.conditions().reproduces_constants;
    const std::vector<float>& q = s_.isos_;
    const double qmin = q.front(), qmax = q.back();
    auto bound = [&](int i, double* lo, double* hi) {
      const double c = 0.5 * (static_cast<double>(mn[i]) + mx[i]);
      const double half = 0.5 * (static_cast<double>(mx[i]) - mn[i]);
      const double m = L * std::max(std::abs(static_cast<double>(mn[i])), std::abs(static_cast<double>(mx[i])));
      *lo = unity ? c - L * half : -m;
      *hi = unity ? c + L * half : m;
    };
    const int n = s_.cx_;
    keep_buf->resize(n);
    std::uint8_t* keep = keep_buf->data();
    if (unity) {
      // The common case, spelled out branch-free so that it vectorises.
      for (int i = 0; i < n; ++i) {
        const double c = 0.5 * (static_cast<double>(mn[i]) + mx[i]);
        const double half = 0.5 * (static_cast<double>(mx[i]) - mn[i]);
        keep[i] = static_cast<std::uint8_t>((c - L * half < qmax) & (c + L * half > qmin));
      }
    } else {
      for (int i = 0; i < n; ++i) {
        double lo, hi;
        bound(i, &lo, &hi);
        keep[i] = (lo < qmax) & (hi > qmin);
      }
    }
    if (q.size() > 1)
      for (int i = 0; i < n; ++i) {
        if (!keep[i]) continue;
        double lo, hi;
        bound(i, &lo, &hi);
        // Some iso-value lies above lo (lo < qmax): the first of them must be below hi.
        keep[i] = *std::upper_bound(q.begin(), q.end(), lo, [](double v, float x) { return v < x; }) < hi;
      }
    for (int w = 0; w < s_.wpr_; ++w) {
      std::uint64_t word = 0;
      const int end = std::min(64, n - 64 * w);
      for (int b = 0; b < end; ++b) word |= static_cast<std::uint64_t>(keep[64 * w + b]) << b;
      out[w] = word;
    }
  }

  // Macro-cells: OR the cell rows of each macro-cell row; with kMacro = 8,
  // byte b of word w of that OR is macro-cell 8 w + b.
  void build_macro() {
    static_assert(64 % Shell::kMacro == 0, "macro-cells must tile a 64-bit word");
    const int m = Shell::kMacro, per_word = 64 / m;
    const std::uint64_t cell_mask = (m == 64) ? ~std::uint64_t{0} : (std::uint64_t{1} << m) - 1;
    tbb::parallel_for(tbb::blocked_range<int>(0, s_.mz_), [&](const tbb::blocked_range<int>& r) {
      std::vector<std::uint64_t> acc(s_.wpr_);
      for (int mk = r.begin(); mk != r.end(); ++mk)
        for (int mj = 0; mj < s_.my_; ++mj) {
          std::fill(acc.begin(), acc.end(), 0);
          for (int k = mk * m; k < std::min((mk + 1) * m, s_.cz_); ++k)
            for (int j = mj * m; j < std::min((mj + 1) * m, s_.cy_); ++j) {
              const std::uint64_t* row = cell_row(j, k);
              for (int w = 0; w < s_.wpr_; ++w) acc[w] |= row[w];
            }
          for (int mi = 0; mi < s_.mx_; ++mi) {
            const std::uint64_t bits = (acc[mi / per_word] >> (m * (mi % per_word))) & cell_mask;
            s_.macro_[mi + static_cast<std::int64_t>(s_.mx_) * (mj + static_cast<std::int64_t>(s_.my_) * mk)] =
                bits != 0;
          }
        }
    });
  }

  void fill_stats(std::chrono::steady_clock::time_point start) {
    ShellStats& st = s_.stats_;
    st.cells = static_cast<std::int64_t>(s_.cx_) * s_.cy_ * s_.cz_;
    st.cells_in_shell = 0;
    for (std::uint64_t w : s_.bits_) st.cells_in_shell += std::popcount(w);
    st.bytes = static_cast<std::int64_t>(s_.bits_.size() * sizeof(std::uint64_t) + s_.macro_.size());
    st.build_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  }

  const Grid& g_;
  const Filter& filter_;
  Shell& s_;
};

Shell Shell::build(const Grid& grid, const Filter& filter, std::vector<float> isos) {
  if (grid.size() != static_cast<std::int64_t>(std::max(grid.nx, 0)) * std::max(grid.ny, 0) * std::max(grid.nz, 0))
    throw std::invalid_argument("shell: grid sample count does not match its dimensions");
  Shell shell;
  ShellBuilder(grid, filter, &shell).run(std::move(isos));
  return shell;
}

Shell Shell::build_inclusive(const Grid& grid, const Filter& filter, const std::vector<float>& isos) {
  std::vector<float> widened;
  widened.reserve(2 * isos.size());
  for (float iso : isos) {
    widened.push_back(std::nextafter(iso, -std::numeric_limits<float>::infinity()));
    widened.push_back(std::nextafter(iso, std::numeric_limits<float>::infinity()));
  }
  return build(grid, filter, std::move(widened));
}

}  // namespace isocast
