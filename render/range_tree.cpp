// The min/max pyramid of range_tree.h: the brick bounds in about one pass
// over the samples (separable: per sample row along i, then the rows along
// j, then the slabs along k, one brick slab at a time), then each level
// from the one below.
#include "render/range_tree.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>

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

}  // namespace

void coarser_bounds(const int n[3], const std::vector<float>& lo, const std::vector<float>& hi, int out_n[3],
                    std::vector<float>* out_lo, std::vector<float>* out_hi) {
  for (int ax = 0; ax < 3; ++ax) out_n[ax] = (n[ax] + 1) / 2;
  const std::size_t count = static_cast<std::size_t>(out_n[0]) * out_n[1] * out_n[2];
  out_lo->assign(count, kInfF);
  out_hi->assign(count, -kInfF);
  for (int k = 0; k < n[2]; ++k)
    for (int j = 0; j < n[1]; ++j)
      for (int i = 0; i < n[0]; ++i) {
        const std::size_t src = i + static_cast<std::size_t>(n[0]) * (j + static_cast<std::size_t>(n[1]) * k);
        const std::size_t dst =
            i / 2 + static_cast<std::size_t>(out_n[0]) * (j / 2 + static_cast<std::size_t>(out_n[1]) * (k / 2));
        (*out_lo)[dst] = fmin_nan((*out_lo)[dst], lo[src]);
        (*out_hi)[dst] = fmax_nan((*out_hi)[dst], hi[src]);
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
  // Per brick slab (bk), for the sample slabs of its k-window: step 1, per
  // sample row the range of each brick's i-window; step 2, per sample slab
  // and brick row the rows of its j-window; step 3, per brick the slabs of
  // its k-window, then the filter's bound. Each task keeps its buffers for
  // its slabs (a few hundred kB: no fresh pages per slab); windows overlap
  // by taps - 1 samples, so the samples are read about 1.1 (trilinear) to
  // 1.4 times.
  Level l0;
  for (int ax = 0; ax < 3; ++ax) l0.n[ax] = b[ax];
  const std::size_t bricks = static_cast<std::size_t>(b[0]) * b[1] * b[2];
  l0.lo.assign(bricks, kInfF);
  l0.hi.assign(bricks, -kInfF);
  const bool trilinear_bound = taps == 2 && t.lebesgue_ == 1.0 && t.unity_;
  const double L = t.lebesgue_ * t.lebesgue_ * t.lebesgue_;
  const int chunks = std::max(1, std::min(b[2], 8));
  tbb::parallel_for(tbb::blocked_range<int>(0, b[2], std::max(1, b[2] / chunks)), [&](const tbb::blocked_range<int>& r) {
    std::vector<float> rlo, rhi, slo, shi;
    for (int bk = r.begin(); bk != r.end(); ++bk) {
      const int z0 = wf[2][bk], nzw = wl[2][bk] - z0 + 1;
      rlo.resize(static_cast<std::size_t>(nzw) * n[1] * b[0]);
      rhi.resize(rlo.size());
      grid.visit([&](const auto* samples) {
        for (int z = 0; z < nzw; ++z)
          for (int y = 0; y < n[1]; ++y) {
            const auto* v = samples + grid.index(0, y, z0 + z);
            float* ol = rlo.data() + (static_cast<std::size_t>(z) * n[1] + y) * b[0];
            float* oh = rhi.data() + (static_cast<std::size_t>(z) * n[1] + y) * b[0];
            for (int i = 0; i < b[0]; ++i) {
              float l = kInfF, h = -kInfF;
              for (int x = wf[0][i]; x <= wl[0][i]; ++x) {
                l = fmin_nan(l, static_cast<float>(v[x]));
                h = fmax_nan(h, static_cast<float>(v[x]));
              }
              ol[i] = l;
              oh[i] = h;
            }
          }
      });
      slo.assign(static_cast<std::size_t>(nzw) * b[1] * b[0], kInfF);
      shi.assign(slo.size(), -kInfF);
      for (int z = 0; z < nzw; ++z)
        for (int bj = 0; bj < b[1]; ++bj) {
          float* ol = slo.data() + (static_cast<std::size_t>(z) * b[1] + bj) * b[0];
          float* oh = shi.data() + (static_cast<std::size_t>(z) * b[1] + bj) * b[0];
          for (int y = wf[1][bj]; y <= wl[1][bj]; ++y) {
            const std::size_t row = (static_cast<std::size_t>(z) * n[1] + y) * b[0];
            for (int i = 0; i < b[0]; ++i) {
              ol[i] = fmin_nan(ol[i], rlo[row + i]);
              oh[i] = fmax_nan(oh[i], rhi[row + i]);
            }
          }
        }
      for (int bj = 0; bj < b[1]; ++bj) {
        float* ol = l0.lo.data() + (static_cast<std::size_t>(bk) * b[1] + bj) * b[0];
        float* oh = l0.hi.data() + (static_cast<std::size_t>(bk) * b[1] + bj) * b[0];
        for (int z = 0; z < nzw; ++z) {
          const std::size_t row = (static_cast<std::size_t>(z) * b[1] + bj) * b[0];
          for (int i = 0; i < b[0]; ++i) {
            ol[i] = fmin_nan(ol[i], slo[row + i]);
            oh[i] = fmax_nan(oh[i], shi[row + i]);
          }
        }
        if (trilinear_bound) continue;
        for (int i = 0; i < b[0]; ++i) {
          if (!(ol[i] <= oh[i])) continue;  // no finite sample: empty
          const double mn = ol[i], mx = oh[i];
          double lo, hi;
          if (t.unity_) {
            const double c = 0.5 * (mn + mx), half = 0.5 * (mx - mn);
            lo = c - L * half;
            hi = c + L * half;
          } else {
            const double m = L * std::max(std::abs(mn), std::abs(mx));
            lo = -m;
            hi = m;
          }
          // A relative margin for the rounding of the filter's weighted sum
          // (as the projections' MacroRange).
          const double margin = 1e-9 * L * std::max(std::abs(mn), std::abs(mx)) + 1e-30;
          ol[i] = down(lo - margin);
          oh[i] = up(hi + margin);
        }
      }
    }
  }, tbb::simple_partitioner());
  t.levels_.push_back(std::move(l0));
  // The pyramid: each node the union of its (up to) eight children.
  while (t.levels_.back().n[0] > 1 || t.levels_.back().n[1] > 1 || t.levels_.back().n[2] > 1) {
    const Level& c = t.levels_.back();
    Level p;
    coarser_bounds(c.n, c.lo, c.hi, p.n, &p.lo, &p.hi);
    t.levels_.push_back(std::move(p));
  }
  t.stats_.levels = t.levels();
  for (const Level& l : t.levels_) t.stats_.bytes += static_cast<std::int64_t>((l.lo.size() + l.hi.size()) * sizeof(float));
  t.stats_.build_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  return t;
}

}  // namespace isocast
