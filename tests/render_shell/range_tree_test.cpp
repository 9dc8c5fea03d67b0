// The range tree (range_tree.h) and the hierarchical traversal over it:
// bounds conservative for every filter, the brute-force and shell
// traversals give the same hits, iso sweeps reuse one tree, and frames do
// not depend on the thread count.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <stdexcept>

#include "core/simd.h"
#include "render/coverage_raster.h"
#include "render/field.h"
#include "render/filter.h"
#include "render/layers.h"
#include "render/range_tree.h"
#include "render/shell.h"
#include "render/traverse.h"
#include "tests/render_filters/filter_list.h"

namespace isocast {
namespace {

using testing::all_filter_specs;

Grid make_grid(int nx, int ny, int nz, const std::function<float(int, int, int)>& f) {
  std::vector<float> v;
  v.reserve(static_cast<std::size_t>(nx) * ny * nz);
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) v.push_back(f(i, j, k));
  return Grid::make(nx, ny, nz, std::move(v));
}

Grid noise(int nx, int ny, int nz, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  return make_grid(nx, ny, nz, [&](int, int, int) { return u(rng); });
}

// A blob of noise in a constant background: most bricks empty.
Grid sparse_noise(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  return make_grid(n, n + 3, n - 5, [&](int i, int j, int k) {
    const float r = u(rng);
    const bool inside = std::abs(i - 0.6 * n) < 4 && std::abs(j - 0.4 * n) < 5 && std::abs(k - 0.5 * n) < 3;
    return inside ? r : -3.f;
  });
}

// A step along an oblique plane (values 0 and 100).
Grid step(int n) {
  return make_grid(n, n, n, [&](int i, int j, int k) { return (i + 2 * j - k) > n * 0.7 ? 100.f : 0.f; });
}

// One sample thick: a sheet and a one-voxel rod of 100 in 0, so every
// crossing is inside a few cells and a missed brick loses it.
Grid thin(int n) {
  return make_grid(n, n, n, [&](int i, int j, int k) {
    if (k == n / 2 + 1 && i > 3 && j > 2) return 100.f;
    if (i == n / 3 && j == 2 * n / 3) return 100.f;
    return 0.f;
  });
}

// Rays through the grid box from oblique directions, some axis-aligned.
std::vector<Ray> rays_through(const Grid& g, int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Ray> out;
  const Vec3 c{0.5 * (g.nx - 1), 0.5 * (g.ny - 1), 0.5 * (g.nz - 1)};
  for (int r = 0; r < count; ++r) {
    Vec3 d{u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5};
    if (r % 7 == 0) d = Vec3{0, 0, 0}, d[r % 3] = 1;  // along a grid axis
    d = d / length(d);
    const Vec3 target{u(rng) * (g.nx - 1), u(rng) * (g.ny - 1), u(rng) * (g.nz - 1)};
    const Vec3 jitter = r % 7 == 0 ? target - c : Vec3{0, 0, 0};
    out.push_back({c + jitter - d * (2.0 * (g.nx + g.ny + g.nz)), d});
  }
  return out;
}

// Rays from integer points along directions whose nonzero components are
// all +-1 (face and space diagonals), on a grid with the identity affine:
// the DDA's next faces come at exactly the same t on two or three axes
// (ties at cell edges and corners), and its skips end on node edges.
std::vector<Ray> lattice_rays(const Grid& g, int count, unsigned seed) {
  std::mt19937 rng(seed);
  const int dirs[][3] = {{1, 1, 0}, {1, 0, -1}, {0, -1, 1}, {1, 1, 1}, {-1, 1, 1}, {1, -1, -1}, {-1, -1, 1}};
  std::uniform_int_distribution<int> pick(0, 6), x(0, g.nx - 1), y(0, g.ny - 1), z(0, g.nz - 1);
  std::vector<Ray> out;
  for (int r = 0; r < count; ++r) {
    const int* d = dirs[pick(rng)];
    const int back = g.nx + g.ny + g.nz;
    const Vec3 o{static_cast<double>(x(rng) - back * d[0]), static_cast<double>(y(rng) - back * d[1]),
                 static_cast<double>(z(rng) - back * d[2])};
    const Vec3 dir{static_cast<double>(d[0]), static_cast<double>(d[1]), static_cast<double>(d[2])};
    out.push_back({o, dir / length(dir)});
  }
  return out;
}

// Every brick's and node's bound holds F at points of its cells, for every
// filter (F sampled at random points and at the cells' corners).
TEST(RangeTree, BoundsHoldTheFieldForEveryFilter) {
  const Grid g = noise(21, 18, 11, 7);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  for (const FilterSpec& spec : all_filter_specs()) {
    const auto filter = make_filter(spec);
    const Field field(g, *filter);
    const RangeTree tree = RangeTree::build(g, *filter);
    ASSERT_TRUE(tree.usable());
    constexpr int B = RangeTree::kBrick;
    ASSERT_EQ(tree.nodes(0, 0), (20 + B - 1) / B);  // 20 cells
    ASSERT_EQ(tree.nodes(0, 2), (10 + B - 1) / B);
    for (int p = 0; p < 4000; ++p) {
      const Vec3 x{u(rng) * 20, u(rng) * 17, u(rng) * 10};
      const double f = field.value(x);
      for (int l = 0; l < tree.levels(); ++l) {
        const int K = RangeTree::kBrick << l;
        const int i = static_cast<int>(x.x) / K, j = static_cast<int>(x.y) / K, k = static_cast<int>(x.z) / K;
        ASSERT_LE(tree.lo(l, i, j, k), f) << spec.name << " level " << l;
        ASSERT_GE(tree.hi(l, i, j, k), f) << spec.name << " level " << l;
      }
    }
    // The top level is one node holding the whole range.
    EXPECT_EQ(tree.nodes(tree.levels() - 1, 0) * tree.nodes(tree.levels() - 1, 1) * tree.nodes(tree.levels() - 1, 2), 1);
  }
}

// Trilinear: the brick bound is exactly the range of its corner samples.
TEST(RangeTree, TrilinearBrickBoundIsTheSampleRange) {
  const Grid g = noise(19, 10, 17, 11);
  const RangeTree tree = RangeTree::build(g, *make_filter("trilinear"));
  for (int k = 0; k < tree.nodes(0, 2); ++k)
    for (int j = 0; j < tree.nodes(0, 1); ++j)
      for (int i = 0; i < tree.nodes(0, 0); ++i) {
        float lo = 1e30f, hi = -1e30f;
        constexpr int B = RangeTree::kBrick;
        for (int z = B * k; z <= std::min(B * k + B, g.nz - 1); ++z)
          for (int y = B * j; y <= std::min(B * j + B, g.ny - 1); ++y)
            for (int x = B * i; x <= std::min(B * i + B, g.nx - 1); ++x) {
              lo = std::min(lo, g.at(x, y, z));
              hi = std::max(hi, g.at(x, y, z));
            }
        EXPECT_EQ(tree.lo(0, i, j, k), lo);
        EXPECT_EQ(tree.hi(0, i, j, k), hi);
      }
}

// The build (rows folded in the samples' type, then each brick's i-window)
// gives each brick the bound of every sample of its support window taken
// one by one, NaN ignored (trilinear: that range; other filters: c +- L^3
// r, or +- L^3 max|D|, with the margin, rounded outward), and each node
// above the union of its children, bit for bit: int16 and float samples
// (NaN, an all-NaN brick), a size that leaves partial bricks and nodes,
// every filter; and the passes it counts over the samples.
TEST(RangeTree, BuildEqualsEverySampleOfEachWindow) {
  std::mt19937 rng(12);
  std::uniform_int_distribution<int> ui(-2000, 3000);
  std::uniform_real_distribution<float> uf(-1, 1);
  const int nx = 22, ny = 15, nz = 19;
  std::vector<std::int16_t> vi(static_cast<std::size_t>(nx) * ny * nz);
  for (auto& x : vi) x = static_cast<std::int16_t>(ui(rng));
  std::vector<float> vf(vi.size());
  for (std::size_t i = 0; i < vf.size(); ++i) {
    vf[i] = i % 37 == 3 ? std::nanf("") : uf(rng);
    const int x = static_cast<int>(i % nx), y = static_cast<int>(i / nx % ny), z = static_cast<int>(i / nx / ny);
    if (x >= 7 && x <= 13 && y >= 3 && y <= 9 && z >= 11) vf[i] = std::nanf("");  // a brick with no finite sample
  }
  const Grid grids[] = {Grid::make_int16(nx, ny, nz, vi), Grid::make(nx, ny, nz, vf)};
  int empty_bricks = 0;
  for (const Grid& g : grids)
    for (const FilterSpec& spec : all_filter_specs()) {
      const auto filter = make_filter(spec);
      const RangeTree tree = RangeTree::build(g, *filter);
      const int taps = filter->taps(), a = taps / 2 - 1, n[3] = {g.nx, g.ny, g.nz};
      const double L = std::pow(filter->lebesgue_constant(), 3);
      const bool unity = filter->conditions().reproduces_constants;
      auto down = [](double x) {
        float f = static_cast<float>(x);
        return static_cast<double>(f) > x ? std::nextafter(f, -INFINITY) : f;
      };
      auto up = [](double x) {
        float f = static_cast<float>(x);
        return static_cast<double>(f) < x ? std::nextafter(f, INFINITY) : f;
      };
      for (int k = 0; k < tree.nodes(0, 2); ++k)
        for (int j = 0; j < tree.nodes(0, 1); ++j)
          for (int i = 0; i < tree.nodes(0, 0); ++i) {
            int first[3], last[3];
            const int m[3] = {i, j, k};
            for (int ax = 0; ax < 3; ++ax) {
              const int c0 = m[ax] * RangeTree::kBrick, c1 = std::min((m[ax] + 1) * RangeTree::kBrick, n[ax] - 1) - 1;
              first[ax] = std::clamp(c0 - a, 0, n[ax] - 1);
              last[ax] = std::clamp(c1 - a + taps - 1, 0, n[ax] - 1);
            }
            float mn = INFINITY, mx = -INFINITY;
            for (int z = first[2]; z <= last[2]; ++z)
              for (int y = first[1]; y <= last[1]; ++y)
                for (int x = first[0]; x <= last[0]; ++x) {
                  const float v = g.at(x, y, z);
                  if (v < mn) mn = v;
                  if (v > mx) mx = v;
                }
            float want_lo = mn, want_hi = mx;
            if (!(mn <= mx)) {
              ++empty_bricks;
            } else if (taps != 2 || !unity || filter->lebesgue_constant() != 1.0) {
              double lo, hi;
              if (unity) {
                const double c = 0.5 * (double{mn} + mx), half = 0.5 * (double{mx} - mn);
                lo = c - L * half;
                hi = c + L * half;
              } else {
                lo = -L * std::max(std::abs(double{mn}), std::abs(double{mx}));
                hi = -lo;
              }
              const double margin = 1e-9 * L * std::max(std::abs(double{mn}), std::abs(double{mx})) + 1e-30;
              want_lo = down(lo - margin);
              want_hi = up(hi + margin);
            }
            ASSERT_EQ(std::memcmp(&want_lo, &tree.lo_level(0)[tree.at(0, i, j, k)], sizeof(float)), 0)
                << spec.name << " brick " << i << " " << j << " " << k << ": " << want_lo << " vs " << tree.lo(0, i, j, k);
            ASSERT_EQ(std::memcmp(&want_hi, &tree.hi_level(0)[tree.at(0, i, j, k)], sizeof(float)), 0)
                << spec.name << " brick " << i << " " << j << " " << k << ": " << want_hi << " vs " << tree.hi(0, i, j, k);
          }
      for (int l = 1; l < tree.levels(); ++l)
        for (int k = 0; k < tree.nodes(l, 2); ++k)
          for (int j = 0; j < tree.nodes(l, 1); ++j)
            for (int i = 0; i < tree.nodes(l, 0); ++i) {
              float lo = INFINITY, hi = -INFINITY;
              for (int c = 0; c < 8; ++c) {
                const int ci = 2 * i + (c & 1), cj = 2 * j + (c >> 1 & 1), ck = 2 * k + (c >> 2);
                if (ci >= tree.nodes(l - 1, 0) || cj >= tree.nodes(l - 1, 1) || ck >= tree.nodes(l - 1, 2)) continue;
                lo = std::min(lo, tree.lo(l - 1, ci, cj, ck));
                hi = std::max(hi, tree.hi(l - 1, ci, cj, ck));
              }
              ASSERT_EQ(tree.lo(l, i, j, k), lo) << spec.name << " level " << l;
              ASSERT_EQ(tree.hi(l, i, j, k), hi) << spec.name << " level " << l;
            }
      // Slabs read per brick slab: 5 of 4 (trilinear) or 7 of 4 (four taps), clamped at the ends.
      double slabs = 0;
      for (int bk = 0; bk < tree.nodes(0, 2); ++bk) {
        const int c0 = bk * RangeTree::kBrick, c1 = std::min(c0 + RangeTree::kBrick, nz - 1) - 1;
        slabs += std::clamp(c1 - a + taps - 1, 0, nz - 1) - std::clamp(c0 - a, 0, nz - 1) + 1;
      }
      EXPECT_DOUBLE_EQ(tree.stats().sample_passes, slabs / nz) << spec.name;
      EXPECT_LE(tree.stats().sample_passes, taps == 2 ? 1.25 : 1.75) << spec.name;
    }
  EXPECT_GT(empty_bricks, 0);
}

// Every cell of the inclusive shell lies in a kept brick and kept nodes up
// the pyramid, for every filter and several iso-values, including ones equal
// to samples; the tree stays under 10 % of the samples.
TEST(RangeTree, KeepsEveryShellCell) {
  const Grid grids[] = {sparse_noise(30, 5), step(26), thin(27)};
  for (const Grid& g : grids)
    for (const FilterSpec& spec : all_filter_specs()) {
      const auto filter = make_filter(spec);
      const RangeTree tree = RangeTree::build(g, *filter);
      EXPECT_LT(tree.stats().bytes, tree.stats().sample_bytes / 10);
      for (float iso : {-0.25f, 0.f, 50.f, 100.f, -3.f}) {
        const Shell shell = Shell::build_inclusive(g, *filter, {iso});
        const RangeSkip skip(tree, {iso});
        for (int k = 0; k < shell.cells_z(); ++k)
          for (int j = 0; j < shell.cells_y(); ++j)
            for (int i = 0; i < shell.cells_x(); ++i) {
              if (!shell.contains(i, j, k)) continue;
              for (int l = 0; l < tree.levels(); ++l)
                ASSERT_TRUE(skip.occupied(l, (i / RangeTree::kBrick) >> l, (j / RangeTree::kBrick) >> l,
                                          (k / RangeTree::kBrick) >> l)) << spec.name << " " << iso;
            }
      }
    }
}

// Every brick is empty for an iso-value outside the data; the pyramid
// skips them all.
TEST(RangeTree, EmptyForIsoOutsideTheData) {
  const Grid g = noise(17, 17, 17, 2);
  const RangeTree tree = RangeTree::build(g, *make_filter("trilinear"));
  const RangeSkip skip(tree, {2.f});
  EXPECT_TRUE(skip.empty());
  const Traverser tr(g, TraversalOptions{});
  RayCounters c;
  Hit h;
  for (const Ray& ray : rays_through(g, 50, 1)) EXPECT_FALSE(tr.first_hit(ray, 2.f, skip, nullptr, &h, &c));
  EXPECT_EQ(c.samples, 0);
  EXPECT_THROW(RangeSkip(tree, {std::nanf("")}), std::invalid_argument);
}

TEST(RangeTree, DegenerateGrids) {
  const auto filter = make_filter("trilinear");
  EXPECT_FALSE(RangeTree::build(Grid::make(1, 5, 5, std::vector<float>(25, 1.f)), *filter).usable());
  // A sample count that does not match the dimensions never makes a grid.
  EXPECT_THROW(Grid::make(2, 2, 2, std::vector<float>(7, 1.f)), std::invalid_argument);
  // A grid of one brick and one cell.
  const Grid two = Grid::make(2, 2, 2, {0, 1, 0, 1, 0, 1, 0, 1});
  const RangeTree t = RangeTree::build(two, *filter);
  ASSERT_TRUE(t.usable());
  EXPECT_EQ(t.levels(), 1);
  EXPECT_EQ(t.lo(0, 0, 0, 0), 0.f);
  EXPECT_EQ(t.hi(0, 0, 0, 0), 1.f);
}

// Hierarchical (range tree) against brute force (every cell sampled) and
// the shell traversal, on noise, step and thin-feature volumes, for every
// filter: the same rays hit, at the same depth (the skips only change where
// an unsampled run of cells ends, so depths agree within the refinement's
// epsilon; trilinear cells are the shell's own, so those agree to rounding).
TEST(RangeTree, HierarchicalTraversalFindsEveryHit) {
  struct Case {
    Grid grid;
    std::vector<float> isos;
  };
  const Case cases[] = {{sparse_noise(28, 9), {0.1f, -0.5f}}, {step(24), {50.f, 99.f}}, {thin(25), {50.f, 1.f}}};
  for (const Case& cs : cases)
    for (const FilterSpec& spec : all_filter_specs())
      for (bool exact : {false, true}) {
        if (exact && spec.name != "trilinear") continue;
        const Grid& g = cs.grid;
        const auto filter = make_filter(spec);
        const Field field(g, *filter);
        TraversalOptions opt;
        opt.exact = exact;
        opt.accuracy.epsilon_mm = 1e-4;
        const Traverser tr(g, opt, &field);
        const RangeTree tree = RangeTree::build(g, *filter);
        const auto rays = rays_through(g, spec.name == "trilinear" ? 600 : 120, 17);
        for (float iso : cs.isos) {
          const Shell shell = Shell::build_inclusive(g, *filter, {iso});
          const ShellSkip shell_skip(shell);
          const RangeSkip range(tree, {iso});
          const RangeSkip masked(tree, {iso}, &g);  // with the kept bricks' cell masks
          int hits = 0;
          for (const Ray& ray : rays) {
            Hit brute, by_shell, by_tree, by_tree_cells, by_mask;
            RayCounters cb, cs1, ct, cc, cm;
            const bool hb = tr.first_hit(ray, iso, nullptr, &brute, &cb);
            const bool hs = tr.first_hit(ray, iso, &shell_skip, &by_shell, &cs1);
            const bool ht = tr.first_hit(ray, iso, range, nullptr, &by_tree, &ct);
            const bool hc = tr.first_hit(ray, iso, range, &shell, &by_tree_cells, &cc);
            const bool hm = tr.first_hit(ray, iso, masked, nullptr, &by_mask, &cm);
            ASSERT_EQ(hb, ht) << spec.name << " iso " << iso;
            ASSERT_EQ(hs, ht) << spec.name << " iso " << iso;
            ASSERT_EQ(hs, hc) << spec.name << " iso " << iso;
            ASSERT_EQ(hb, hm) << spec.name << " iso " << iso;
            // The masks are the corner test made once: the same walk, bit for bit.
            EXPECT_EQ(cm.samples, ct.samples) << spec.name << " iso " << iso;
            EXPECT_EQ(cm.cells_visited, ct.cells_visited) << spec.name << " iso " << iso;
            if (!hb) continue;
            ++hits;
            EXPECT_EQ(std::memcmp(&by_mask.t, &by_tree.t, sizeof(double)), 0) << spec.name << " iso " << iso;
            EXPECT_NEAR(by_tree.t, brute.t, 3e-4) << spec.name << " iso " << iso;
            EXPECT_NEAR(by_tree.t, by_shell.t, 3e-4) << spec.name << " iso " << iso;
            EXPECT_NEAR(by_tree_cells.t, by_shell.t, 3e-4) << spec.name << " iso " << iso;
            // The tree skips at least what the shell's macro-cells skip
            // around the surface's bricks, never samples more than brute force.
            EXPECT_LE(ct.samples, cb.samples);
          }
          EXPECT_GT(hits, 10) << spec.name << " iso " << iso;
        }
      }
}

// The frame's deferred refinement (Bracket, Traverser::refine): every ray's
// hit, bisected with up to seven others in SIMD lanes (two a vector with
// SSE2, four with AVX2: both levels the CPU runs), equals its direct
// first_hit bit for bit (t and point), as do the counters, for every stop
// rule (epsilon, fixed counts incl. 0, exact mode), batches of 1 to 13
// (lanes left empty), the walks with and without the cell masks, and a
// linear field whose midpoints land on the iso-value at levels 1 to 5.
// F = 12.5 x: along x, 12.5 (i + m / 2^k) is met exactly by a level-k midpoint.
Grid linear_x() {
  return make_grid(9, 8, 7, [](int i, int, int) { return 12.5f * i; });
}

TEST(RangeTree, DeferredBracketsGiveTheDirectHits) {
  struct Case {
    Grid grid;
    std::vector<float> isos;
  };
  const Case cases[] = {{noise(13, 12, 11, 5), {0.1f, -0.4f}},
                        {sparse_noise(28, 9), {0.1f}},
                        {step(24), {50.f, 99.f}},
                        {thin(25), {50.f}},
                        {linear_x(), {25.f, 34.375f, 45.3125f, 12.890625f, 81.25f, 30.1f}}};
  Accuracy eps3, eps5, none, five, twelve;
  eps3.epsilon_mm = 1e-3;
  eps5.epsilon_mm = 1e-5;
  none.bisections = 0;
  five.bisections = 5;
  twelve.bisections = 12;
  constexpr double kFar = std::numeric_limits<double>::infinity();
  int pending = 0, roots_at_midpoints = 0;
  std::vector<simd::Level> levels{simd::Level::Sse2};
  if (simd::detected() >= simd::Level::Avx2) levels.push_back(simd::Level::Avx2);
  for (const simd::Level level : levels)
  for (const Case& cs : cases)
    for (const Accuracy& acc : {eps3, eps5, none, five, twelve})
      for (const bool exact : {false, true}) {
        const Grid& g = cs.grid;
        TraversalOptions opt;
        opt.exact = exact;
        opt.accuracy = acc;
        const simd::ScopedCap cap(level);  // the Traverser takes its lanes' width when made
        const Traverser tr(g, opt);
        const RangeTree tree = RangeTree::build(g, *make_filter("trilinear"));
        std::vector<Ray> rays = rays_through(g, 150, 23);
        for (int j = 0; j < 7; ++j) rays.push_back({{-3.0, 1.5 + 0.5 * j, 2.5}, {1, 0, 0}});  // down x
        for (const float iso : cs.isos)
          for (const bool masks : {false, true}) {
            const RangeSkip range = masks ? RangeSkip(tree, {iso}, &g) : RangeSkip(tree, {iso});
            for (const int batch : {1, 3, 8, 13}) {
              std::vector<Bracket> brackets;
              std::vector<Hit> direct_hits;
              RayCounters direct, deferred;
              for (const Ray& ray : rays) {
                Hit h, d;
                Bracket b;
                const bool hit = tr.first_hit(ray, iso, range, nullptr, &h, &direct);
                ASSERT_EQ(tr.first_hit(ray, iso, range, nullptr, &d, &deferred, 0, kFar, -kFar, &b), hit);
                if (!hit) continue;
                if (!b.pending) {  // a sample on the iso-value: no bracket to refine
                  EXPECT_EQ(std::memcmp(&h, &d, sizeof(Hit)), 0);
                  continue;
                }
                brackets.push_back(b);
                direct_hits.push_back(h);
              }
              pending += static_cast<int>(brackets.size());
              for (std::size_t i = 0; i < brackets.size(); i += batch) {
                const int n = static_cast<int>(std::min<std::size_t>(batch, brackets.size() - i));
                std::vector<Hit> hits(n);
                std::vector<const Bracket*> batch_of(n);
                for (int l = 0; l < n; ++l) batch_of[l] = &brackets[i + l];
                tr.refine(batch_of.data(), n, hits.data(), &deferred);
                for (int l = 0; l < n; ++l) {
                  const Hit& want = direct_hits[i + l];
                  EXPECT_EQ(std::memcmp(&hits[l].t, &want.t, sizeof(double)), 0)
                      << hits[l].t << " " << want.t << " iso " << iso << " batch " << batch << " "
                      << simd::name(level);
                  EXPECT_EQ(std::memcmp(&hits[l].index, &want.index, sizeof(Vec3)), 0);
                  const Vec3 p = want.index;
                  if (&cs == &cases[4] && 12.5 * p.x == iso) ++roots_at_midpoints;
                }
              }
              EXPECT_EQ(deferred.bisections, direct.bisections)
                  << "iso " << iso << " batch " << batch << " " << simd::name(level);
              EXPECT_EQ(deferred.samples, direct.samples);
              EXPECT_EQ(deferred.cells_visited, direct.cells_visited);
              EXPECT_EQ(deferred.cells_skipped, direct.cells_skipped);
            }
          }
      }
  EXPECT_GT(pending, 20000);
  EXPECT_GT(roots_at_midpoints, 100);
}

// A walk started at a coverage depth takes the start sample only when the
// first sample past that depth has no sign (on the iso-value, or NaN: the
// sign rule reads the start's sign only then, as a zero hit). Here every
// ray's first kept cell is entered through a plane of NaN samples (x = 4;
// NaN corners are ignored by the bounds, so the brick before it is empty
// and the depth is a valid lead), and a surface elsewhere (y >= 7, x = 1.5)
// starts the kept bricks' box, so the walk's start (the box's face) has a
// sign: the hits from the lead equal, bit for bit, the hits of the walk
// from the start, which samples the start first (dropping the late start
// sample loses them).
TEST(RangeTree, StartSampleTakenLateKeepsTheSignRule) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const Grid g = make_grid(12, 10, 6, [&](int i, int j, int k) {
    if (j >= 7) return i >= 2 ? 1.f : -1.f;
    if (i < 4) return -1.f;
    if (i == 4) return nan;
    if (i == 5) return (j + k) % 2 ? 1.f : -0.5f;
    return 1.f;
  });
  const RangeTree tree = RangeTree::build(g, *make_filter("trilinear"));
  TraversalOptions opt;
  const Traverser tr(g, opt);
  int hits = 0, zero_hits = 0;
  for (const bool masks : {false, true}) {
    const RangeSkip range = masks ? RangeSkip(tree, {0.f}, &g) : RangeSkip(tree, {0.f});
    ASSERT_FALSE(range.occupied(0, 0, 0, 0));  // the NaN plane's brick before it is empty
    ASSERT_TRUE(range.occupied(0, 1, 0, 0));
    ASSERT_TRUE(range.occupied(0, 0, 1, 0));  // the other surface: the box starts at x = 0
    for (int j = 0; j < 9; ++j)
      for (int k = 0; k < 9; ++k) {
        const Ray ray{{-3.0, 0.3 + 0.4 * j, 0.2 + 0.6 * k}, {1, 0, 0}};  // y < 4: bricks with j = 0
        // The kept brick's box (x >= 4) widened by 1/16 cell, as the coverage makes it.
        const double lead = 3.0 + 4.0 - 1.0 / 16;
        Hit from_start, from_lead;
        RayCounters a, b;
        const bool hit = tr.first_hit(ray, 0.f, range, nullptr, &from_start, &a);
        ASSERT_EQ(tr.first_hit(ray, 0.f, range, nullptr, &from_lead, &b, 0,
                               std::numeric_limits<double>::infinity(), lead),
                  hit);
        if (!hit) continue;
        ++hits;
        EXPECT_EQ(std::memcmp(&from_start.t, &from_lead.t, sizeof(double)), 0) << from_start.t << " " << from_lead.t;
        EXPECT_EQ(std::memcmp(&from_start.index, &from_lead.index, sizeof(Vec3)), 0);
        if (from_start.t == 7.0) ++zero_hits;  // at the NaN plane: the start's sign, then no sign, then the other
        EXPECT_EQ(a.samples, b.samples);  // the start sample is taken in both
      }
  }
  EXPECT_EQ(zero_hits, hits);  // every ray: negative, NaN, then positive
  EXPECT_EQ(hits, 2 * 81);
}

// The traversal's per-brick shortcut: each brick's precomputed skip level
// is the level the climb over occupied() reaches; and the per-cell corner
// test keeps the cells the shell keeps: with two skips for different
// iso-values used ray by ray in turn, every hit and every counter equals
// the shell path's, bit for bit (edge bricks of a grid not a multiple of
// 4, NaN samples; oblique rays and rays whose faces tie on two or three
// axes); so do the walks with the skips' cell masks, and each kept
// brick's mask holds exactly the shell's cells of that brick.
TEST(RangeTree, SkipLevelsEqualTheClimbAndCornerTestsTheShell) {
  const Grid n = noise(23, 14, 18, 31);
  std::vector<float> v = n.to_float();
  for (std::size_t i = 5; i < v.size(); i += 97) v[i] = std::nanf("");
  const Grid grids[] = {Grid::make(n.nx, n.ny, n.nz, std::move(v)), sparse_noise(30, 5)};
  for (const Grid& grid : grids) {
    const auto filter = make_filter("trilinear");
    const RangeTree tree = RangeTree::build(grid, *filter);
    const std::vector<std::vector<float>> iso_sets = {{0.3f}, {-0.2f, 0.5f}};
    std::vector<RangeSkip> skips, masked;
    std::vector<Shell> shells;
    for (const auto& isos : iso_sets) {
      skips.emplace_back(tree, isos);
      masked.emplace_back(tree, isos, &grid);
      shells.push_back(Shell::build_inclusive(grid, *filter, isos));
    }
    // Each kept brick's cell mask holds exactly the shell's cells of that brick.
    for (std::size_t s = 0; s < masked.size(); ++s) {
      ASSERT_EQ(masked[s].mask_grid(), &grid);
      EXPECT_EQ(skips[s].mask_grid(), nullptr);
      int kept_cells = 0;
      for (int k = 0; k < tree.nodes(0, 2); ++k)
        for (int j = 0; j < tree.nodes(0, 1); ++j)
          for (int i = 0; i < tree.nodes(0, 0); ++i) {
            if (masked[s].skip_level(i, j, k) != RangeSkip::kKept) continue;
            const std::uint64_t mask = masked[s].cell_mask(masked[s].brick_index(i, j, k), i, j, k);
            for (int bit = 0; bit < 64; ++bit) {
              const int c[3] = {4 * i + bit % 4, 4 * j + bit / 4 % 4, 4 * k + bit / 16};
              const bool inside = c[0] < grid.nx - 1 && c[1] < grid.ny - 1 && c[2] < grid.nz - 1;
              const bool want = inside && shells[s].contains(c[0], c[1], c[2]);
              ASSERT_EQ((mask >> bit) & 1, want ? 1u : 0u) << "brick " << i << " " << j << " " << k << " bit " << bit;
              kept_cells += want;
            }
          }
      EXPECT_EQ(kept_cells, shells[s].stats().cells_in_shell);
    }
    for (const RangeSkip& skip : skips)
      for (int k = 0; k < tree.nodes(0, 2); ++k)
        for (int j = 0; j < tree.nodes(0, 1); ++j)
          for (int i = 0; i < tree.nodes(0, 0); ++i) {
            int want = RangeSkip::kKept;
            if (!skip.occupied(0, i, j, k)) {
              want = 0;
              while (want + 1 < tree.levels() && !skip.occupied(want + 1, i >> (want + 1), j >> (want + 1), k >> (want + 1)))
                ++want;
            }
            ASSERT_EQ(skip.skip_level(i, j, k), want) << "brick " << i << " " << j << " " << k;
          }
    const Traverser tr(grid, TraversalOptions{});
    int hits = 0;
    std::vector<Ray> rays = rays_through(grid, 800, 3);
    const std::vector<Ray> ties = lattice_rays(grid, 400, 4);
    rays.insert(rays.end(), ties.begin(), ties.end());
    int tie_hits = 0;
    for (std::size_t n_ray = 0; n_ray < rays.size(); ++n_ray)
      for (std::size_t s = 0; s < skips.size(); ++s)
        for (float iso : iso_sets[s]) {
          const Ray& ray = rays[n_ray];
          Hit a, b, m;
          RayCounters ca, cb, cm;
          const bool ha = tr.first_hit(ray, iso, skips[s], nullptr, &a, &ca);
          const bool hb = tr.first_hit(ray, iso, skips[s], &shells[s], &b, &cb);
          const bool hm = tr.first_hit(ray, iso, masked[s], nullptr, &m, &cm);
          ASSERT_EQ(ha, hb);
          ASSERT_EQ(ha, hm);
          EXPECT_EQ(ca.cells_visited, cb.cells_visited);
          EXPECT_EQ(ca.samples, cb.samples);
          EXPECT_EQ(cm.cells_visited, cb.cells_visited);
          EXPECT_EQ(cm.samples, cb.samples);
          EXPECT_EQ(cm.cells_skipped, cb.cells_skipped);
          if (!ha) continue;
          ++hits;
          tie_hits += n_ray >= rays.size() - ties.size();
          EXPECT_EQ(std::memcmp(&a.t, &b.t, sizeof(double)), 0) << a.t << " vs " << b.t;
          EXPECT_EQ(std::memcmp(&m.t, &b.t, sizeof(double)), 0) << m.t << " vs " << b.t;
        }
    EXPECT_GT(tie_hits, 50);
    EXPECT_GT(hits, 200);
  }
}

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

Scene scene_for(const Grid& g, float iso) {
  Scene s = default_scene(g, iso);
  s.width = 61;
  s.height = 47;
  s.layers = 3;
  s.camera.position = s.camera.position + Vec3{9, 0, 13};  // oblique
  return s;
}

// One tree for a sweep of iso-values: each frame equals the frame of the
// shell path (prebuilt shells, the service's path) for that iso-value, and
// the same on one thread and two.
// The cell masks of an int16 grid (the int16 path for bricks inside the
// grid, the float path for those at its far faces) equal the corner test
// (TrilinearSampler::bounds, then RangeSkip::crosses) of every cell, with
// iso-values equal to sample values (ties: a corner on the iso-value), at
// every SIMD level the CPU runs (the int16 path's SSE2 and AVX2 kernels).
TEST(RangeTree, Int16CellMasksEqualTheCornerTest) {
  const int nx = 23, ny = 14, nz = 18;  // far bricks cut on every axis
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> u(-4, 4);
  std::vector<std::int16_t> v(static_cast<std::size_t>(nx) * ny * nz);
  for (auto& x : v) x = static_cast<std::int16_t>(u(rng));
  const Grid grid = Grid::make_int16(nx, ny, nz, v);
  const RangeTree tree = RangeTree::build(grid, *make_filter("trilinear"));
  std::vector<simd::Level> levels{simd::Level::Sse2};
  if (simd::detected() >= simd::Level::Avx2) levels.push_back(simd::Level::Avx2);
  for (const simd::Level level : levels)
  for (const std::vector<float>& isos : {std::vector<float>{0.f}, std::vector<float>{-2.f, 3.f}, std::vector<float>{0.5f}}) {
    const simd::ScopedCap cap(level);
    const RangeSkip masked(tree, isos, &grid);
    int kept_cells = 0, interior_bricks = 0;
    for (int k = 0; k < tree.nodes(0, 2); ++k)
      for (int j = 0; j < tree.nodes(0, 1); ++j)
        for (int i = 0; i < tree.nodes(0, 0); ++i) {
          if (masked.skip_level(i, j, k) != RangeSkip::kKept) continue;
          interior_bricks += 4 * i + 4 < nx && 4 * j + 4 < ny && 4 * k + 4 < nz;
          const std::uint64_t mask = masked.cell_mask(masked.brick_index(i, j, k), i, j, k);
          for (int bit = 0; bit < 64; ++bit) {
            const int c[3] = {4 * i + bit % 4, 4 * j + bit / 4 % 4, 4 * k + bit / 16};
            bool want = false;
            if (c[0] < nx - 1 && c[1] < ny - 1 && c[2] < nz - 1) {
              float lo = std::numeric_limits<float>::infinity(), hi = -lo;
              for (int corner = 0; corner < 8; ++corner) {
                const float x = grid.at(c[0] + (corner & 1), c[1] + (corner >> 1 & 1), c[2] + (corner >> 2));
                lo = std::min(lo, x);
                hi = std::max(hi, x);
              }
              want = masked.crosses(lo, hi);
            }
            ASSERT_EQ((mask >> bit) & 1, want ? 1u : 0u) << "brick " << i << " " << j << " " << k << " bit " << bit;
            kept_cells += want;
          }
        }
    EXPECT_GT(interior_bricks, 20);
    EXPECT_GT(kept_cells, 500);
  }
}

TEST(RangeTree, IsoSweepReusesOneTree) {
  const Grid g = sparse_noise(32, 21);
  for (const char* name : {"trilinear", "catmull-rom"}) {
    FilterSpec spec;
    spec.name = name;
    const auto filter = make_filter(spec);
    const auto tree = std::make_shared<const RangeTree>(RangeTree::build(g, *filter));
    for (float iso : {-0.6f, -0.1f, 0.f, 0.35f, 0.6f}) {
      Scene s = scene_for(g, iso);
      s.filter = spec;
      const LayerRenderer shared(g, s, tree);
      EXPECT_EQ(shared.range_tree().get(), tree.get());
      const LayerRenderer shells(
          g, s, {std::make_shared<const Shell>(Shell::build_inclusive(g, *filter, LayerRenderer::shell_isos(s.tissues[0])))});
      const LayerFrame a = shared.render(1), b = shells.render(1), c = shared.render(2);
      ASSERT_GT(a.stats.hits, 40) << name << " " << iso;
      EXPECT_EQ(a.stats.hits, b.stats.hits) << name << " " << iso;
      const LayerBuffers &x = a.tissues[0], &y = b.tissues[0];
      for (std::size_t p = 0; p < x.depth.size(); ++p) {
        ASSERT_EQ(std::isfinite(x.depth[p]), std::isfinite(y.depth[p])) << name << " " << iso << " at " << p;
        if (std::isfinite(x.depth[p])) {
          EXPECT_NEAR(x.depth[p], y.depth[p], 4e-3) << name << " " << iso;
        }
      }
      EXPECT_TRUE(same_bits(a.tissues[0].depth, c.tissues[0].depth));
      EXPECT_TRUE(same_bits(a.tissues[0].normal, c.tissues[0].normal));
      EXPECT_EQ(a.stats.counters.samples, c.stats.counters.samples);
    }
  }
}

// Small clusters of noise scattered in a constant background, on a
// sheared, anisotropic grid: kept bricks scattered over the box.
Grid scattered(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  std::uniform_int_distribution<int> at(2, n - 3);
  std::vector<std::array<int, 3>> centres(7);
  for (auto& c : centres) c = {at(rng), at(rng), at(rng)};
  Mat4 m = Mat4::identity();
  m(0, 0) = 0.8;
  m(2, 2) = 1.6;
  m(0, 2) = 0.35;  // sheared
  m(1, 3) = -4;
  const Grid g = make_grid(n, n, n, [&](int i, int j, int k) {
    const float r = u(rng);
    for (const auto& c : centres)
      if (std::abs(i - c[0]) <= 1 && std::abs(j - c[1]) <= 1 && std::abs(k - c[2]) <= 2) return r;
    return -3.f;
  });
  return Grid::make(g.nx, g.ny, g.nz, g.to_float(), m);
}

// A width x height scene of two tissues: iso 0.2, and the interval [-0.4, 50].
Scene two_tissues(const Grid& g, int width, int height) {
  Scene s = default_scene(g, 0.2f);
  s.width = width;
  s.height = height;
  Tissue interval = s.tissues[0];
  interval.iso = -0.4f;
  interval.iso_high = 50.f;
  interval.has_iso_high = true;
  s.tissues.push_back(interval);
  return s;
}

// The frame's coverage (pixels whose ray meets no kept brick are
// written as misses, LayerRenderer::render) gives the frame every ray's
// walk gives, bit for bit, and the other rays, started at the coverage's
// least depth, the same hits, on volumes whose kept bricks are scattered, in
// orthographic and perspective views (one from inside the box, where every
// pixel is walked; two along an axis and a diagonal, rays through node
// edges), with two tissues (one an interval), two layers and a cut plane;
// the culled rays visited no cell (same visited cells and bisections), and
// outside the box some rays are culled.
TEST(RangeTree, CoverageAndStartDepthsGiveTheWalkedFrame) {
  const Grid grids[] = {scattered(30, 5), thin(25)};
  for (const Grid& g : grids) {
    const auto tree = std::make_shared<const RangeTree>(RangeTree::build(g, *make_filter("trilinear")));
    Scene base = two_tissues(g, 73, 52);
    base.layers = 2;
    const Vec3 centre = base.camera.look_at;
    struct View {
      const char* name;
      Projection projection;
      Vec3 offset;
      double height_mm, fov_deg;
      bool cut, inside;
    };
    const View views[] = {
        {"ortho oblique", Projection::Orthographic, {-31, -52, 23}, base.camera.height_mm * 1.3, 45, false, false},
        {"ortho close, cut", Projection::Orthographic, {17, -40, -30}, base.camera.height_mm * 0.4, 45, true, false},
        {"perspective", Projection::Perspective, {40, -60, 25}, 0, 40, false, false},
        {"perspective wide, cut", Projection::Perspective, {-20, -25, -28}, 0, 100, true, false},
        {"perspective inside", Projection::Perspective, {1, -3, 2}, 0, 90, false, true},
        // Along a world axis and a diagonal: rays through node edges and corners.
        {"ortho along y", Projection::Orthographic, {0, -70, 0}, base.camera.height_mm, 45, false, false},
        {"ortho diagonal", Projection::Orthographic, {-50, -50, 50}, base.camera.height_mm * 1.2, 45, false, false},
    };
    std::int64_t samples_culled = 0, samples_walked = 0;
    for (const View& v : views) {
      Scene s = base;
      s.camera.projection = v.projection;
      s.camera.position = centre + v.offset;
      if (v.projection == Projection::Orthographic) s.camera.height_mm = v.height_mm;
      else s.camera.fov_deg = v.fov_deg;
      if (v.cut) {
        CutPlane plane;
        plane.point = centre + Vec3{0, 0, 2};
        plane.normal = normalize(Vec3{0.2, 0.1, 1});
        s.cut_planes.push_back(plane);
      }
      const LayerRenderer r(g, s, tree);
      const LayerFrame culled = r.render(1), walked = r.render(1, false), two = r.render(2);
      ASSERT_GT(walked.stats.hits, 50) << v.name;
      for (std::size_t t = 0; t < s.tissues.size(); ++t)
        for (const LayerFrame* f : {&culled, &two}) {
          const LayerBuffers &x = f->tissues[t], &y = walked.tissues[t];
          EXPECT_TRUE(same_bits(x.depth, y.depth)) << v.name << " tissue " << t;
          EXPECT_TRUE(same_bits(x.normal, y.normal)) << v.name << " tissue " << t;
          EXPECT_EQ(x.count, y.count) << v.name << " tissue " << t;
          EXPECT_TRUE(same_bits(x.known_lo, y.known_lo)) << v.name << " tissue " << t;
          EXPECT_TRUE(same_bits(x.known_hi, y.known_hi)) << v.name << " tissue " << t;
        }
      EXPECT_EQ(culled.stats.hits, walked.stats.hits) << v.name;
      EXPECT_EQ(culled.stats.counters.cells_visited, walked.stats.counters.cells_visited) << v.name;
      EXPECT_EQ(culled.stats.counters.bisections, walked.stats.counters.bisections) << v.name;
      if (v.inside) {
        EXPECT_EQ(culled.stats.counters.samples, walked.stats.counters.samples) << v.name;
      }
      EXPECT_LE(culled.stats.counters.samples, walked.stats.counters.samples) << v.name;
      samples_culled += culled.stats.counters.samples;
      samples_walked += walked.stats.counters.samples;
    }
    EXPECT_LT(samples_culled, samples_walked);  // some rays were culled
  }
}

// The frame's coverage, rasterised in bands of image rows on the threads,
// is the same image bit for bit for any band height and thread count as
// one band on one thread (every rectangle filled whole, in brick order:
// the serial rasterisation), orthographic and perspective, two tissues;
// it culls some pixels (+inf) and starts others late (finite); a tissue
// index out of range is an error.
TEST(RangeTree, CoverageIsTheSameForAnyBandsAndThreads) {
  const Grid g = scattered(30, 5);
  const auto tree = std::make_shared<const RangeTree>(RangeTree::build(g, *make_filter("trilinear")));
  const Scene s = two_tissues(g, 97, 83);
  const Vec3 centre = s.camera.look_at;
  for (const Projection projection : {Projection::Orthographic, Projection::Perspective}) {
    Scene v = s;
    v.camera.projection = projection;
    v.camera.position = centre + Vec3{-31, -52, 23};
    v.camera.fov_deg = 40;
    const LayerRenderer r(g, v, tree);
    for (std::size_t t = 0; t < v.tissues.size(); ++t) {
      const std::vector<float> one = r.coverage(t, 1, v.height);
      ASSERT_EQ(one.size(), static_cast<std::size_t>(v.width) * v.height);
      const auto culled = std::count(one.begin(), one.end(), std::numeric_limits<float>::infinity());
      EXPECT_GT(culled, 0);
      EXPECT_GT(std::count_if(one.begin(), one.end(), [](float z) { return std::isfinite(z); }), 100);
      for (const int threads : {1, 2})
        for (const int rows : {1, 7, 16, 0, 1000})
          EXPECT_TRUE(same_bits(r.coverage(t, threads, rows), one)) << threads << " threads, " << rows << " rows";
      // Brick by brick, with no bands (the frame's path for many kept bricks).
      EXPECT_TRUE(same_bits(r.coverage(t, 1, -1), one));
    }
    EXPECT_THROW(r.coverage(v.tissues.size()), std::invalid_argument);
  }
}

// The coverage's kernels at every SIMD level the CPU runs give the bits
// of the baseline (SSE2) ones, and both the plain definitions: the min of
// a depth into each pixel of a rectangle (spans of 1 to 19 pixels, at the
// image's right edge, where the AVX2 step has no room for a full vector),
// and an orthographic box's rectangle (boxes inside, across the edges and
// far outside the image, and at depths that round to and across zero)
// against its centre +- extents rounded with std::ceil and std::floor.
TEST(RangeTree, CoverKernelsAtEverySimdLevelGiveTheDefinitions) {
  if (simd::detected() < simd::Level::Avx2) GTEST_SKIP() << "this CPU runs only the baseline kernels";
  const cover::Kernels base = cover::kernels(simd::Level::Sse2), avx2 = cover::kernels(simd::Level::Avx2);
  std::mt19937 rng(11);
  for (const int width : {1, 7, 8, 9, 37, 64}) {
    const int height = 5;
    std::uniform_int_distribution<int> x_at(0, width - 1), y_at(0, height - 1);
    std::uniform_real_distribution<float> depth(-50, 50);
    std::vector<float> image(static_cast<std::size_t>(width) * height);
    for (float& d : image) d = depth(rng);
    std::vector<float> want = image, a = image, b = image;
    for (int n = 0; n < 300; ++n) {
      cover::Rect q;
      q.x0 = x_at(rng);
      q.x1 = std::min(width - 1, q.x0 + std::uniform_int_distribution<int>(0, 18)(rng));
      if (n % 5 == 0) q.x1 = width - 1;
      q.y0 = y_at(rng);
      q.y1 = std::min(height - 1, q.y0 + 2);
      q.z = n % 7 == 0 ? -0.f : depth(rng);
      for (int y = q.y0; y <= q.y1; ++y)
        for (int x = q.x0; x <= q.x1; ++x) want[y * width + x] = std::min(want[y * width + x], q.z);
      base.fill(a.data(), width, q);
      avx2.fill(b.data(), width, q);
    }
    EXPECT_TRUE(same_bits(a, want)) << width;
    EXPECT_TRUE(same_bits(b, want)) << width;
  }
  // Rectangles: a sheared view of a 40 x 30 image; bricks of 4 cells
  // widened by one, some cut at the grid's last cell.
  cover::Ortho view{{3.25, -1.5, 0.0625}, {{1.9, 0.35, -0.6}, {-0.45, 1.7, 0.3}, {0.25, -0.8, 1.1}}, 40, 30};
  const cover::Bricks bricks{4, {29, 33, 27}, 1.0};
  std::vector<std::array<int, 3>> m;
  for (int k = -3; k < 10; ++k)
    for (int j = -2; j < 10; ++j)
      for (int i = -4; i < 10; i += 2) m.push_back({i, j, k});
  m.push_back({1 << 20, 0, 0});
  m.push_back({0, -(1 << 20), 0});
  for (const double far : {0.0, -1e12, 1e12}) {
    view.origin[0] = 3.25 + far;
    std::vector<cover::Rect> a(m.size()), b(m.size());
    base.ortho_rects(view, bricks, m.data(), m.size(), a.data());
    avx2.ortho_rects(view, bricks, m.data(), m.size(), b.data());
    int inside = 0;
    for (std::size_t i = 0; i < m.size(); ++i) {
      EXPECT_EQ(std::memcmp(&a[i], &b[i], sizeof(cover::Rect)), 0) << i;
      // The definition: centre +- extents, pixel centres within half a pixel.
      double c[3], e[3] = {0, 0, 0};
      for (int d = 0; d < 3; ++d) c[d] = view.origin[d];
      for (int ax = 0; ax < 3; ++ax) {
        const double lo = m[i][ax] * 4 - 1.0, hi = std::min((m[i][ax] + 1) * 4, bricks.cells[ax]) + 1.0;
        for (int d = 0; d < 3; ++d) {
          c[d] += view.axis[ax][d] * (0.5 * (lo + hi));
          e[d] += std::abs(view.axis[ax][d]) * (0.5 * (hi - lo));
        }
      }
      const double px0 = std::max(std::ceil(c[0] - e[0] - 1.0), 0.0), px1 = std::min(std::floor(c[0] + e[0]), 39.0);
      const double py0 = std::max(std::ceil(c[1] - e[1] - 1.0), 0.0), py1 = std::min(std::floor(c[1] + e[1]), 29.0);
      if (px0 > px1 || py0 > py1) {
        EXPECT_GT(a[i].x0, a[i].x1) << i;
        continue;
      }
      ++inside;
      EXPECT_EQ(a[i].x0, px0) << i;
      EXPECT_EQ(a[i].x1, px1) << i;
      EXPECT_EQ(a[i].y0, py0) << i;
      EXPECT_EQ(a[i].y1, py1) << i;
      // The depth: the nearest corner's, less 1e-6 (1 + |z|), the float at
      // or below it.
      const double z = (c[2] - e[2]) - 1e-6 * (1 + std::abs(c[2] - e[2]));
      float zf = static_cast<float>(z);
      if (zf > z) zf = std::nextafter(zf, -std::numeric_limits<float>::infinity());
      EXPECT_EQ(std::memcmp(&a[i].z, &zf, sizeof(float)), 0) << i << ": " << a[i].z << " vs " << zf;
    }
    if (far == 0) EXPECT_GT(inside, 100);
    else EXPECT_EQ(inside, 0);
  }
}

// The frame, its coverage (bands and brick by brick) and its buffers are
// the same bits with the AVX2 kernels as with the baseline ones, in
// orthographic and perspective views (the baseline perspective rectangle
// projects each corner as Camera::image_point does), at image widths
// that are and are not multiples of the vectors' lanes.
TEST(RangeTree, FramesAreTheSameAtEverySimdLevel) {
  if (simd::detected() < simd::Level::Avx2) GTEST_SKIP() << "this CPU runs only the baseline kernels";
  const Grid g = scattered(30, 5);
  const auto tree = std::make_shared<const RangeTree>(RangeTree::build(g, *make_filter("trilinear")));
  for (const int width : {37, 64, 131})
    for (const Projection projection : {Projection::Orthographic, Projection::Perspective}) {
      Scene v = two_tissues(g, width, 45);
      v.camera.projection = projection;
      v.camera.position = v.camera.look_at + Vec3{-31, -52, 23};
      v.camera.fov_deg = 40;
      const LayerRenderer r(g, v, tree);
      LayerFrame fast = r.render(2);
      std::vector<std::vector<float>> covers;
      for (std::size_t t = 0; t < v.tissues.size(); ++t)
        for (const int rows : {16, -1}) covers.push_back(r.coverage(t, 2, rows));
      const simd::ScopedCap cap(simd::Level::Sse2);
      const LayerFrame slow = r.render(2);
      std::size_t at = 0;
      for (std::size_t t = 0; t < v.tissues.size(); ++t) {
        for (const int rows : {16, -1}) EXPECT_TRUE(same_bits(r.coverage(t, 2, rows), covers[at++])) << width << " " << rows;
        EXPECT_TRUE(same_bits(fast.tissues[t].depth, slow.tissues[t].depth)) << width;
        EXPECT_TRUE(same_bits(fast.tissues[t].normal, slow.tissues[t].normal)) << width;
        EXPECT_EQ(fast.tissues[t].count, slow.tissues[t].count) << width;
      }
      EXPECT_GT(std::count_if(covers[0].begin(), covers[0].end(), [](float z) { return std::isfinite(z); }), 50);
    }
}

// The skip made top down from the tree's root (level 0 read only below
// nodes whose own bound holds a key) equals every brick tested: kept bits,
// each level's occupancy (some brick below kept), the skip levels (the
// highest empty node around a brick), the kept bricks' order and count and
// their box, on noise (dense, sparse, with NaN samples, a step, the
// scattered clusters) of sizes that leave partial nodes on every level
// and a one-brick grid, for every filter's bounds, over an iso sweep.
TEST(RangeTree, SkipFromTheRootEqualsEveryBrickTested) {
  const Grid n = noise(23, 14, 18, 31);
  std::vector<float> v = n.to_float();
  for (std::size_t i = 5; i < v.size(); i += 53) v[i] = std::nanf("");
  // Bricks alternating along i between noise in [0, 1] and in [2, 3], NaN
  // on the samples they share: a parent's bound holds 1.5, no brick's does.
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> u(0, 1);
  const Grid split = make_grid(26, 9, 11, [&](int i, int, int) {
    return i % RangeTree::kBrick == 0 ? std::nanf("") : u(rng) + (i / RangeTree::kBrick % 2 ? 2.f : 0.f);
  });
  const Grid grids[] = {Grid::make(n.nx, n.ny, n.nz, std::move(v)), sparse_noise(30, 5), step(21),
                        scattered(37, 9), noise(4, 5, 3, 8), split};
  int kept_total = 0, empty_nodes_kept_parent = 0;
  for (const Grid& g : grids)
    for (const char* name : {"trilinear", "catmull-rom"}) {
      FilterSpec spec;
      spec.name = name;
      const RangeTree tree = RangeTree::build(g, *make_filter(spec));
      const int levels = tree.levels();
      const int bx = tree.nodes(0, 0), by = tree.nodes(0, 1), bz = tree.nodes(0, 2);
      for (const std::vector<float>& isos : std::vector<std::vector<float>>{
               {-0.9f}, {-0.3f}, {0.f}, {0.45f}, {0.95f}, {-0.5f, 0.5f}, {-3.f}, {50.f}, {1.5f}, {7.f}}) {
        std::vector<float> keys;
        for (float q : isos) keys.insert(keys.end(), {std::nextafter(q, -INFINITY), std::nextafter(q, INFINITY)});
        auto holds = [&](float lo, float hi) {
          for (float q : keys)
            if (lo < q && q < hi) return true;
          return false;
        };
        for (const Grid* mask_grid : {static_cast<const Grid*>(nullptr), &g}) {
          const RangeSkip skip(tree, isos, mask_grid);
          // Every brick tested; each level's node occupied iff a brick below is kept.
          std::vector<std::vector<char>> occ(levels);
          for (int l = 0; l < levels; ++l) occ[l].assign(tree.lo_level(l).size(), 0);
          std::vector<std::array<int, 3>> kept;
          int lo[3] = {bx, by, bz}, hi[3] = {-1, -1, -1};
          for (int k = 0; k < bz; ++k)
            for (int j = 0; j < by; ++j)
              for (int i = 0; i < bx; ++i) {
                if (!holds(tree.lo(0, i, j, k), tree.hi(0, i, j, k))) continue;
                kept.push_back({i, j, k});
                const int m[3] = {i, j, k};
                for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], m[a]), hi[a] = std::max(hi[a], m[a]);
                for (int l = 0; l < levels; ++l) occ[l][tree.at(l, i >> l, j >> l, k >> l)] = 1;
              }
          kept_total += static_cast<int>(kept.size());
          const std::string what = std::string(name) + " iso " + std::to_string(isos[0]);
          for (int l = 0; l < levels; ++l)
            for (int k = 0; k < tree.nodes(l, 2); ++k)
              for (int j = 0; j < tree.nodes(l, 1); ++j)
                for (int i = 0; i < tree.nodes(l, 0); ++i) {
                  const bool want = occ[l][tree.at(l, i, j, k)] != 0;
                  ASSERT_EQ(skip.occupied(l, i, j, k), want) << what << " level " << l << " node " << i << " " << j << " " << k;
                  // A node whose own bound holds a key with no kept brick below.
                  empty_nodes_kept_parent += l > 0 && !want && holds(tree.lo(l, i, j, k), tree.hi(l, i, j, k));
                }
          for (int k = 0; k < bz; ++k)
            for (int j = 0; j < by; ++j)
              for (int i = 0; i < bx; ++i) {
                int want = RangeSkip::kKept;
                if (!occ[0][tree.at(0, i, j, k)]) {
                  want = 0;
                  while (want + 1 < levels && !occ[want + 1][tree.at(want + 1, i >> (want + 1), j >> (want + 1), k >> (want + 1))])
                    ++want;
                }
                ASSERT_EQ(skip.skip_level(i, j, k), want) << what << " brick " << i << " " << j << " " << k;
                ASSERT_EQ(skip.kept(skip.brick_index(i, j, k)), want == RangeSkip::kKept);
              }
          std::vector<std::array<int, 3>> listed;
          skip.for_each_kept([&](int i, int j, int k) { listed.push_back({i, j, k}); });
          EXPECT_EQ(listed, kept) << what;
          EXPECT_EQ(skip.kept_count(), kept.size()) << what;
          ASSERT_EQ(skip.empty(), kept.empty()) << what;
          for (int a = 0; a < 3 && !kept.empty(); ++a) {
            EXPECT_EQ(skip.lo()[a], lo[a] * RangeTree::kBrick) << what;
            EXPECT_EQ(skip.hi()[a], std::min((hi[a] + 1) * RangeTree::kBrick, tree.cells(a))) << what;
          }
          EXPECT_EQ(skip.mask_grid(), mask_grid);
        }
      }
    }
  // The sweep keeps bricks, and some nodes' own bounds hold a key that no
  // brick below holds (the top-down test must look below them).
  EXPECT_GT(kept_total, 1000);
  EXPECT_GT(empty_nodes_kept_parent, 10);
}

TEST(RangeTree, RejectsATreeOfAnotherGridOrFilter) {
  const Grid g = noise(12, 12, 12, 4), other = noise(13, 12, 12, 4);
  const Scene s = scene_for(g, 0.f);
  const auto tree = std::make_shared<const RangeTree>(RangeTree::build(other, *make_filter("trilinear")));
  EXPECT_THROW(LayerRenderer(g, s, tree), std::invalid_argument);
  const auto cubic = std::make_shared<const RangeTree>(RangeTree::build(g, *make_filter("catmull-rom")));
  EXPECT_THROW(LayerRenderer(g, s, cubic), std::invalid_argument);
}

}  // namespace
}  // namespace isocast
