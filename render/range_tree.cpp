// The min/max pyramid of range_tree.h: the brick bounds in about one pass
// over the samples (separable, one brick row at a time: the rows of its j-
// and k-windows folded element by element into one row, in the samples'
// own type, then each brick's i-window of that row), then each level from
// the one below.
#include "render/range_tree.h"

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include <algorithm>
#include <cstdint>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>
#include <type_traits>

namespace isocast {
namespace {

constexpr float kInfF = std::numeric_limits<float>::infinity();

// NaN samples are ignored, as the shell's thresholds ignore them.
inline float fmin_nan(float a, float b) { return b < a ? b : a; }
inline float fmax_nan(float a, float b) { return b > a ? b : a; }

// The sample window [first, last] (clamped) of brick b along an axis of
// n samples and `cells` cells: the union of its cells' windows
// i - a .. i - a + taps - 1.
void brick_window(int b, int n, int cells, int taps, int* first, int* last) {
  const int a = taps / 2 - 1, K = RangeTree::kBrick;
  const int c0 = b * K, c1 = std::min((b + 1) * K, cells) - 1;
  *first = std::clamp(c0 - a, 0, n - 1);
  *last = std::clamp(c1 - a + taps - 1, 0, n - 1);
}

// A double bound to float, rounded outward.
float down(double x) {
  float f = static_cast<float>(x);
  if (static_cast<double>(f) > x) f = std::nextafter(f, -kInfF);
  return f;
}
float up(double x) {
  float f = static_cast<float>(x);
  if (static_cast<double>(f) < x) f = std::nextafter(f, kInfF);
  return f;
}

// Storage for n bounds, first touched by the caller: on Linux advised for
// transparent huge pages (fresh 4 kB pages cost 2 to 5.4 ms per MB to fault
// in and clear on the virtual machine measured, docs/bench/README.md; huge
// pages 0.06 to 0.2), which changes no value.
void reserve_bounds(std::vector<float>* v, std::size_t n) {
  v->clear();
  v->reserve(n);
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr std::uintptr_t kPage = 4096;
  const auto first = (reinterpret_cast<std::uintptr_t>(v->data()) + kPage - 1) & ~(kPage - 1);
  const auto last = (reinterpret_cast<std::uintptr_t>(v->data() + n)) & ~(kPage - 1);
  if (n * sizeof(float) >= (std::size_t{2} << 20) && last > first)
    madvise(reinterpret_cast<void*>(first), last - first, MADV_HUGEPAGE);  // advice only: failure is harmless
#endif
}

}  // namespace

void coarser_bounds(const int n[3], const std::vector<float>& lo, const std::vector<float>& hi, int out_n[3],
                    std::vector<float>* out_lo, std::vector<float>* out_hi) {
  for (int ax = 0; ax < 3; ++ax) out_n[ax] = (n[ax] + 1) / 2;
  const std::size_t count = static_cast<std::size_t>(out_n[0]) * out_n[1] * out_n[2];
  reserve_bounds(out_lo, count);
  reserve_bounds(out_hi, count);
  out_lo->assign(count, kInfF);
  out_hi->assign(count, -kInfF);
  // Row by row, each fine node folded into its parent in ascending order
  // (so the same values as any order: min and max ignoring NaN).
  const std::size_t half = static_cast<std::size_t>(n[0]) / 2;
  for (int k = 0; k < n[2]; ++k)
    for (int j = 0; j < n[1]; ++j) {
      const std::size_t src = static_cast<std::size_t>(n[0]) * (j + static_cast<std::size_t>(n[1]) * k);
      const std::size_t dst = static_cast<std::size_t>(out_n[0]) * (j / 2 + static_cast<std::size_t>(out_n[1]) * (k / 2));
      const float* sl = lo.data() + src;
      const float* sh = hi.data() + src;
      float* dl = out_lo->data() + dst;
      float* dh = out_hi->data() + dst;
      for (std::size_t i = 0; i < half; ++i) {
        dl[i] = fmin_nan(fmin_nan(dl[i], sl[2 * i]), sl[2 * i + 1]);
        dh[i] = fmax_nan(fmax_nan(dh[i], sh[2 * i]), sh[2 * i + 1]);
      }
      if (n[0] % 2) {
        dl[half] = fmin_nan(dl[half], sl[2 * half]);
        dh[half] = fmax_nan(dh[half], sh[2 * half]);
      }
    }
}

bool RangeTree::fits(const Filter& filter) const {
  return filter.taps() == taps_ && filter.lebesgue_constant() == lebesgue_ &&
         filter.conditions().reproduces_constants == unity_;
}

bool RangeTree::fits(const Grid& grid) const {
  return grid.nx == n_[0] && grid.ny == n_[1] && grid.nz == n_[2];
}

RangeTree RangeTree::build(const Grid& grid, const Filter& filter) {
  if (grid.size() != static_cast<std::int64_t>(std::max(grid.nx, 0)) * std::max(grid.ny, 0) * std::max(grid.nz, 0))
    throw std::invalid_argument("range tree: grid sample count does not match its dimensions");
  const auto start = std::chrono::steady_clock::now();
  RangeTree t;
  t.taps_ = filter.taps();
  t.lebesgue_ = filter.lebesgue_constant();
  t.unity_ = filter.conditions().reproduces_constants;
  t.n_[0] = grid.nx;
  t.n_[1] = grid.ny;
  t.n_[2] = grid.nz;
  t.stats_.sample_bytes = static_cast<std::int64_t>(grid.sample_bytes());
  if (grid.nx < 2 || grid.ny < 2 || grid.nz < 2) return t;
  const int n[3] = {grid.nx, grid.ny, grid.nz};
  int b[3];
  for (int ax = 0; ax < 3; ++ax) {
    t.cells_[ax] = n[ax] - 1;
    b[ax] = (t.cells_[ax] + kBrick - 1) / kBrick;
  }
  const int taps = t.taps_;
  // Windows per brick and axis.
  std::vector<int> wf[3], wl[3];
  for (int ax = 0; ax < 3; ++ax) {
    wf[ax].resize(b[ax]);
    wl[ax].resize(b[ax]);
    for (int i = 0; i < b[ax]; ++i) brick_window(i, n[ax], t.cells_[ax], taps, &wf[ax][i], &wl[ax][i]);
  }
  // Per brick slab (bk): each sample slab of its k-window streamed in
  // memory order, every sample row folded element by element into the row
  // accumulators of the (one or two) brick rows whose j-window holds it
  // (min and max ignoring NaN, in the samples' type: vectorised, and exact,
  // so the same bounds as any order of the same samples), then per brick
  // the i-window of its row's accumulator, then the filter's bound. The
  // accumulators of a brick slab take 4 nx b[1] bytes per sample byte (256
  // kB for 512x512 int16: in the cache); the slabs shared with the next
  // brick slab (1 in 4 trilinear, 3 in 4 with four taps) are read again:
  // each sample is read from memory about 1.25 (trilinear) to 1.75 times
  // (RangeTreeStats::sample_passes).
  Level l0;
  for (int ax = 0; ax < 3; ++ax) l0.n[ax] = b[ax];
  const std::size_t bricks = static_cast<std::size_t>(b[0]) * b[1] * b[2];
  reserve_bounds(&l0.lo, bricks);
  reserve_bounds(&l0.hi, bricks);
  l0.lo.resize(bricks);
  l0.hi.resize(bricks);
  const bool trilinear_bound = taps == 2 && t.lebesgue_ == 1.0 && t.unity_;
  const double L = t.lebesgue_ * t.lebesgue_ * t.lebesgue_;
  // Per sample row y, the brick rows whose j-window holds it.
  std::vector<int> y_first(static_cast<std::size_t>(n[1]), b[1]), y_last(static_cast<std::size_t>(n[1]), -1);
  for (int bj = 0; bj < b[1]; ++bj)
    for (int y = wf[1][bj]; y <= wl[1][bj]; ++y) {
      y_first[y] = std::min(y_first[y], bj);
      y_last[y] = std::max(y_last[y], bj);
    }
  grid.visit([&](const auto* samples) {
    using T = std::remove_cv_t<std::remove_pointer_t<decltype(samples)>>;
    // The fold's start: nothing seen (NaN never replaces it).
    constexpr T none_lo = std::numeric_limits<T>::has_infinity ? std::numeric_limits<T>::infinity()
                                                               : std::numeric_limits<T>::max();
    constexpr T none_hi = std::numeric_limits<T>::has_infinity ? -std::numeric_limits<T>::infinity()
                                                               : std::numeric_limits<T>::lowest();
    const std::size_t nx = static_cast<std::size_t>(n[0]);
    // The accumulators, one pair per thread (fresh pages per task would
    // cost more than the fold).
    tbb::enumerable_thread_specific<std::pair<std::vector<T>, std::vector<T>>> buffers;
    tbb::parallel_for(tbb::blocked_range<int>(0, b[2], 1), [&](const tbb::blocked_range<int>& r) {
      auto& [alo, ahi] = buffers.local();
      alo.resize(nx * b[1]);
      ahi.resize(alo.size());
      for (int bk = r.begin(); bk != r.end(); ++bk) {
        for (int z = wf[2][bk]; z <= wl[2][bk]; ++z)
          for (int y = 0; y < n[1]; ++y)
            for (int bj = y_first[y]; bj <= y_last[y]; ++bj) {
              const T* __restrict v = samples + grid.index(0, y, z);
              T* __restrict lo = alo.data() + nx * bj;
              T* __restrict hi = ahi.data() + nx * bj;
              if (z == wf[2][bk] && y == wf[1][bj]) {  // the brick row's first sample row
                for (std::size_t x = 0; x < nx; ++x) {
                  lo[x] = v[x] < none_lo ? v[x] : none_lo;
                  hi[x] = v[x] > none_hi ? v[x] : none_hi;
                }
                continue;
              }
              for (std::size_t x = 0; x < nx; ++x) {
                lo[x] = v[x] < lo[x] ? v[x] : lo[x];
                hi[x] = v[x] > hi[x] ? v[x] : hi[x];
              }
            }
        for (int bj = 0; bj < b[1]; ++bj) {
          const std::size_t row =
              static_cast<std::size_t>(bj) + static_cast<std::size_t>(b[1]) * bk;
          const T* lo = alo.data() + nx * bj;
          const T* hi = ahi.data() + nx * bj;
          float* ol = l0.lo.data() + row * b[0];
          float* oh = l0.hi.data() + row * b[0];
          for (int i = 0; i < b[0]; ++i) {
            T l = none_lo, h = none_hi;
            for (int x = wf[0][i]; x <= wl[0][i]; ++x) {
              l = lo[x] < l ? lo[x] : l;
              h = hi[x] > h ? hi[x] : h;
            }
            ol[i] = static_cast<float>(l);
            oh[i] = static_cast<float>(h);
            if (!(l <= h)) {  // no finite sample: empty
              ol[i] = kInfF;
              oh[i] = -kInfF;
              continue;
            }
            if (trilinear_bound) continue;
            const double mn = ol[i], mx = oh[i];
            double blo, bhi;
            if (t.unity_) {
              const double c = 0.5 * (mn + mx), half = 0.5 * (mx - mn);
              blo = c - L * half;
              bhi = c + L * half;
            } else {
              const double m = L * std::max(std::abs(mn), std::abs(mx));
              blo = -m;
              bhi = m;
            }
            // A relative margin for the rounding of the filter's weighted sum
            // (as the projections' MacroRange).
            const double margin = 1e-9 * L * std::max(std::abs(mn), std::abs(mx)) + 1e-30;
            ol[i] = down(blo - margin);
            oh[i] = up(bhi + margin);
          }
        }
      }
    });
  });
  t.levels_.push_back(std::move(l0));
  // The pyramid: each node the union of its (up to) eight children.
  while (t.levels_.back().n[0] > 1 || t.levels_.back().n[1] > 1 || t.levels_.back().n[2] > 1) {
    const Level& c = t.levels_.back();
    Level p;
    coarser_bounds(c.n, c.lo, c.hi, p.n, &p.lo, &p.hi);
    t.levels_.push_back(std::move(p));
  }
  t.stats_.levels = t.levels();
  double slabs = 0;
  for (int bk = 0; bk < b[2]; ++bk) slabs += wl[2][bk] - wf[2][bk] + 1;
  t.stats_.sample_passes = slabs / n[2];
  for (const Level& l : t.levels_) t.stats_.bytes += static_cast<std::int64_t>((l.lo.size() + l.hi.size()) * sizeof(float));
  t.stats_.build_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  return t;
}

}  // namespace isocast
