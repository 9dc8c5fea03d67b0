// Degenerate inputs: iso on sample values, at the data range, flat regions,
// rays along grid lines / through vertices / in face planes / from a face,
// 1x1xN grids, zero gradients, the fig. 8.5 cube (Bosma 2000, ch. 8.3).
#include <gtest/gtest.h>

#include <cmath>
#include <functional>

#include "render/camera.h"
#include "render/traverse.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

using test::kInf;

bool first_hit(const Grid& g, const Ray& ray, float iso, Hit* hit, bool with_shell_renderer_check = true) {
  const Traverser trav(g, TraversalOptions{});
  const bool got = trav.first_hit(ray, iso, nullptr, hit, nullptr);
  (void)with_shell_renderer_check;
  return got;
}

// Renders the scene and returns the frame (checks no NaN anywhere).
LayerFrame render_checked(const Grid& g, const Scene& scene, int threads = 2) {
  LayerFrame f = test::first_hits(g, scene, threads);
  for (const LayerBuffers& t : f.tissues) {
    for (float d : t.depth) EXPECT_FALSE(std::isnan(d));
    for (float n : t.normal) EXPECT_TRUE(std::isfinite(n));
    for (std::size_t p = 0; p < t.depth.size(); ++p) {
      const double len = std::hypot(t.normal[3 * p], t.normal[3 * p + 1], t.normal[3 * p + 2]);
      if (std::isfinite(t.depth[p])) EXPECT_NEAR(len, 1.0, 1e-6);
      else EXPECT_EQ(len, 0.0);
    }
  }
  return f;
}

Scene ortho_scene(const Vec3& look_at, const Vec3& dir, double height_mm, float iso, int w = 32, int h = 32) {
  Scene s;
  s.width = w;
  s.height = h;
  s.camera.projection = Projection::Orthographic;
  s.camera.look_at = look_at;
  s.camera.position = look_at - normalize(dir) * 50;
  s.camera.up = std::abs(normalize(dir).z) > 0.9 ? Vec3{0, 1, 0} : Vec3{0, 0, 1};
  s.camera.height_mm = height_mm;
  s.tissues = {test::tissue(iso, "t")};
  return s;
}

int hit_count(const LayerFrame& f, int tissue = 0) {
  int n = 0;
  for (float d : f.tissues[tissue].depth) n += std::isfinite(d);
  return n;
}

// A step across i = 2: samples 0, 0, 5, 10, 10 along i (5 = iso exactly).
Grid step_grid() {
  static const double v[5] = {0, 0, 5, 10, 10};
  return test::grid_of(5, 4, 4, [](int i, int, int) { return v[i]; });
}

TEST(Extremes, IsoEqualToSampleValues) {
  const Grid g = step_grid();
  // F = 5 exactly on the sample plane i = 2, below before, above after.
  Hit hit;
  ASSERT_TRUE(first_hit(g, {{-3, 1.3, 1.7}, {1, 0, 0}}, 5.f, &hit));
  EXPECT_DOUBLE_EQ(hit.t, 5.0);
  const Ray oblique{{-3, 0.2, 0.4}, normalize(Vec3{1, 0.3, 0.2})};
  ASSERT_TRUE(first_hit(g, oblique, 5.f, &hit));
  EXPECT_NEAR(hit.index.x, 2.0, 1e-12);
  // Through the pipeline (with its range tree): every ray hits the plane i = 2.
  const Scene plane = ortho_scene({2, 1.5, 1.5}, {1, 0.1, 0.05}, 2.5, 5.f);
  const LayerFrame f = render_checked(g, plane);
  EXPECT_EQ(hit_count(f), 32 * 32);
  const Camera cam(plane.camera, plane.width, plane.height);
  for (int p = 0; p < 32 * 32; ++p) {
    const Ray ray = cam.ray(p % 32, p / 32);
    EXPECT_NEAR(ray.origin.x + f.tissues[0].depth[p] * ray.dir.x, 2.0, 1e-5);
  }
  // Integer samples and an integer iso: F = i + j, iso 3 through samples.
  const Grid lin = test::grid_of(6, 6, 3, [](int i, int j, int) { return i + j; });
  const Ray diag{{-1, 0.5, 1}, normalize(Vec3{1, 0.25, 0})};
  ASSERT_TRUE(first_hit(lin, diag, 3.f, &hit));
  // i + j = 3 on x = -1 + s cos, y = 0.5 + s sin -> s = 3.5 / (cos + sin).
  const double c = diag.dir.x, s = diag.dir.y;
  EXPECT_NEAR(hit.t, 3.5 / (c + s), 1e-12);
}

TEST(Extremes, IsoTouchingAMaximumIsNoHit) {
  // The single voxel: centre 1, rest 0. iso = 1 only touches the maximum.
  const Grid g = test::grid_of(3, 3, 3, [](int i, int j, int k) { return i == 1 && j == 1 && k == 1; });
  Hit hit;
  EXPECT_FALSE(first_hit(g, {{1, 1, -2}, {0, 0, 1}}, 1.f, &hit));  // through the centre sample
  EXPECT_EQ(hit_count(render_checked(g, ortho_scene({1, 1, 1}, {0, 0, 1}, 2.2, 1.f))), 0);
  EXPECT_EQ(hit_count(render_checked(g, ortho_scene({1, 1, 1}, {1, 2, 3}, 3, 1.f))), 0);
  // Just below the maximum it is a small closed surface.
  EXPECT_GT(hit_count(render_checked(g, ortho_scene({1, 1, 1}, {0, 0, 1}, 2.2, 0.5f))), 0);
}

TEST(Extremes, IsoAtDataMinimumAndMaximum) {
  const Grid g = test::grid_of(9, 8, 7, [](int i, int j, int k) { return std::sin(i + 2.0 * j) * 100 + k * 7; });
  for (float iso : {g.min_value(), g.max_value()})
    for (const Vec3& dir : {Vec3{0, 0, 1}, Vec3{1, -0.4, 0.3}}) {
      const LayerFrame f = render_checked(g, ortho_scene({4, 3.5, 3}, dir, 14, iso));
      EXPECT_EQ(hit_count(f), 0) << iso;
    }
}

TEST(Extremes, FlatRegionEqualToIso) {
  // Below, then a slab equal to iso over i in [3, 5], then above: the hit is
  // where F first reaches iso.
  static const double rise[9] = {0, 0, 0, 5, 5, 5, 10, 10, 10};
  const Grid g = test::grid_of(9, 4, 4, [](int i, int, int) { return rise[i]; });
  Hit hit;
  ASSERT_TRUE(first_hit(g, {{-1, 1.5, 1.5}, {1, 0, 0}}, 5.f, &hit));
  EXPECT_DOUBLE_EQ(hit.index.x, 3.0);
  const LayerFrame f = render_checked(g, ortho_scene({4, 1.5, 1.5}, {1, 0.05, 0.1}, 2.5, 5.f));
  EXPECT_EQ(hit_count(f), 32 * 32);
  // Below, a slab equal to iso, below again: F only touches iso.
  static const double bump[9] = {0, 0, 0, 5, 5, 5, 0, 0, 0};
  const Grid touch = test::grid_of(9, 4, 4, [](int i, int, int) { return bump[i]; });
  EXPECT_FALSE(first_hit(touch, {{-1, 1.5, 1.5}, {1, 0, 0}}, 5.f, &hit));
  EXPECT_EQ(hit_count(render_checked(touch, ortho_scene({4, 1.5, 1.5}, {1, 0.05, 0.1}, 2.5, 5.f))), 0);
  // A volume that is iso everywhere has no surface.
  const Grid flat = test::grid_of(4, 4, 4, [](int, int, int) { return 5; });
  EXPECT_EQ(hit_count(render_checked(flat, ortho_scene({1.5, 1.5, 1.5}, {1, 2, 3}, 5, 5.f))), 0);
}

// F = 0.5 i - 0.25 j + 0.75 k + 3 and its analytic hit along a ray.
Grid linear() {
  return test::grid_of(8, 8, 8, [](int i, int j, int k) { return 0.5 * i - 0.25 * j + 0.75 * k + 3; });
}
double linear_t(const Ray& r, double iso) {
  const Vec3 g{0.5, -0.25, 0.75};
  return (iso - 3 - dot(g, r.origin)) / dot(g, r.dir);
}

TEST(Extremes, RaysAlongGridLinesVerticesAndFaces) {
  const Grid g = linear();
  const float iso = 6.1f;
  const std::vector<Ray> rays = {
      {{-2, 3, 2}, {1, 0, 0}},                              // along a grid line
      {{3, 4, -5}, {0, 0, 1}},                              // along a grid line, +k
      {{7, 7, 7}, normalize(Vec3{-1, -1, -1})},             // through every diagonal vertex
      {{-1, -1, -1}, normalize(Vec3{1, 1, 1})},             // through vertices from outside
      {{-1, 2, 3}, normalize(Vec3{1, 0.37, 0})},            // in the face plane k = 3
      {{-1, 0, 0}, normalize(Vec3{1, 0, 0.61})},            // in the box face j = 0
      {{2, 3.5, 4.25}, normalize(Vec3{0.3, -0.2, 1})},      // starting on the face i = 2
      {{0, 3.5, 0}, normalize(Vec3{0.4, 0.1, 1})},          // starting on a box edge
      {{7, 7, 0}, normalize(Vec3{-1, -1, 0.8})},            // starting on a box corner
  };
  int hits = 0;
  for (const Ray& ray : rays) {
    // Expected: the plane's t when it lies ahead inside the box.
    const double t = linear_t(ray, static_cast<double>(iso));
    const auto span = test::clip(g, test::index_line(g, ray));
    ASSERT_TRUE(span.has_value());
    Hit hit;
    const bool got = first_hit(g, ray, iso, &hit);
    if (t >= span->first && t <= span->second) {
      ASSERT_TRUE(got) << ray.origin.x << " " << ray.origin.y;
      EXPECT_NEAR(hit.t, t, 1e-9);
      ++hits;
    } else {
      EXPECT_FALSE(got) << ray.origin.x << " " << ray.origin.y;
    }
  }
  EXPECT_GE(hits, 7);
  // Along a box edge outside the grid by a hair: no hit.
  Hit hit;
  EXPECT_FALSE(first_hit(g, {{-1, -1e-9, 0}, {1, 0, 0}}, iso, &hit));
}

TEST(Extremes, OneByOneByN) {
  // A line of samples: only a ray along the line sees it.
  const Grid g = test::grid_of(1, 1, 9, [](int, int, int k) { return 2.0 * k; });
  Hit hit;
  ASSERT_TRUE(first_hit(g, {{0, 0, -3}, {0, 0, 1}}, 7.f, &hit));
  EXPECT_DOUBLE_EQ(hit.t, 6.5);
  EXPECT_FALSE(first_hit(g, {{0, 0.1, -3}, {0, 0, 1}}, 7.f, &hit));
  EXPECT_FALSE(first_hit(g, {{-1, 0, 3}, {1, 0, 0}}, 7.f, &hit));  // crosses the line at one point
  // A 1x1 orthographic view centred on the line, and a wider one.
  Scene s = ortho_scene({0, 0, 4}, {0, 0, 1}, 1, 7.f, 1, 1);
  const LayerFrame f = render_checked(g, s);
  EXPECT_FLOAT_EQ(f.tissues[0].depth[0], 46 + 3.5f);  // camera at k = -46
  EXPECT_EQ(hit_count(render_checked(g, ortho_scene({0, 0, 4}, {1, 1, 0.2}, 10, 7.f))), 0);
  // 1xNx1 and Nx1x1 the same way.
  const Grid gy = test::grid_of(1, 9, 1, [](int, int j, int) { return 2.0 * j; });
  ASSERT_TRUE(first_hit(gy, {{0, -3, 0}, {0, 1, 0}}, 7.f, &hit));
  EXPECT_DOUBLE_EQ(hit.t, 6.5);
}

TEST(Extremes, ZeroGradientAtAHit) {
  // 0, 10, 0, 10, ... along i: central differences vanish at every inner
  // sample, so the gradient at a hit in cell [2, 3] is exactly zero.
  const Grid g = test::grid_of(7, 3, 3, [](int i, int, int) { return i % 2 ? 10 : 0; });
  Scene s = ortho_scene({2.5, 1, 1}, {1, 0, 0}, 0.5, 5.f, 4, 4);
  s.camera.position = {2.2, 1, 1};  // inside, past the first two crossings
  const Camera cam(s.camera, s.width, s.height);
  const LayerFrame f = render_checked(g, s);
  ASSERT_EQ(hit_count(f), 16);
  for (int p = 0; p < 16; ++p) {
    EXPECT_NEAR(f.tissues[0].depth[p], 0.3, 1e-6);
    const Vec3 dir = cam.ray(p % 4, p / 4).dir;
    EXPECT_EQ(f.tissues[0].normal[3 * p], static_cast<float>(-dir.x));
    EXPECT_EQ(f.tissues[0].normal[3 * p + 1], static_cast<float>(-dir.y));
    EXPECT_EQ(f.tissues[0].normal[3 * p + 2], static_cast<float>(-dir.z));
  }
}

// Fig. 8.5 cube (ch. 8.3): on a 41^3 lattice in the cell, two lattice
// points of the same side of iso are joined when the traverser finds no
// hit between them; every pair on opposite sides must give a hit on the
// edge. Components of below / above tell separate from connected surfaces.
struct Components {
  int below = 0, above = 0;
};

Components cube_components(float iso) {
  const double c[8] = {3, 5, 4, 7, 6, 7, 10, 2};  // index i + 2 j + 4 k
  const Grid g = test::grid_of(2, 2, 2, [&](int i, int j, int k) { return c[i + 2 * j + 4 * k]; });
  TraversalOptions opt;
  opt.exact = true;
  const Traverser trav(g, opt);
  constexpr int n = 41;
  constexpr double h = 1.0 / (n - 1);
  auto id = [](int i, int j, int k) { return i + n * (j + n * k); };
  std::vector<int> side(n * n * n), parent(n * n * n);
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) {
        const double f = test::trilinear(g, {i * h, j * h, k * h}) - iso;
        // Points on the surface within rounding have no side.
        side[id(i, j, k)] = f < -1e-9 ? -1 : (f > 1e-9 ? 1 : 0);
        parent[id(i, j, k)] = id(i, j, k);
      }
  std::function<int(int)> root = [&](int a) { return parent[a] == a ? a : parent[a] = root(parent[a]); };
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i)
        for (int ax = 0; ax < 3; ++ax) {
          const int q[3] = {i + (ax == 0), j + (ax == 1), k + (ax == 2)};
          if (q[ax] >= n) continue;
          const int a = id(i, j, k), b = id(q[0], q[1], q[2]);
          Vec3 dir;
          dir[ax] = 1;
          Hit hit;
          const bool crossed = trav.first_hit({{i * h, j * h, k * h}, dir}, iso, nullptr, &hit, nullptr, 0, h);
          if (side[a] * side[b] < 0) {
            EXPECT_TRUE(crossed) << i << " " << j << " " << k << " axis " << ax;
          } else if (side[a] == side[b] && side[a] != 0 && !crossed) {
            parent[root(a)] = root(b);
          }
        }
  Components out;
  for (int a = 0; a < n * n * n; ++a)
    if (root(a) == a) (side[a] < 0 ? out.below : out.above) += side[a] != 0;
  return out;
}

TEST(Fig85Cube, SeparateConnectedSeparate) {
  // 3.0 to 5.35: two separate surfaces (two regions below iso).
  for (float iso : {3.2f, 4.5f, 5.3f}) {
    const Components c = cube_components(iso);
    EXPECT_EQ(c.below, 2) << iso;
    EXPECT_EQ(c.above, 1) << iso;
  }
  // 5.4 to 5.55: one connected double surface.
  for (float iso : {5.4f, 5.5f, 5.55f}) {
    const Components c = cube_components(iso);
    EXPECT_EQ(c.below, 1) << iso;
    EXPECT_EQ(c.above, 1) << iso;
  }
  // Above 5.7: separate again (two regions above iso).
  for (float iso : {5.7f, 6.0f}) {
    const Components c = cube_components(iso);
    EXPECT_EQ(c.below, 1) << iso;
    EXPECT_EQ(c.above, 2) << iso;
  }
}

}  // namespace
}  // namespace isocast
