// Volume gradients (Bosma 2000, ch. 2.4) on closed-form fields. Fields
// have integer coefficients so float samples hold them exactly.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <stdexcept>
#include <vector>

#include "render/field.h"
#include "render/gradient.h"
#include "tests/render_filters/filter_list.h"

namespace isocast {
namespace {

using testing::all_filters;

template <class F>
Grid function_grid(int n, F&& f) {
  std::vector<float> v;
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) v.push_back(static_cast<float>(f(i, j, k)));
  return Grid::make(n, n, n, std::move(v));
}

constexpr GradientKind kVolumeKinds[] = {GradientKind::Central, GradientKind::Intermediate, GradientKind::Congruent};

// Points whose support (and the differences' neighbours) is inside an n = 14 grid.
std::vector<Vec3> interior_points(unsigned seed, int count) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(3.0, 9.0);
  std::vector<Vec3> p;
  for (int s = 0; s < count; ++s) p.push_back({u(rng), u(rng), u(rng)});
  return p;
}

double frac(double x) { return x - std::floor(x); }

TEST(Gradient, LinearFieldIsExactForEveryKind) {
  const Grid g = function_grid(14, [](int i, int j, int k) { return 5 + 3 * i - 2 * j + 4 * k; });
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    for (const Vec3& p : interior_points(1, 100))
      for (GradientKind kind : kVolumeKinds) {
        // Differences of a line are constant: exact for any partition of
        // unity; the congruent gradient needs line reproduction.
        if (kind == GradientKind::Congruent && !h->conditions().reproduces_lines) continue;
        const Vec3 d = volume_gradient(g, *h, kind, p);
        EXPECT_NEAR(d.x, 3, 1e-9) << to_string(kind);
        EXPECT_NEAR(d.y, -2, 1e-9) << to_string(kind);
        EXPECT_NEAR(d.z, 4, 1e-9) << to_string(kind);
      }
  }
}

// f = x^2 + 2 y^2 - z^2 + x y: the truncation terms of eq. 2.11 and 2.12
// are h^2 f'''/6 and h^2 f'''/24, zero here, and the differences are linear,
// so central and intermediate are exact with any line-reproducing filter.
// The congruent gradient of trilinear is the cell's secant: along x,
// 2 floor(x) + 1 + y_lerp, i.e. an error of 1 - 2 frac(x) (and likewise).
TEST(Gradient, QuadraticFieldTruncationTerms) {
  auto f = [](double x, double y, double z) { return x * x + 2 * y * y - z * z + x * y; };
  const Grid g = function_grid(14, [&](int i, int j, int k) { return f(i, j, k); });
  for (const auto& h : all_filters()) {
    if (!h->conditions().reproduces_lines) continue;
    SCOPED_TRACE(h->name());
    for (const Vec3& p : interior_points(2, 100)) {
      const Vec3 exact{2 * p.x + p.y, 4 * p.y + p.x, -2 * p.z};
      for (GradientKind kind : {GradientKind::Central, GradientKind::Intermediate}) {
        const Vec3 d = volume_gradient(g, *h, kind, p);
        for (int a = 0; a < 3; ++a) EXPECT_NEAR(d[a], exact[a], 1e-9) << to_string(kind) << " axis " << a;
      }
    }
  }
  const auto tri = make_filter("trilinear");
  for (const Vec3& p : interior_points(3, 100)) {
    const Vec3 d = volume_gradient(g, *tri, GradientKind::Congruent, p);
    EXPECT_NEAR(d.x, 2 * p.x + p.y + (1 - 2 * frac(p.x)), 1e-9);
    EXPECT_NEAR(d.y, 4 * p.y + p.x + 2 * (1 - 2 * frac(p.y)), 1e-9);
    EXPECT_NEAR(d.z, -2 * p.z - (1 - 2 * frac(p.z)), 1e-9);
  }
}

// f = x^3 + 2 y^3 + z^3 (f''' = 6, 12, 6): at the samples the central
// difference errs by h^2 f'''/6 (1, 2, 1); at the staggered points the
// intermediate difference by h^2 f'''/24 (1/4, 1/2, 1/4). Trilinear adds
// its own interpolation error of 3 x^2 between nodes, 3 t (1 - t).
TEST(Gradient, CubicFieldTruncationTerms) {
  const Grid g = function_grid(14, [](int i, int j, int k) { return i * i * i + 2 * j * j * j + k * k * k; });
  const double scale[3] = {1, 2, 1};
  // Interpolating filters at the nodes: exactly the truncation terms.
  for (const auto& h : all_filters()) {
    if (!h->conditions().interpolating) continue;
    SCOPED_TRACE(h->name());
    for (int n = 3; n <= 9; ++n) {
      const Vec3 c = volume_gradient(g, *h, GradientKind::Central, {double(n), 5.0, double(n)});
      const Vec3 m = volume_gradient(g, *h, GradientKind::Intermediate, {n + 0.5, 5.5, n + 0.5});
      const double at_n[3] = {double(n), 5.0, double(n)}, at_m[3] = {n + 0.5, 5.5, n + 0.5};
      for (int a = 0; a < 3; ++a) {
        EXPECT_NEAR(c[a], scale[a] * (3 * at_n[a] * at_n[a] + 1), 1e-9);
        EXPECT_NEAR(m[a], scale[a] * (3 * at_m[a] * at_m[a] + 0.25), 1e-9);
      }
    }
  }
  // Trilinear anywhere: truncation term plus 3 t (1 - t) per unit of f'''/6.
  const auto tri = make_filter("trilinear");
  for (const Vec3& p : interior_points(4, 200)) {
    const Vec3 c = volume_gradient(g, *tri, GradientKind::Central, p);
    const Vec3 m = volume_gradient(g, *tri, GradientKind::Intermediate, p);
    for (int a = 0; a < 3; ++a) {
      const double t = frac(p[a]), s = frac(p[a] - 0.5);
      EXPECT_NEAR(c[a], scale[a] * (3 * p[a] * p[a] + 1 + 3 * t * (1 - t)), 1e-9);
      EXPECT_NEAR(m[a], scale[a] * (3 * p[a] * p[a] + 0.25 + 3 * s * (1 - s)), 1e-9);
    }
  }
}

TEST(Gradient, CongruentIsFieldDerivative) {
  const Grid g = function_grid(8, [](int i, int j, int k) { return (i * 7 + j * 13 + k * 5) % 11; });
  for (const auto& h : all_filters()) {
    const Field field(g, *h);
    for (const Vec3& p : {Vec3{1.2, 3.4, 5.6}, Vec3{0, 7, 3.5}, Vec3{6.99, 0.01, 2}})
      EXPECT_EQ(volume_gradient(g, *h, GradientKind::Congruent, p), field.derivative(p)) << h->name();
  }
}

TEST(Gradient, IntermediateClampsItsStaggeredGrid) {
  // A line along x: near the edges the staggered grid repeats its edge
  // difference, so the intermediate gradient stays exact up to the faces.
  const Grid g = function_grid(5, [](int i, int, int) { return 3 * i; });
  const auto tri = make_filter("trilinear");
  for (double x : {0.0, 0.2, 3.9, 4.0})
    EXPECT_NEAR(volume_gradient(g, *tri, GradientKind::Intermediate, {x, 2, 2}).x, 3.0, 1e-12);
  // Central repeats the edge sample: (D[1] - D[0]) / 2 at sample 0.
  EXPECT_NEAR(volume_gradient(g, *tri, GradientKind::Central, {0, 2, 2}).x, 1.5, 1e-12);
  // One sample along an axis: no difference, zero gradient.
  const Grid flat = Grid::make(1, 1, 1, {2.f});
  for (GradientKind kind : kVolumeKinds) EXPECT_EQ(volume_gradient(flat, *tri, kind, {0, 0, 0}), Vec3{});
}

// The layer renderer's written-out trilinear central gradient equals the
// general one bit for bit: random samples (with NaN), points inside, on
// sample planes, at the edges, past them, far out and non-finite.
TEST(Gradient, TrilinearCentralFastPathIsBitIdentical) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> value(-1000, 1000);
  for (const auto& dims : {std::array<int, 3>{7, 5, 6}, std::array<int, 3>{2, 2, 2}, std::array<int, 3>{1, 4, 3}}) {
    std::vector<float> v(static_cast<std::size_t>(dims[0]) * dims[1] * dims[2]);
    for (float& x : v) x = value(rng);
    v[v.size() / 2] = std::nanf("");
    const Grid g = Grid::make(dims[0], dims[1], dims[2], std::move(v));
    const auto linear = make_filter("trilinear");
    std::uniform_real_distribution<double> coord(-1.5, 8.5);
    std::vector<Vec3> points;
    for (int s = 0; s < 2000; ++s) points.push_back({coord(rng), coord(rng), coord(rng)});
    for (int s = 0; s < 200; ++s)  // on sample planes and cell faces
      points.push_back({std::floor(coord(rng)), coord(rng), std::floor(coord(rng))});
    const double inf = std::numeric_limits<double>::infinity();
    points.push_back({0, 0, 0});
    points.push_back({dims[0] - 1.0, dims[1] - 1.0, dims[2] - 1.0});
    points.push_back({std::nextafter(1.0, 0.0), 1e-300, -0.0});
    points.push_back({1e9, -1e9, 3});
    points.push_back({inf, -inf, std::nan("")});
    int same = 0;
    for (const Vec3& p : points) {
      Vec3 a = volume_gradient(g, *linear, GradientKind::Central, p);
      Vec3 b = central_gradient_trilinear(g, p);
      for (int c = 0; c < 3; ++c) {
        ASSERT_EQ(std::memcmp(&a[c], &b[c], sizeof(double)), 0)
            << "at " << p.x << " " << p.y << " " << p.z << " component " << c << ": " << a[c] << " vs " << b[c];
        ++same;
      }
    }
    EXPECT_EQ(same, 3 * static_cast<int>(points.size()));
  }
  EXPECT_THROW(central_gradient_trilinear(Grid{}, {0, 0, 0}), std::invalid_argument);
}

// The written-out gradient's inside path (every tap and neighbour in the
// grid: each of its 32 samples read once) equals the general formula bit
// for bit on int16 and float grids: random points, points on sample
// planes (cell faces, where a weight is 0 or 1), and points just inside,
// on and just past the edge of the region where no index is clamped
// (floor(x) = 1 and n - 3, then 0 and n - 2), with the grid border itself.
TEST(Gradient, TrilinearCentralInsidePathIsBitIdentical) {
  std::mt19937 rng(11);
  const int nx = 9, ny = 8, nz = 10;
  const std::size_t n = static_cast<std::size_t>(nx) * ny * nz;
  std::uniform_int_distribution<int> hu(-1024, 3071);
  std::vector<std::int16_t> v16(n);
  std::vector<float> vf(n);
  for (std::size_t i = 0; i < n; ++i) {
    v16[i] = static_cast<std::int16_t>(hu(rng));
    vf[i] = static_cast<float>(v16[i]) * 0.37f + 0.001f * static_cast<float>(i);
  }
  const Grid grids[] = {Grid::make_int16(nx, ny, nz, v16), Grid::make(nx, ny, nz, vf)};
  const auto linear = make_filter("trilinear");
  const int size[3] = {nx, ny, nz};
  std::uniform_real_distribution<double> unit(0, 1);
  std::vector<Vec3> points;
  for (int s = 0; s < 3000; ++s) points.push_back({unit(rng) * (nx - 1), unit(rng) * (ny - 1), unit(rng) * (nz - 1)});
  // Per axis: one of the edges of the unclamped region, a sample plane, or random.
  for (int s = 0; s < 3000; ++s) {
    Vec3 p;
    for (int a = 0; a < 3; ++a) {
      const double edges[] = {1, 2, size[a] - 3.0, size[a] - 2.0, 0, size[a] - 1.0};
      const int pick = static_cast<int>(unit(rng) * 9);
      double x = unit(rng) * (size[a] - 1);
      if (pick < 6) x = edges[pick] + (unit(rng) < 0.5 ? 0 : (unit(rng) < 0.5 ? 1e-9 : -1e-9));
      else if (pick < 8) x = std::floor(x);
      p[a] = x;
    }
    points.push_back(p);
  }
  int inside = 0;
  for (const Vec3& p : points) {
    bool in = true;
    for (int a = 0; a < 3; ++a) in = in && std::floor(p[a]) >= 1 && std::floor(p[a]) <= size[a] - 3;
    inside += in;
  }
  ASSERT_GT(inside, 1500);  // the inside path is taken often
  ASSERT_LT(inside, static_cast<int>(points.size()) - 1500);  // and the clamped one too
  for (const Grid& g : grids)
    for (const Vec3& p : points) {
      Vec3 a = volume_gradient(g, *linear, GradientKind::Central, p);
      Vec3 b = central_gradient_trilinear(g, p);
      for (int c = 0; c < 3; ++c)
        ASSERT_EQ(std::memcmp(&a[c], &b[c], sizeof(double)), 0)
            << "at " << p.x << " " << p.y << " " << p.z << " component " << c << ": " << a[c] << " vs " << b[c];
    }
}

TEST(Gradient, ParseAndSurface) {
  for (GradientKind kind : {GradientKind::Central, GradientKind::Intermediate, GradientKind::Congruent,
                            GradientKind::Surface})
    EXPECT_EQ(parse_gradient(to_string(kind)), kind);
  try {
    parse_gradient("sobel");
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("sobel"), std::string::npos);
  }
  const Grid g = Grid::make(2, 2, 2, std::vector<float>(8, 1.f));
  EXPECT_THROW(volume_gradient(g, *make_filter("trilinear"), GradientKind::Surface, {0.5, 0.5, 0.5}),
               std::invalid_argument);
}

}  // namespace
}  // namespace isocast
