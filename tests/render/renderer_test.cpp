// First hits through the pipeline façade (render/pipeline.h), what
// `isocast render` and the service run (formerly Renderer's tests):
// thread-count invariance, counters, the fixed-step peer, surface normals,
// multiple tissues, bad scenes.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <memory>

#include "render/camera.h"
#include "render/pipeline.h"
#include "render/shading.h"
#include "render/shell.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

using test::kInf;

// A smooth blob field with several surfaces and empty space around them.
Grid blobs(int n = 40, const Mat4& m = Mat4::identity()) {
  return test::grid_of(n, n, n / 2 + 3, [n](int i, int j, int k) {
    const double x = i - n * 0.4, y = j - n * 0.5, z = k - n * 0.25;
    const double u = i - n * 0.7, w = j - n * 0.3;
    return 100 * std::exp(-(x * x + y * y + 2 * z * z) / (n * 3.0)) +
           80 * std::exp(-(u * u + w * w + z * z) / (n * 1.0));
  }, m);
}

Scene blob_scene(const Grid& g, int w, int h) {
  Scene s = default_scene(g, 50);
  s.width = w;
  s.height = h;
  s.camera.position = s.camera.position + Vec3{7, 0, 9};  // oblique
  s.tissues.push_back(test::tissue(30, "outer", {0.9, 0.6, 0.5}));
  return s;
}

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

TEST(FirstHits, BitIdenticalForAnyThreadCount) {
  Mat4 m = Mat4::identity();
  m(0, 0) = 0.9;
  m(2, 2) = 1.7;
  m(1, 2) = 0.3;  // sheared
  // One pipeline, one layer renderer per scene, rendered with 1 to 8 threads.
  const auto g = std::make_shared<const Grid>(blobs(40, m));
  Pipeline pipeline(g);
  for (const char* gradient : {"central", "intermediate", "congruent", "surface"}) {
    Scene s = blob_scene(*g, 67, 45);  // tiles do not divide the image
    s.gradient = gradient;
    const auto r = pipeline.layers(s);
    const LayerFrame one = r->render(1);
    ASSERT_GT(one.stats.hits, 1000);
    for (int threads : {2, 3, 8}) {
      const LayerFrame f = r->render(threads);
      for (std::size_t t = 0; t < f.tissues.size(); ++t) {
        EXPECT_TRUE(same_bits(one.tissues[t].depth, f.tissues[t].depth)) << gradient << threads;
        EXPECT_TRUE(same_bits(one.tissues[t].normal, f.tissues[t].normal)) << gradient << threads;
      }
      EXPECT_EQ(one.stats.hits, f.stats.hits);
      EXPECT_EQ(one.stats.counters.samples, f.stats.counters.samples);
      EXPECT_EQ(one.stats.counters.bisections, f.stats.counters.bisections);
      EXPECT_EQ(one.stats.counters.cells_visited, f.stats.counters.cells_visited);
      EXPECT_EQ(one.stats.counters.cells_skipped, f.stats.counters.cells_skipped);
    }
  }
}

// Cells a ray crosses from its start to t_stop (inclusive of the cell there).
std::int64_t cells_crossed(const Grid& g, const Ray& ray, double t_stop) {
  const test::IndexLine l = test::index_line(g, ray);
  const auto span = test::clip(g, l);
  if (!span) return 0;
  const std::vector<double> br = test::cell_breaks(l, span->first, std::min(span->second, t_stop));
  return static_cast<std::int64_t>(br.size()) - 1;
}

TEST(FirstHits, CountersAreConsistent) {
  const Grid g = blobs(40);
  const auto filter = make_filter(FilterSpec{});
  const Shell shell = Shell::build(g, *filter, {50});
  const Scene s = blob_scene(g, 48, 48);
  const Camera cam(s.camera, s.width, s.height);
  const Traverser trav(g, s.traversal);
  std::int64_t rays_checked = 0, skipped_total = 0;
  for (int py = 0; py < 48; ++py)
    for (int px = 0; px < 48; ++px) {
      const Ray ray = cam.ray(px, py);
      RayCounters plain, shelled;
      Hit h1, h2;
      const bool a = trav.first_hit(ray, 50, nullptr, &h1, &plain);
      const bool b = trav.first_hit(ray, 50, &shell, &h2, &shelled);
      ASSERT_EQ(a, b);
      if (a) {
        EXPECT_EQ(h1.t, h2.t);
      }
      const std::int64_t crossed = cells_crossed(g, ray, a ? h1.t : kInf);
      if (crossed == 0) {
        EXPECT_EQ(plain.samples, 0);
        continue;
      }
      ++rays_checked;
      // Without a shell every cell is visited and sampled at its exit, plus
      // one sample at the start.
      EXPECT_EQ(plain.cells_visited, crossed);
      EXPECT_EQ(plain.cells_skipped, 0);
      EXPECT_EQ(plain.samples, crossed + 1);
      // With it the same cells are visited or skipped.
      EXPECT_EQ(shelled.cells_visited + shelled.cells_skipped, crossed);
      EXPECT_LE(shelled.samples, plain.samples);
      EXPECT_EQ(shelled.bisections, plain.bisections);
      skipped_total += shelled.cells_skipped;
    }
  EXPECT_GT(rays_checked, 1000);
  EXPECT_GT(skipped_total, rays_checked * 5);  // the shell does skip
  // The frame's stats are the sums.
  Scene one = s;
  one.tissues.resize(1);
  const LayerFrame f = test::first_hits(g, one);
  EXPECT_EQ(f.stats.rays, 48 * 48);
  std::int64_t hits = 0;
  for (float d : f.tissues[0].depth) hits += std::isfinite(d);
  EXPECT_EQ(f.stats.hits, hits);
}

TEST(FirstHits, FixedStepErrorBoundedByItsStep) {
  const Grid g = blobs(32);
  Scene s = blob_scene(g, 40, 40);
  s.tissues.resize(1);
  s.traversal.accuracy.epsilon_mm = 1e-7;
  const LayerFrame exact = test::first_hits(g, s);
  const Camera cam(s.camera, s.width, s.height);
  for (double step : {0.1, 0.5, 1.0}) {
    Scene fs = s;
    fs.traversal.method = Method::FixedStep;
    fs.traversal.step_voxels = step;
    const LayerFrame f = test::first_hits(g, fs);
    int both = 0;
    for (int p = 0; p < 40 * 40; ++p) {
      const float a = exact.tissues[0].depth[p], b = f.tissues[0].depth[p];
      if (!std::isfinite(a) || !std::isfinite(b)) continue;
      // The step in mm along this ray: step voxels of index-space length.
      const Ray ray = cam.ray(p % 40, p / 40);
      const double step_mm = step / length(g.to_index.transform_vector(ray.dir));
      EXPECT_LE(std::abs(a - b), step_mm) << p;
      ++both;
    }
    EXPECT_GT(both, 300);
    // A smooth surface: the fixed step finds (nearly) the same pixels.
    EXPECT_NEAR(f.stats.hits, exact.stats.hits, 0.02 * exact.stats.hits);
  }
}

TEST(FirstHits, SurfaceGradientOfAPlane) {
  // F linear: the surface normal from neighbouring depths is the plane's.
  const Vec3 grad{0.5, -0.25, 0.75};
  const Grid g = test::grid_of(12, 12, 12, [&](int i, int j, int k) { return dot(grad, Vec3(i, j, k)); });
  Scene s = default_scene(g, 6.5f);
  s.width = s.height = 24;
  s.gradient = "surface";
  s.camera.position = s.camera.position + Vec3{4, 0, 3};
  const Camera cam(s.camera, s.width, s.height);
  const LayerFrame f = test::first_hits(g, s);
  const Vec3 n = normalize(grad);
  int checked = 0;
  for (int p = 0; p < 24 * 24; ++p) {
    if (!std::isfinite(f.tissues[0].depth[p])) continue;
    // A neighbour that hits on each image axis (else the fallback -dir).
    auto hits = [&](int x, int y) {
      return x >= 0 && y >= 0 && x < 24 && y < 24 && std::isfinite(f.tissues[0].depth[y * 24 + x]);
    };
    const int x = p % 24, y = p / 24;
    if (!(hits(x - 1, y) || hits(x + 1, y)) || !(hits(x, y - 1) || hits(x, y + 1))) continue;
    const Vec3 dir = cam.ray(p % 24, p / 24).dir;
    const Vec3 want = dot(n, dir) > 0 ? -n : n;
    const float* got = &f.tissues[0].normal[3 * p];
    EXPECT_NEAR(got[0], want.x, 1e-3);
    EXPECT_NEAR(got[1], want.y, 1e-3);
    EXPECT_NEAR(got[2], want.z, 1e-3);
    ++checked;
  }
  EXPECT_GT(checked, 200);
}

TEST(FirstHits, NearestTissueIsShaded) {
  const Grid g = blobs(32);
  Scene s = blob_scene(g, 32, 32);
  s.tissues[0].color = {1, 0, 0};
  s.tissues[1].color = {0, 0, 1};
  const LayerFrame f = test::first_hits(g, s);
  const Image8 img = shade(f, s);
  ASSERT_EQ(img.pixels.size(), 32u * 32 * 3);
  int red = 0, blue = 0;
  for (int p = 0; p < 32 * 32; ++p) {
    const float a = f.tissues[0].depth[p], b = f.tissues[1].depth[p];
    const std::uint8_t* px = &img.pixels[3 * p];
    if (!std::isfinite(a) && !std::isfinite(b)) {
      EXPECT_EQ(px[0] + px[1] + px[2], 0);
      continue;
    }
    // The outer tissue (iso 30) encloses the inner one (iso 50).
    EXPECT_LE(b, a);
    EXPECT_GT(px[2], 0);
    blue += px[2] > px[0];
    red += px[0] > px[2];
  }
  EXPECT_GT(blue, 100);
  EXPECT_EQ(red, 0);
}

TEST(FirstHits, RejectsBadScenes) {
  const auto g = std::make_shared<const Grid>(blobs(16));
  Pipeline pipeline(g);
  Scene s = default_scene(*g, 50);
  s.tissues.clear();
  EXPECT_THROW(pipeline.layers(s), std::invalid_argument);
  s = default_scene(*g, 50);
  s.traversal.exact = true;
  s.filter.name = "catmull-rom";
  EXPECT_THROW(pipeline.layers(s), std::invalid_argument);
  s = default_scene(*g, 50);
  s.gradient = "sobel";
  EXPECT_THROW(pipeline.layers(s), std::invalid_argument);
  s = default_scene(*g, std::nanf(""));
  EXPECT_THROW(pipeline.layers(s), std::invalid_argument);
  // The shading of a frame refuses another scene's.
  const Scene good = default_scene(*g, 50);
  const LayerFrame f = pipeline.layers(good)->render(1);
  Scene other = good;
  other.width += 1;
  EXPECT_THROW(shade(f, other), std::invalid_argument);
}

TEST(FirstHits, WiderFilterFindsTheSurface) {
  // Catmull-Rom reproduces lines: the plane is found exactly too.
  const Vec3 grad{0.5, -0.25, 0.75};
  const Grid g = test::grid_of(10, 10, 10, [&](int i, int j, int k) { return dot(grad, Vec3(i, j, k)); });
  Scene s = default_scene(g, 5.3f);
  s.width = s.height = 16;
  s.filter.name = "catmull-rom";
  s.traversal.accuracy.epsilon_mm = 1e-7;
  s.camera.position = s.camera.position + Vec3{3, 0, 2};
  const Camera cam(s.camera, s.width, s.height);
  const LayerFrame f = test::first_hits(g, s);
  int checked = 0;
  for (int p = 0; p < 16 * 16; ++p) {
    const float d = f.tissues[0].depth[p];
    if (!std::isfinite(d)) continue;
    const Ray ray = cam.ray(p % 16, p / 16);
    const double t = (5.3f - dot(grad, ray.origin)) / dot(grad, ray.dir);
    // Clamp to edge breaks line reproduction within a sample of the edge.
    const Vec3 q = ray.origin + t * ray.dir;
    if (q.x < 1 || q.y < 1 || q.z < 1 || q.x > 8 || q.y > 8 || q.z > 8) continue;
    EXPECT_NEAR(d, t, 1e-4);
    ++checked;
  }
  EXPECT_GT(checked, 50);
}

}  // namespace
}  // namespace isocast
