// Field: the filter applied to grid samples in index space, clamp to edge.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "render/field.h"
#include "render/filter.h"
#include "tests/render_filters/filter_list.h"

namespace isocast {
namespace {

using testing::all_filters;

Grid random_grid(int nx, int ny, int nz, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-100, 100);
  std::vector<float> v(static_cast<std::size_t>(nx) * ny * nz);
  for (auto& x : v) x = u(rng);
  return Grid::make(nx, ny, nz, std::move(v));
}

template <class F>
Grid function_grid(int nx, int ny, int nz, F&& f) {
  std::vector<float> v;
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) v.push_back(static_cast<float>(f(i, j, k)));
  return Grid::make(nx, ny, nz, std::move(v));
}

// The same grid with `pad` edge-replicated samples on every side.
Grid padded(const Grid& g, int pad) {
  return function_grid(g.nx + 2 * pad, g.ny + 2 * pad, g.nz + 2 * pad,
                       [&](int i, int j, int k) { return g.at_clamped(i - pad, j - pad, k - pad); });
}

// A filter that behaves as `inner` but is not recognised as trilinear, so
// Field takes its general path.
class Renamed : public Filter {
 public:
  explicit Renamed(const Filter& inner) : inner_(inner) {}
  std::string name() const override { return "renamed-" + inner_.name(); }
  double radius() const override { return inner_.radius(); }
  int taps() const override { return inner_.taps(); }
  double eval(double x) const override { return inner_.eval(x); }
  double derivative(double x) const override { return inner_.derivative(x); }
  FilterConditions conditions() const override { return inner_.conditions(); }
  double lebesgue_constant() const override { return inner_.lebesgue_constant(); }

 private:
  const Filter& inner_;
};

TEST(Field, ReproducesLinesIn3DExactlyWhenClaimed) {
  // An integer-coefficient linear function is stored exactly in float.
  const Grid g = function_grid(12, 11, 10, [](int i, int j, int k) { return 3 + 2 * i - 5 * j + 7 * k; });
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(2.0, 7.0);  // the support stays inside the grid
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const Field field(g, *h);
    double worst = 0;
    for (int s = 0; s < 300; ++s) {
      const Vec3 p{u(rng), u(rng), u(rng)};
      worst = std::max(worst, std::abs(field.value(p) - (3 + 2 * p.x - 5 * p.y + 7 * p.z)));
    }
    if (h->conditions().reproduces_lines)
      EXPECT_LT(worst, 1e-9);
    else
      EXPECT_GT(worst, 1e-2);  // e.g. cubic B = C = 0
  }
}

TEST(Field, DerivativeMatchesFiniteDifferences) {
  const Grid g = random_grid(9, 8, 7, 5);
  std::mt19937 rng(13);
  std::uniform_int_distribution<int> cell(0, 5);
  std::uniform_real_distribution<double> frac(0.05, 0.95);  // off cell faces (trilinear's kinks)
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const Field field(g, *h);
    for (int s = 0; s < 300; ++s) {
      const Vec3 p{cell(rng) + frac(rng), cell(rng) + frac(rng), cell(rng) + frac(rng)};
      // Quadratic-support filters have breakpoints at half samples too.
      if (h->radius() == 1.5) {
        bool near_half = false;
        for (int a = 0; a < 3; ++a) near_half |= std::abs(p[a] - std::floor(p[a]) - 0.5) < 1e-3;
        if (near_half) continue;
      }
      const Vec3 d = field.derivative(p);
      const double e = 1e-6;
      for (int a = 0; a < 3; ++a) {
        Vec3 lo = p, hi = p;
        lo[a] -= e;
        hi[a] += e;
        const double fd = (field.value(hi) - field.value(lo)) / (2 * e);
        EXPECT_NEAR(d[a], fd, 1e-5 * (1 + std::abs(fd))) << "axis " << a;
      }
      Vec3 d2;
      EXPECT_DOUBLE_EQ(field.value_and_derivative(p, &d2), field.value(p));
      EXPECT_EQ(d2, d);
    }
  }
}

TEST(Field, InterpolatesSamplesWhenClaimed) {
  const Grid g = random_grid(7, 6, 5, 17);
  for (const auto& h : all_filters()) {
    if (!h->conditions().interpolating) continue;
    SCOPED_TRACE(h->name());
    const Field field(g, *h);
    for (int k = 0; k < g.nz; ++k)
      for (int j = 0; j < g.ny; ++j)
        for (int i = 0; i < g.nx; ++i) EXPECT_NEAR(field.value({double(i), double(j), double(k)}), g.at(i, j, k), 1e-11);
  }
}

TEST(Field, ApproximatingFiltersBlurADelta) {
  // One sample of 64 among zeros: quadratic B-spline gives (3/4)^3 64 = 27 at
  // the sample (eq. 2.4); the cubic B-spline (2/3)^3 64 (eq. 2.7).
  std::vector<float> v(7 * 7 * 7, 0.f);
  v[3 + 7 * (3 + 7 * 3)] = 64;
  const Grid g = Grid::make(7, 7, 7, v);
  EXPECT_NEAR(Field(g, *make_filter("quadratic-bspline")).value({3, 3, 3}), 27.0, 1e-12);
  EXPECT_NEAR(Field(g, *make_filter("cubic-bspline")).value({3, 3, 3}), 64.0 * 8 / 27, 1e-12);
  EXPECT_NEAR(Field(g, *make_filter("quadratic-bspline")).value({4, 3, 3}), 64.0 * 9 / 128, 1e-12);
}

TEST(Field, ClampToEdgeEqualsAnExplicitlyPaddedGrid) {
  const Grid g = random_grid(5, 4, 6, 23);
  const int pad = 3;
  const Grid big = padded(g, pad);
  std::mt19937 rng(29);
  std::uniform_real_distribution<double> ux(-1.5, g.nx + 0.5), uy(-1.5, g.ny + 0.5), uz(-1.5, g.nz + 0.5);
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const Field field(g, *h), field_big(big, *h);
    for (int s = 0; s < 300; ++s) {
      const Vec3 p{ux(rng), uy(rng), uz(rng)};
      const Vec3 q = p + Vec3{pad, pad, pad};
      EXPECT_NEAR(field.value(p), field_big.value(q), 1e-9);
      const Vec3 d = field.derivative(p), e = field_big.derivative(q);
      for (int a = 0; a < 3; ++a) EXPECT_NEAR(d[a], e[a], 1e-9);
    }
    // Far outside, or NaN: the edge value, no crash.
    EXPECT_NEAR(field.value({-1e30, 0, 0}), field_big.value({0, pad, pad}), 1e-9);
    EXPECT_TRUE(std::isfinite(field.value({NAN, 1e300, -INFINITY})));
  }
}

TEST(Field, TrilinearFastPathEqualsGeneralPath) {
  const Grid g = random_grid(6, 7, 5, 31);
  const auto tri = make_filter("trilinear");
  const Renamed general(*tri);
  const Field fast(g, *tri), slow(g, general);
  std::mt19937 rng(37);
  std::uniform_real_distribution<double> u(-1, 7);
  for (int s = 0; s < 2000; ++s) {
    // Half of the points on cell faces, where the derivative is right-sided.
    Vec3 p{u(rng), u(rng), u(rng)};
    if (s % 2) p.y = std::round(p.y);
    EXPECT_NEAR(fast.value(p), slow.value(p), 1e-10);
    const Vec3 a = fast.derivative(p), b = slow.derivative(p);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(a[c], b[c], 1e-10);
  }
}

TEST(Field, TrilinearKnownValues) {
  // One cell, corners = i + 2 j + 4 k: trilinear is exact, gradient (1, 2, 4).
  const Grid g = function_grid(2, 2, 2, [](int i, int j, int k) { return i + 2 * j + 4 * k; });
  const Field f(g, *make_filter("trilinear"));
  EXPECT_DOUBLE_EQ(f.value({0.25, 0.5, 0.75}), 0.25 + 1 + 3);
  EXPECT_EQ(f.derivative({0.25, 0.5, 0.75}), (Vec3{1, 2, 4}));
  // On the upper face the right-sided derivative of the clamped field is 0.
  EXPECT_EQ(f.derivative({1, 0.5, 0.5}).x, 0.0);
  EXPECT_EQ(f.derivative({0, 0.5, 0.5}).x, 1.0);
}

TEST(Field, DegenerateGrids) {
  // One sample: F is that sample everywhere, its derivative zero.
  const Grid one = Grid::make(1, 1, 1, {5.f});
  for (const auto& h : all_filters()) {
    const Field f(one, *h);
    EXPECT_NEAR(f.value({0.3, -2, 7}), 5.0, 1e-12) << h->name();
    const Vec3 d = f.derivative({0.3, -2, 7});
    EXPECT_NEAR(std::abs(d.x) + std::abs(d.y) + std::abs(d.z), 0.0, 1e-12) << h->name();
  }
}

}  // namespace
}  // namespace isocast
