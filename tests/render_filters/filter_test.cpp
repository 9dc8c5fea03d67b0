// Kernel-level tests of every reconstruction filter (Bosma 2000, ch. 2.3):
// each of the six conditions is measured numerically and must equal the
// filter's claim, both ways.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>

#include "render/filter.h"
#include "tests/render_filters/filter_list.h"

namespace isocast {
namespace {

using testing::all_filters;

// Grid of x = m / 64 over [-r - 1, r + 1]: hits every breakpoint (multiples of 1/2).
template <class F>
bool all_points(const Filter& h, F&& pred) {
  const int lim = static_cast<int>(std::ceil(h.radius() + 1) * 64);
  for (int m = -lim; m <= lim; ++m)
    if (!pred(m / 64.0)) return false;
  return true;
}

// Condition 1/2: no jump of h (or h') across any point: |g(x+d) - g(x-d)|
// stays O(d) (a jump is O(1)).
bool measured_continuous(const Filter& h, bool derivative) {
  const double d = 1e-7;
  return all_points(h, [&](double x) {
    const double a = derivative ? h.derivative(x - d) : h.eval(x - d);
    const double b = derivative ? h.derivative(x + d) : h.eval(x + d);
    return std::abs(a - b) < 1e-4;
  });
}

bool measured_symmetric(const Filter& h) {
  return all_points(h, [&](double x) { return h.eval(x) == h.eval(-x); });
}

bool measured_interpolating(const Filter& h) {
  if (std::abs(h.eval(0) - 1) > 1e-12) return false;
  for (int n = 1; n <= 3; ++n)
    if (std::abs(h.eval(n)) > 1e-12 || std::abs(h.eval(-n)) > 1e-12) return false;
  return true;
}

// Condition 5/6: sum_n n^p h(f - n) equals f^p (p = 0: constants, p = 1: lines).
bool measured_reproduces(const Filter& h, int power) {
  for (int s = 0; s <= 256; ++s) {
    const double f = s / 256.0;
    double sum = 0;
    for (int n = -4; n <= 4; ++n) sum += std::pow(n, power) * h.eval(f - n);
    if (std::abs(sum - std::pow(f, power)) > 1e-12) return false;
  }
  return true;
}

TEST(Filter, ClaimedConditionsAreTheMeasuredOnes) {
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    const FilterConditions c = h->conditions();
    EXPECT_EQ(c.continuous, measured_continuous(*h, false));
    EXPECT_EQ(c.continuous_derivative, measured_continuous(*h, true));
    EXPECT_EQ(c.symmetric, measured_symmetric(*h));
    EXPECT_EQ(c.interpolating, measured_interpolating(*h));
    EXPECT_EQ(c.reproduces_constants, measured_reproduces(*h, 0));
    EXPECT_EQ(c.reproduces_lines, measured_reproduces(*h, 1));
  }
}

// The thesis' statements, as claims: catches a measurement that always agrees.
TEST(Filter, KnownConditionsFromTheThesis) {
  EXPECT_FALSE(make_filter("trilinear")->conditions().continuous_derivative);
  EXPECT_FALSE(make_filter("quadratic-bspline")->conditions().interpolating);
  EXPECT_FALSE(make_filter("cubic-bspline")->conditions().interpolating);
  EXPECT_TRUE(make_filter("catmull-rom")->conditions().interpolating);
  EXPECT_TRUE(make_filter("catmull-rom")->conditions().reproduces_lines);
  EXPECT_TRUE(make_filter("mitchell")->conditions().reproduces_lines);
  EXPECT_FALSE(make_filter(FilterSpec{"cubic", 0.0, 0.0, {}})->conditions().reproduces_lines);
  EXPECT_TRUE(make_filter(FilterSpec{"cubic", 0.0, 0.0, {}})->conditions().interpolating);
  EXPECT_TRUE(make_filter("quartic3")->conditions().interpolating);
  EXPECT_TRUE(make_filter(FilterSpec{"quartic", {}, {}, 3.0})->conditions().reproduces_lines);
}

// A deliberately bad kernel (0.9 for |x| < 3/4) fails every measured
// condition but symmetry: the measurements can say "no".
class BoxFilter : public Filter {
 public:
  std::string name() const override { return "box"; }
  double radius() const override { return 0.75; }
  int taps() const override { return 2; }
  double eval(double x) const override { return std::abs(x) < 0.75 ? 0.9 : 0.0; }
  double derivative(double) const override { return 0.0; }
  FilterConditions conditions() const override { return {}; }
  double lebesgue_constant() const override { return 2; }
};

TEST(Filter, MeasurementsDetectFalseClaims) {
  const BoxFilter box;
  EXPECT_FALSE(measured_continuous(box, false));
  EXPECT_FALSE(measured_interpolating(box));
  EXPECT_FALSE(measured_reproduces(box, 0));
  EXPECT_FALSE(measured_reproduces(box, 1));
  EXPECT_TRUE(measured_symmetric(box));
  EXPECT_FALSE(measured_continuous(*make_filter("trilinear"), true));
}

TEST(Filter, PartitionOfUnityThroughWeights) {
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    for (int s = 0; s < 200; ++s) {
      const double f = s / 200.0;
      double w[Filter::kMaxTaps], dw[Filter::kMaxTaps], sum = 0, dsum = 0;
      h->weights(f, w, dw);
      for (int t = 0; t < h->taps(); ++t) {
        sum += w[t];
        dsum += dw[t];
      }
      EXPECT_NEAR(sum, 1.0, 1e-12);
      EXPECT_NEAR(dsum, 0.0, 1e-12);
    }
  }
}

TEST(Filter, ZeroPastRadiusAndTapsCoverTheSupport) {
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    EXPECT_LE(h->radius(), h->taps() / 2.0);
    for (double x = h->radius(); x < h->radius() + 3; x += 1.0 / 128) {
      EXPECT_EQ(h->eval(x), 0.0);
      EXPECT_EQ(h->eval(-x), 0.0);
      EXPECT_EQ(h->derivative(x), 0.0);
    }
    // Just inside the radius the kernel is not identically zero (radius is tight).
    double inside = 0;
    for (double x = h->radius() - 0.25; x < h->radius(); x += 1.0 / 64) inside += std::abs(h->eval(x));
    EXPECT_GT(inside, 0.0);
  }
}

TEST(Filter, DerivativeMatchesFiniteDifferences) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-2.2, 2.2);
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    for (int s = 0; s < 2000; ++s) {
      const double x = u(rng);
      // Stay off the breakpoints (multiples of 1/2), where h' may jump.
      if (std::abs(2 * x - std::round(2 * x)) < 1e-3) continue;
      const double d = 1e-6;
      const double fd = (h->eval(x + d) - h->eval(x - d)) / (2 * d);
      EXPECT_NEAR(h->derivative(x), fd, 1e-6) << "x = " << x;
    }
  }
}

TEST(Filter, KernelValuesFromTheThesis) {
  // eq. 2.4: 3/4 at a sample, 1/8 at each neighbour.
  const auto q = make_filter("quadratic-bspline");
  EXPECT_DOUBLE_EQ(q->eval(0), 0.75);
  EXPECT_DOUBLE_EQ(q->eval(1), 0.125);
  // eq. 2.7: the cubic B-spline is 2/3 at 0, 1/6 at +-1.
  const auto b = make_filter("cubic-bspline");
  EXPECT_DOUBLE_EQ(b->eval(0), 2.0 / 3);
  EXPECT_DOUBLE_EQ(b->eval(1), 1.0 / 6);
  // Catmull-Rom (eq. 2.8) at 1/2 and 3/2: 9/16 and -1/16.
  const auto cr = make_filter("catmull-rom");
  EXPECT_DOUBLE_EQ(cr->eval(0.5), 9.0 / 16);
  EXPECT_DOUBLE_EQ(cr->eval(1.5), -1.0 / 16);
  // eq. 2.9: quartic(a) = Catmull-Rom + a x^2 (1-x)^2 inside, - a (x-1)^2 (x-2)^2 outside.
  const auto qa = make_filter(FilterSpec{"quartic", {}, {}, 0.7});
  for (double x : {0.1, 0.3, 0.77, 1.2, 1.6, 1.95})
    EXPECT_NEAR(qa->eval(x),
                cr->eval(x) + (x < 1 ? 0.7 * x * x * (1 - x) * (1 - x) : -0.7 * (x - 1) * (x - 1) * (x - 2) * (x - 2)),
                1e-14);
  // "cubic" (0, 1/2) is Catmull-Rom.
  const auto c = make_filter(FilterSpec{"cubic", 0.0, 0.5, {}});
  for (double x = -2; x <= 2; x += 0.01) EXPECT_DOUBLE_EQ(c->eval(x), cr->eval(x));
}

TEST(Filter, LebesgueConstant) {
  // Non-negative kernels with a partition of unity: exactly 1.
  for (const char* n : {"trilinear", "quadratic-bspline", "cubic-bspline"})
    EXPECT_EQ(make_filter(n)->lebesgue_constant(), 1.0) << n;
  // Catmull-Rom: the maximum of sum |h| is 5/4, at f = 1/2 (2 * 9/16 + 2 * 1/16).
  const double cr = make_filter("catmull-rom")->lebesgue_constant();
  EXPECT_GE(cr, 1.25);
  EXPECT_LT(cr, 1.25 + 1e-3);
  // Kept per kernel (filter.cpp samples each kernel once per process), not
  // per filter object or tap count: in any order, the same kernel gives the
  // same constant and another kernel of four taps its own.
  const double mitchell = make_filter(FilterSpec{"cubic", 1.0 / 3, 1.0 / 3, {}})->lebesgue_constant();
  EXPECT_GT(mitchell, 1.0);
  EXPECT_LT(mitchell, cr);
  for (int round = 0; round < 2; ++round) {
    EXPECT_EQ(make_filter("cubic-bspline")->lebesgue_constant(), 1.0);
    EXPECT_EQ(make_filter("catmull-rom")->lebesgue_constant(), cr);
    EXPECT_EQ(make_filter(FilterSpec{"cubic", 1.0 / 3, 1.0 / 3, {}})->lebesgue_constant(), mitchell);
  }
  // Never below sum |h(x - n)| at any position.
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  for (const auto& h : all_filters()) {
    SCOPED_TRACE(h->name());
    for (int s = 0; s < 20000; ++s) {
      const double f = u(rng);
      double sum = 0;
      for (int n = -3; n <= 3; ++n) sum += std::abs(h->eval(f - n));
      ASSERT_LE(sum, h->lebesgue_constant() * (1 + 1e-14)) << "f = " << f;  // rounding of the sum
    }
  }
}

TEST(Filter, FactoryRejectsUnknownNamesAndParameters) {
  auto message = [](const FilterSpec& s) {
    try {
      make_filter(s);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message(FilterSpec{"lanczos", {}, {}, {}}).find("lanczos"), std::string::npos);
  EXPECT_NE(message(FilterSpec{"trilinear", 0.5, {}, {}}).find("\"B\""), std::string::npos);
  EXPECT_NE(message(FilterSpec{"catmull-rom", {}, 0.5, {}}).find("\"C\""), std::string::npos);
  EXPECT_NE(message(FilterSpec{"mitchell", {}, {}, 0.1}).find("\"a\""), std::string::npos);
  EXPECT_NE(message(FilterSpec{"quartic", 1.0, {}, 0.1}).find("\"B\""), std::string::npos);
  EXPECT_NE(message(FilterSpec{"quartic", {}, {}, INFINITY}).find("finite"), std::string::npos);
  EXPECT_NE(message(FilterSpec{"cubic", NAN, 0.0, {}}).find("finite"), std::string::npos);
  EXPECT_THROW(make_filter(""), std::invalid_argument);
  for (const auto& n : filter_preset_names()) EXPECT_EQ(make_filter(n)->name(), n);
}

}  // namespace
}  // namespace isocast
