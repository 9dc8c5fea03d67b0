// The binary shell (Bosma 2000, ch. 8.1, 8.3): exact against naive per-cell
// tests, conservative for every filter, macro-cells, degenerate grids.
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>

#include "render/field.h"
#include "render/filter.h"
#include "render/shell.h"
#include "tests/render_filters/filter_list.h"

namespace isocast {
namespace {

using testing::all_filters;

Grid random_grid(int nx, int ny, int nz, unsigned seed, float lo = -1, float hi = 1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(static_cast<std::size_t>(nx) * ny * nz);
  for (auto& x : v) x = u(rng);
  return Grid::make(nx, ny, nz, std::move(v));
}

// Small integers: iso-values land exactly on voxel values.
Grid integer_grid(int nx, int ny, int nz, unsigned seed, int levels) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> u(0, levels - 1);
  std::vector<float> v(static_cast<std::size_t>(nx) * ny * nz);
  for (auto& x : v) x = static_cast<float>(u(rng));
  return Grid::make(nx, ny, nz, std::move(v));
}

// A smooth field (a sphere's distance) plus a little noise: most cells far
// from the surface, so a shell of it is sparse.
Grid smooth_grid(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> noise(-0.05f, 0.05f);
  std::vector<float> v;
  const double c = (n - 1) / 2.0;
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i)
        v.push_back(static_cast<float>(std::sqrt((i - c) * (i - c) + (j - c) * (j - c) + (k - c) * (k - c))) +
                    noise(rng));
  return Grid::make(n, n, n, std::move(v));
}

// ch. 8.1 / 8.3 per cell, the slow way: some corner above AND some corner
// below one of the iso-values.
bool naive_trilinear(const Grid& g, int i, int j, int k, const std::vector<float>& isos) {
  for (float q : isos) {
    bool above = false, below = false;
    for (int c = 0; c < 8; ++c) {
      const float v = g.at(i + (c & 1), j + ((c >> 1) & 1), k + (c >> 2));
      above |= v > q;
      below |= v < q;
    }
    if (above && below) return true;
  }
  return false;
}

// The bound of a wider filter per cell, the slow way: samples i-1..i+2 per
// axis (clamped), F in [c - L r, c + L r].
bool naive_bounded(const Grid& g, const Filter& h, int i, int j, int k, const std::vector<float>& isos) {
  const int a = h.taps() / 2 - 1, b = h.taps() / 2;
  float mn = INFINITY, mx = -INFINITY;
  for (int z = k - a; z <= k + b; ++z)
    for (int y = j - a; y <= j + b; ++y)
      for (int x = i - a; x <= i + b; ++x) {
        mn = std::min(mn, g.at_clamped(x, y, z));
        mx = std::max(mx, g.at_clamped(x, y, z));
      }
  // A separable 3D filter: sum |wx wy wz| = (sum |w|)^3 <= L^3.
  const double L1 = h.lebesgue_constant(), L = L1 * L1 * L1;
  const double c = 0.5 * (double(mn) + mx), r = 0.5 * (double(mx) - mn);
  for (float q : isos)
    if (c - L * r < q && q < c + L * r) return true;
  return false;
}

template <class Pred>
void expect_shell_equals(const Shell& s, Pred&& pred) {
  std::int64_t count = 0;
  for (int k = 0; k < s.cells_z(); ++k)
    for (int j = 0; j < s.cells_y(); ++j)
      for (int i = 0; i < s.cells_x(); ++i) {
        const bool want = pred(i, j, k);
        count += want;
        ASSERT_EQ(s.contains(i, j, k), want) << "cell " << i << " " << j << " " << k;
      }
  EXPECT_EQ(s.stats().cells_in_shell, count);
}

// The worst case of a negative-lobe filter: samples signed like the 3D
// weights at the cell centre, s_i s_j s_k with s = (-1, 1, 1, -1), so F there
// is sum |wx wy wz| = (1/16 + 9/16 + 9/16 + 1/16)^3 = 1.953125, far above
// the bound with the per-axis constant, c + L r = 1.2504. The surface F = 1.5 crosses the centre cell: the
// shell must keep it.
TEST(Shell, NegativeLobesBoundedByTheCubeOfTheLebesgueConstant) {
  const auto h = make_filter("catmull-rom");
  const float s[4] = {-1, 1, 1, -1};
  std::vector<float> v;
  for (int k = 0; k < 4; ++k)
    for (int j = 0; j < 4; ++j)
      for (int i = 0; i < 4; ++i) v.push_back(s[i] * s[j] * s[k]);
  const Grid g = Grid::make(4, 4, 4, std::move(v));
  const Field f(g, *h);
  const double centre = f.value(Vec3{1.5, 1.5, 1.5});
  ASSERT_DOUBLE_EQ(centre, 1.953125);
  ASSERT_GT(1.5, h->lebesgue_constant());  // beyond the per-axis bound
  ASSERT_LT(f.value(Vec3{1, 1, 1}), 1.5);  // a sample of the cell: F = 1 there
  const Shell shell = Shell::build(g, *h, {1.5f});
  EXPECT_TRUE(shell.contains(1, 1, 1));
}

TEST(Shell, TrilinearEqualsNaiveOnRandomVolumes) {
  const auto tri = make_filter("trilinear");
  // Widths around the 64-bit word boundaries.
  for (int nx : {2, 3, 63, 64, 65, 66, 129}) {
    const Grid g = random_grid(nx, 5, 4, 100 + nx);
    for (const std::vector<float>& isos :
         {std::vector<float>{0.f}, std::vector<float>{0.9f}, std::vector<float>{-0.5f, 0.1f, 0.6f}}) {
      SCOPED_TRACE(nx);
      const Shell s = Shell::build(g, *tri, isos);
      ASSERT_EQ(s.cells_x(), nx - 1);
      expect_shell_equals(s, [&](int i, int j, int k) { return naive_trilinear(g, i, j, k, isos); });
      // The padding bits of each row stay zero.
      for (int k = 0; k < s.cells_z(); ++k)
        for (int j = 0; j < s.cells_y(); ++j)
          if (s.cells_x() % 64) {
            EXPECT_EQ(s.row(j, k)[s.words_per_row() - 1] >> (s.cells_x() % 64), 0u);
          }
    }
  }
}

TEST(Shell, TrilinearEqualsNaiveWithIsoOnVoxelValuesAndFlatRegions) {
  const auto tri = make_filter("trilinear");
  const Grid ints = integer_grid(70, 9, 8, 7, 4);
  std::vector<float> v = ints.to_float();
  // A flat block exactly at iso 2: touching without crossing is no hit.
  for (int k = 2; k < 6; ++k)
    for (int j = 2; j < 7; ++j)
      for (int i = 10; i < 50; ++i) v[ints.index(i, j, k)] = 2.f;
  const Grid g = Grid::make(ints.nx, ints.ny, ints.nz, std::move(v));
  for (const std::vector<float>& isos : {std::vector<float>{2.f}, std::vector<float>{0.f}, std::vector<float>{3.f},
                                         std::vector<float>{1.f, 2.f}, std::vector<float>{1.5f, 2.f}}) {
    const Shell s = Shell::build(g, *tri, isos);
    expect_shell_equals(s, [&](int i, int j, int k) { return naive_trilinear(g, i, j, k, isos); });
  }
  const Shell s = Shell::build(g, *tri, {2.f});
  EXPECT_FALSE(s.contains(20, 3, 3));                     // inside the flat block
  EXPECT_TRUE(Shell::build(g, *tri, {0.f}).stats().cells_in_shell == 0);  // nothing below the minimum
}

TEST(Shell, WiderFiltersEqualTheirNaiveBound) {
  const Grid g = random_grid(67, 6, 5, 41);
  const std::vector<float> isos{-0.95f, 0.97f};
  for (const auto& h : all_filters()) {
    if (h->taps() == 2) continue;
    SCOPED_TRACE(h->name());
    const Shell s = Shell::build(g, *h, isos);
    expect_shell_equals(s, [&](int i, int j, int k) { return naive_bounded(g, *h, i, j, k, isos); });
  }
}

// ch. 8.3: one shell for several iso-values is the union of their shells;
// cells entirely below the lowest, above the highest or between two
// consecutive iso-values are left out.
TEST(Shell, MultiIsoSemantics) {
  const Grid g = random_grid(40, 12, 11, 5);
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const std::vector<float> isos{0.5f, -0.6f, 0.0f, 0.5f};  // unsorted, duplicated
    const Shell all = Shell::build(g, *h, isos);
    EXPECT_EQ(all.isos(), (std::vector<float>{-0.6f, 0.0f, 0.5f}));
    std::vector<Shell> single;
    for (float q : {-0.6f, 0.0f, 0.5f}) single.push_back(Shell::build(g, *h, {q}));
    expect_shell_equals(all, [&](int i, int j, int k) {
      return single[0].contains(i, j, k) || single[1].contains(i, j, k) || single[2].contains(i, j, k);
    });
  }
  // One cell, corners in (0, 0.5): between two consecutive iso-values.
  const auto tri = make_filter("trilinear");
  const Grid cell = Grid::make(2, 2, 2, {0.1f, 0.2f, 0.3f, 0.4f, 0.45f, 0.15f, 0.25f, 0.35f});
  EXPECT_FALSE(Shell::build(cell, *tri, {-1.f, 0.f, 0.5f, 2.f}).contains(0, 0, 0));
  EXPECT_FALSE(Shell::build(cell, *tri, {0.5f, 0.6f}).contains(0, 0, 0));   // below the lowest
  EXPECT_FALSE(Shell::build(cell, *tri, {-1.f, 0.05f}).contains(0, 0, 0));  // above the highest
  EXPECT_TRUE(Shell::build(cell, *tri, {-1.f, 0.3f, 2.f}).contains(0, 0, 0));
}

// Components of {F < iso} (below) or {F > iso} on an n^3 sampling of one cell.
int components(const Field& f, double iso, bool below, int n) {
  std::vector<int> label(static_cast<std::size_t>(n) * n * n, 0);
  auto in = [&](int i, int j, int k) {
    const double v = f.value({i / (n - 1.0), j / (n - 1.0), k / (n - 1.0)});
    return below ? v < iso : v > iso;
  };
  int count = 0;
  for (int s = 0; s < n * n * n; ++s) {
    if (label[s] || !in(s % n, (s / n) % n, s / (n * n))) continue;
    ++count;
    std::vector<int> stack{s};
    label[s] = count;
    while (!stack.empty()) {
      const int t = stack.back();
      stack.pop_back();
      const int i = t % n, j = (t / n) % n, k = t / (n * n);
      const int nb[6][3] = {{i - 1, j, k}, {i + 1, j, k}, {i, j - 1, k}, {i, j + 1, k}, {i, j, k - 1}, {i, j, k + 1}};
      for (const auto& p : nb) {
        if (std::min({p[0], p[1], p[2]}) < 0 || std::max({p[0], p[1], p[2]}) >= n) continue;
        const int u = p[0] + n * (p[1] + n * p[2]);
        if (!label[u] && in(p[0], p[1], p[2])) {
          label[u] = count;
          stack.push_back(u);
        }
      }
    }
  }
  return count;
}

// Fig. 8.5: one cell whose trilinear iso-surface changes topology with iso.
TEST(Shell, Fig85Cube) {
  std::vector<float> v(8);
  auto set = [&](int i, int j, int k, float x) { v[i + 2 * (j + 2 * k)] = x; };
  set(0, 0, 0, 3), set(0, 0, 1, 6), set(0, 1, 0, 4), set(0, 1, 1, 10);
  set(1, 0, 0, 5), set(1, 0, 1, 7), set(1, 1, 0, 7), set(1, 1, 1, 2);
  const Grid g = Grid::make(2, 2, 2, v);
  const auto tri = make_filter("trilinear");
  for (float q : {2.5f, 4.5f, 5.45f, 5.8f, 9.5f}) EXPECT_TRUE(Shell::build(g, *tri, {q}).contains(0, 0, 0)) << q;
  for (float q : {1.f, 2.f, 10.f, 11.f}) EXPECT_FALSE(Shell::build(g, *tri, {q}).contains(0, 0, 0)) << q;
  EXPECT_FALSE(Shell::build(g, *tri, {2.f, 10.f}).contains(0, 0, 0));
  EXPECT_TRUE(Shell::build(g, *tri, {2.f, 5.f, 10.f}).contains(0, 0, 0));
  // The topology of the thesis: two surfaces (2 regions below, 1 above) at
  // 4.5, one connected double surface at 5.45, two again (1 below, 2 above) at 5.8.
  const Field f(g, *tri);
  EXPECT_EQ(components(f, 4.5, true, 40), 2);
  EXPECT_EQ(components(f, 4.5, false, 40), 1);
  EXPECT_EQ(components(f, 5.45, true, 40), 1);
  EXPECT_EQ(components(f, 5.45, false, 40), 1);
  EXPECT_EQ(components(f, 5.8, true, 40), 1);
  EXPECT_EQ(components(f, 5.8, false, 40), 2);
}

// Dense sampling of F inside every cell NOT in the shell: F - iso never
// changes sign (beyond rounding) for any iso. Returns the cells skipped.
std::int64_t check_conservative(const Grid& g, const Filter& h, const std::vector<float>& isos) {
  constexpr int m = 5;  // samples per cell edge: faces and mid-points included
  const Shell s = Shell::build(g, h, isos);
  const Field f(g, h);
  std::int64_t skipped = 0;
  for (int k = 0; k < s.cells_z(); ++k)
    for (int j = 0; j < s.cells_y(); ++j)
      for (int i = 0; i < s.cells_x(); ++i) {
        if (s.contains(i, j, k)) continue;
        ++skipped;
        double value[m * m * m];
        for (int c = 0; c < m * m * m; ++c)
          value[c] = f.value({i + (c % m) / (m - 1.0), j + ((c / m) % m) / (m - 1.0), k + (c / (m * m)) / (m - 1.0)});
        for (float q : isos) {
          bool above = false, below = false;
          for (double v : value) {
            above |= v - q > 1e-9;
            below |= v - q < -1e-9;
          }
          EXPECT_FALSE(above && below) << "cell " << i << " " << j << " " << k << " iso " << q;
          if (above && below) return skipped;
        }
      }
  return skipped;
}

TEST(Shell, ConservativeForEveryFilter) {
  const Grid g = smooth_grid(19, 3);
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const std::int64_t skipped = check_conservative(g, *h, {2.3f, 3.9f});
    EXPECT_GT(skipped, 18 * 18 * 18 / 8);  // the test is not vacuous
  }
}

// Random 0/1 samples and iso-values just outside [0, 1]: only the ringing
// of negative lobes reaches them, and every such cell must be kept.
TEST(Shell, ConservativeForRinging) {
  const Grid g = integer_grid(9, 9, 9, 77, 2);
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const std::int64_t skipped = check_conservative(g, *h, {-0.02f, 1.02f});
    if (h->lebesgue_constant() == 1.0) {
      EXPECT_EQ(skipped, 8 * 8 * 8);  // F stays in [0, 1]
    }
  }
}

// Catmull-Rom overshoots (negative lobe): a step 1 1 1 0 0 0 along i gives
// F = 1 + 1/16 at i = 1.5, where both corners along i are 1. With iso 1.03
// every corner of cell (1, j, k) is below iso, yet F crosses it: kept.
TEST(Shell, CatmullRomOvershootIsKept) {
  std::vector<float> v;
  for (int k = 0; k < 4; ++k)
    for (int j = 0; j < 4; ++j)
      for (int i = 0; i < 6; ++i) v.push_back(i < 3 ? 1.f : 0.f);
  const Grid g = Grid::make(6, 4, 4, v);
  const auto cr = make_filter("catmull-rom");
  const float iso = 1.03f;
  const Field f(g, *cr);
  EXPECT_NEAR(f.value({1.5, 1.5, 1.5}), 1.0625, 1e-12);
  EXPECT_LT(f.value({1.0, 1.5, 1.5}), iso);
  EXPECT_FALSE(naive_trilinear(g, 1, 1, 1, {iso}));  // all corners below iso
  EXPECT_TRUE(Shell::build(g, *cr, {iso}).contains(1, 1, 1));
  EXPECT_FALSE(Shell::build(g, *make_filter("trilinear"), {iso}).contains(1, 1, 1));
}

TEST(Shell, MacroCellIsTheOrOfItsCells) {
  const Grid g = smooth_grid(37, 9);
  for (const char* name : {"trilinear", "catmull-rom"}) {
    const Shell s = Shell::build(g, *make_filter(name), {5.0f});
    const int M = Shell::kMacro;
    ASSERT_EQ(s.macro_x(), (s.cells_x() + M - 1) / M);
    int occupied = 0, empty = 0;
    for (int mk = 0; mk < s.macro_z(); ++mk)
      for (int mj = 0; mj < s.macro_y(); ++mj)
        for (int mi = 0; mi < s.macro_x(); ++mi) {
          bool any = false;
          for (int k = mk * M; k < std::min((mk + 1) * M, s.cells_z()); ++k)
            for (int j = mj * M; j < std::min((mj + 1) * M, s.cells_y()); ++j)
              for (int i = mi * M; i < std::min((mi + 1) * M, s.cells_x()); ++i) any |= s.contains(i, j, k);
          EXPECT_EQ(s.macro_occupied(mi, mj, mk), any) << name << " macro " << mi << " " << mj << " " << mk;
          (any ? occupied : empty)++;
        }
    EXPECT_GT(occupied, 0);
    EXPECT_GT(empty, 0);
  }
}

TEST(Shell, DegenerateGrids) {
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    // An axis of one sample: no cells on it.
    for (auto [nx, ny, nz] : {std::array<int, 3>{1, 5, 6}, {5, 1, 6}, {5, 6, 1}, {1, 1, 1}}) {
      const Grid g = random_grid(nx, ny, nz, 1);
      const Shell s = Shell::build(g, *h, {0.f});
      EXPECT_EQ(s.cells_x(), nx - 1);
      EXPECT_EQ(s.cells_y(), ny - 1);
      EXPECT_EQ(s.cells_z(), nz - 1);
      EXPECT_EQ(s.stats().cells, 0);
      EXPECT_EQ(s.stats().cells_in_shell, 0);
      EXPECT_EQ(s.macro_x() * s.macro_y() * s.macro_z(), 0);
    }
    // 2x2x2: one cell, one macro-cell.
    const Grid g = Grid::make(2, 2, 2, {0, 1, 2, 3, 4, 5, 6, 7});
    const Shell s = Shell::build(g, *h, {3.5f});
    EXPECT_EQ(s.stats().cells, 1);
    EXPECT_TRUE(s.contains(0, 0, 0));
    EXPECT_TRUE(s.macro_occupied(0, 0, 0));
    EXPECT_FALSE(Shell::build(g, *h, {-50.f}).contains(0, 0, 0));
  }
}

TEST(Shell, StatsAndErrors) {
  const Grid g = random_grid(100, 7, 9, 2);
  const Shell s = Shell::build(g, *make_filter("trilinear"), {0.f});
  EXPECT_EQ(s.stats().cells, 99 * 6 * 8);
  EXPECT_EQ(s.stats().bytes, 2 * 8 * 6 * 8 + 13 * 1 * 1);  // two words per row + macro-cells
  EXPECT_GE(s.stats().build_ms, 0.0);
  EXPECT_THROW(Shell::build(g, *make_filter("trilinear"), {NAN}), std::invalid_argument);
  EXPECT_THROW(Shell::build(g, *make_filter("catmull-rom"), {0.f, INFINITY}), std::invalid_argument);
  EXPECT_EQ(Shell::build(g, *make_filter("trilinear"), {}).stats().cells_in_shell, 0);
}

TEST(Shell, SameResultForAnyThreadCount) {
  const Grid g = random_grid(150, 40, 33, 8);
  for (const char* name : {"trilinear", "mitchell"}) {
    const auto h = make_filter(name);
    const Shell many = Shell::build(g, *h, {0.2f, 0.7f});
    tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
    const Shell single = Shell::build(g, *h, {0.2f, 0.7f});
    for (int k = 0; k < many.cells_z(); ++k)
      for (int j = 0; j < many.cells_y(); ++j)
        for (int w = 0; w < many.words_per_row(); ++w) ASSERT_EQ(many.row(j, k)[w], single.row(j, k)[w]);
    EXPECT_EQ(many.stats().cells_in_shell, single.stats().cells_in_shell);
  }
}

}  // namespace
}  // namespace isocast
