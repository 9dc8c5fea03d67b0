// Trilinear F is a cubic along a ray inside each cell (Bosma 2000, eq. 2.3).
// The test finds the exact roots of those cubics independently and checks
// the hits: within epsilon of a root (eq. 7.5), the first root in exact
// mode, and in face-sampling mode the first root except where the test shows
// the documented limit (both face samples of the cell on the same side).
#include <gtest/gtest.h>

#include <random>

#include "render/filter.h"
#include "render/shell.h"
#include "render/traverse.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

constexpr float kIso = 5.0f;

Grid random_grid(std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 10);
  return test::grid_of(7, 6, 5, [&](int, int, int) { return u(rng); });
}

struct Segment {
  double t0, t1, g0, g1;
  std::vector<double> roots;
};

// Every cell segment of the ray with its face samples and exact roots.
std::vector<Segment> segments(const Grid& g, const Ray& ray) {
  const test::IndexLine l = test::index_line(g, ray);
  const auto span = test::clip(g, l);
  std::vector<Segment> out;
  if (!span) return out;
  const auto f = [&](double t) { return test::trilinear(g, l.at(t)) - kIso; };
  const std::vector<double> br = test::cell_breaks(l, span->first, span->second);
  for (std::size_t i = 0; i + 1 < br.size(); ++i) {
    if (br[i + 1] - br[i] < 1e-9) continue;
    out.push_back({br[i], br[i + 1], f(br[i]), f(br[i + 1]), test::cubic_roots(f, br[i], br[i + 1])});
  }
  return out;
}

double nearest_root(const Segment& s, double t) {
  double best = test::kInf;
  for (double r : s.roots) best = std::min(best, std::abs(r - t));
  return best;
}

std::vector<Ray> rays_for(const Grid& g) {
  std::vector<Ray> rays;
  const Vec3 c{(g.nx - 1) / 2.0, (g.ny - 1) / 2.0, (g.nz - 1) / 2.0};
  for (const Vec3& from : {Vec3{1, 0.3, -2}, Vec3{-0.7, 1, 0.45}, Vec3{0.2, -0.9, -0.6}}) {
    CameraSpec cam;
    cam.look_at = c;
    cam.position = c + normalize(from) * 20;
    cam.up = {0, 0.1, 1};
    cam.height_mm = 9;
    const Camera camera(cam, 40, 40);
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 40; ++x) rays.push_back(camera.ray(x, y));
  }
  return rays;
}

struct Tally {
  int rays_with_roots = 0, face_limit = 0;
};

void check(const Grid& g, double eps, const Shell* shell, Tally* tally) {
  TraversalOptions face, exact;
  face.accuracy.epsilon_mm = eps;
  exact = face;
  exact.exact = true;
  const Traverser tf(g, face), te(g, exact);
  for (const Ray& ray : rays_for(g)) {
    const std::vector<Segment> segs = segments(g, ray);
    const Segment* first_root = nullptr;
    const Segment* first_change = nullptr;
    for (const Segment& s : segs) {
      if (!first_root && !s.roots.empty()) first_root = &s;
      if (!first_change && ((s.g0 < 0 && s.g1 > 0) || (s.g0 > 0 && s.g1 < 0))) first_change = &s;
    }
    Hit hf, he;
    const bool got_f = tf.first_hit(ray, kIso, shell, &hf, nullptr);
    const bool got_e = te.first_hit(ray, kIso, shell, &he, nullptr);
    // Exact mode: the first root of all, within epsilon.
    ASSERT_EQ(got_e, first_root != nullptr);
    if (first_root) {
      ++tally->rays_with_roots;
      EXPECT_LE(std::abs(he.t - first_root->roots.front()), eps);
    }
    // Face sampling: the first cell whose face samples differ in sign.
    ASSERT_EQ(got_f, first_change != nullptr);
    if (first_change) {
      EXPECT_GE(hf.t, first_change->t0 - 1e-12);
      EXPECT_LE(hf.t, first_change->t1 + 1e-12);
      EXPECT_LE(nearest_root(*first_change, hf.t), eps);
    }
    // Every root before it lies in a cell whose face samples agree in
    // sign: an even number of roots the face samples cannot see.
    for (const Segment& s : segs) {
      if (&s == first_change) break;
      if (!s.roots.empty()) {
        EXPECT_GT(s.g0 * s.g1, 0);
        EXPECT_EQ(s.roots.size() % 2, 0u);
        ++tally->face_limit;
      }
    }
  }
}

TEST(CubicRoots, WithinEpsilonOfTheExactRoot) {
  for (std::uint32_t seed : {1u, 2u, 3u}) {
    const Grid g = random_grid(seed);
    Tally tally;
    for (double eps : {1e-2, 1e-3, 1e-6}) check(g, eps, nullptr, &tally);
    EXPECT_GT(tally.rays_with_roots, 1000);
  }
}

TEST(CubicRoots, ExactModeFindsWhatFaceSamplingMisses) {
  // Over these rays the face-sampling limit occurs; exact mode still gets
  // the first root on every one of them (checked in check()).
  Tally tally;
  for (std::uint32_t seed : {4u, 5u, 6u, 7u}) check(random_grid(seed), 1e-4, nullptr, &tally);
  EXPECT_GT(tally.face_limit, 0);
}

TEST(CubicRoots, SameHitsWithTheShell) {
  // The shell only skips cells with no sign change inside.
  const auto filter = make_filter(FilterSpec{});
  for (std::uint32_t seed : {8u, 9u}) {
    const Grid g = random_grid(seed);
    const Shell shell = Shell::build(g, *filter, {kIso});
    Tally tally;
    check(g, 1e-4, &shell, &tally);
    EXPECT_GT(tally.rays_with_roots, 1000);
  }
}

TEST(CubicRoots, BisectionCountBound) {
  // n bisections: |t - root| <= cell segment / 2^n (eq. 7.5).
  const Grid g = random_grid(11);
  for (int n : {0, 1, 3, 8}) {
    TraversalOptions opt;
    opt.accuracy.bisections = n;
    const Traverser trav(g, opt);
    int checked = 0;
    for (const Ray& ray : rays_for(g)) {
      Hit hit;
      RayCounters counters;
      if (!trav.first_hit(ray, kIso, nullptr, &hit, &counters)) continue;
      for (const Segment& s : segments(g, ray)) {
        if (hit.t < s.t0 || hit.t > s.t1 || s.g0 * s.g1 >= 0) continue;
        EXPECT_LE(nearest_root(s, hit.t), (s.t1 - s.t0) / std::ldexp(1.0, n) + 1e-12);
        EXPECT_LE(counters.bisections, n);
        ++checked;
        break;
      }
    }
    EXPECT_GT(checked, 1000);
  }
}

TEST(CubicRoots, AMidpointOnTheIsoEndsTheBisectionAtItsLevel) {
  // F = 100 x along a ray down x through one cell, entering at t = 2 and
  // leaving at t = 3: the iso-value 100 m / 2^k is met exactly by the
  // level-k midpoint 2 + m / 2^k (all exact in binary), so the bisection
  // stops there after k levels, whichever level of a two-level step it is.
  const Grid g = test::grid_of(2, 2, 2, [](int i, int, int) { return 100.0 * i; });
  const Ray ray{{-2, 0.5, 0.5}, {1, 0, 0}};
  struct Case {
    double iso;
    int level;
  };
  for (const Case c : {Case{50, 1}, Case{25, 2}, Case{75, 2}, Case{12.5, 3}, Case{37.5, 3}, Case{62.5, 3},
                       Case{87.5, 3}, Case{6.25, 4}, Case{93.75, 4}, Case{100.0 * 11 / 32, 5}}) {
    for (const bool fixed : {false, true}) {
      TraversalOptions opt;
      if (fixed) opt.accuracy.bisections = 8;
      else opt.accuracy.epsilon_mm = 0.001;
      const Traverser trav(g, opt);
      Hit hit;
      RayCounters counters;
      ASSERT_TRUE(trav.first_hit(ray, static_cast<float>(c.iso), nullptr, &hit, &counters)) << c.iso;
      EXPECT_EQ(hit.t, 2 + c.iso / 100) << c.iso;
      EXPECT_EQ(counters.bisections, c.level) << c.iso << (fixed ? " fixed" : " epsilon");
    }
  }
  // Off the midpoints: the count the stop rule gives (eq. 7.5), odd and even.
  for (const int n : {1, 2, 3, 4, 5}) {
    TraversalOptions opt;
    opt.accuracy.bisections = n;
    const Traverser trav(g, opt);
    Hit hit;
    RayCounters counters;
    ASSERT_TRUE(trav.first_hit(ray, 30.1f, nullptr, &hit, &counters));
    EXPECT_EQ(counters.bisections, n);
    EXPECT_NEAR(hit.t, 2 + static_cast<double>(30.1f) / 100, 1e-12);
  }
}

}  // namespace
}  // namespace isocast
