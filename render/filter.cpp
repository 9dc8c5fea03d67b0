// Reconstruction filters of Bosma 2000, ch. 2.3, as symmetric piecewise
// polynomials in u = |x|, with their derivatives, claimed conditions and
// Lebesgue constants. Kernel formulas: THESIS-NOTES.md.
#include "render/filter.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <utility>

namespace isocast {

namespace {

// One polynomial piece c0 + c1 u + ... + c4 u^4 on [lo, hi) in u = |x|.
struct Piece {
  double lo, hi;
  std::array<double, 5> c;
};

double horner(const std::array<double, 5>& c, double u) {
  return (((c[4] * u + c[3]) * u + c[2]) * u + c[1]) * u + c[0];
}

double horner_derivative(const std::array<double, 5>& c, double u) {
  return ((4 * c[4] * u + 3 * c[3]) * u + 2 * c[2]) * u + c[1];
}

std::string format_number(double v) {
  std::ostringstream s;
  s.precision(6);
  s << v;
  return s.str();
}

class PiecewiseFilter : public Filter {
 public:
  PiecewiseFilter(std::string name, int taps, std::vector<Piece> pieces, FilterConditions conditions)
      : name_(std::move(name)), taps_(taps), pieces_(std::move(pieces)), conditions_(conditions) {
    // A tight radius: drop outer pieces that vanish (cubic B = C = 0).
    auto zero = [](const Piece& p) { return std::all_of(p.c.begin(), p.c.end(), [](double c) { return c == 0; }); };
    while (pieces_.size() > 1 && zero(pieces_.back())) pieces_.pop_back();
    radius_ = pieces_.back().hi;
  }

  std::string name() const override { return name_; }
  double radius() const override { return radius_; }
  int taps() const override { return taps_; }
  FilterConditions conditions() const override { return conditions_; }
  // Sampled once per kernel in the process (8193 weight evaluations, ~0.1
  // ms): a renderer makes its filter at every iso change and checks the
  // range tree against it, so the constant is kept by the kernel's pieces.
  double lebesgue_constant() const override {
    std::call_once(lebesgue_once_, [this] { lebesgue_ = known_lebesgue(); });
    return lebesgue_;
  }

  double eval(double x) const override {
    const double u = std::abs(x);
    for (const Piece& p : pieces_)
      if (u < p.hi) return horner(p.c, u);
    return 0.0;
  }

  // The right-hand derivative dh/dx: for x >= 0 the piece with lo <= x < hi,
  // for x < 0 (u = -x) the piece with lo < u <= hi. It equals the derivative
  // wherever that exists; at the kinks of the linear kernel it picks the
  // cell on the positive side, so a congruent gradient is never zero on a
  // cell face.
  double derivative(double x) const override {
    if (x >= 0) {
      for (const Piece& p : pieces_)
        if (x < p.hi) return horner_derivative(p.c, x);
      return 0.0;
    }
    const double u = -x;
    for (const Piece& p : pieces_)
      if (u <= p.hi && u > p.lo) return -horner_derivative(p.c, u);
    return 0.0;
  }

 private:
  // compute_lebesgue() of the first filter with this kernel (what it
  // depends on: the taps, the pieces, whether constants are reproduced).
  double known_lebesgue() const {
    std::vector<double> key{static_cast<double>(taps_), conditions_.reproduces_constants ? 1.0 : 0.0};
    for (const Piece& p : pieces_) {
      key.push_back(p.lo);
      key.push_back(p.hi);
      key.insert(key.end(), p.c.begin(), p.c.end());
    }
    if (!std::all_of(key.begin(), key.end(), [](double v) { return std::isfinite(v); })) return compute_lebesgue();
    static std::mutex mutex;
    static std::map<std::vector<double>, double> known;
    const std::lock_guard<std::mutex> lock(mutex);
    const auto it = known.find(key);
    if (it != known.end()) return it->second;
    const double value = compute_lebesgue();
    known.emplace(std::move(key), value);
    return value;
  }
  // Lebesgue constant max_x sum_n |h(x - n)|: 1 exactly for a non-negative
  // kernel with partition of unity; otherwise by dense sampling of x in
  // [0, 1], plus the Lipschitz bound of the sum over half a step (with 50 %
  // slack on the sampled Lipschitz constant) so it is never underestimated.
  double compute_lebesgue() const {
    constexpr int kSteps = 8192;
    double max_sum = 0, max_slope = 0, min_h = 0;
    double w[kMaxTaps], dw[kMaxTaps];
    for (int s = 0; s <= kSteps; ++s) {
      const double f = std::min(static_cast<double>(s) / kSteps, std::nextafter(1.0, 0.0));
      weights(f, w, dw);
      double sum = 0, slope = 0;
      for (int t = 0; t < taps_; ++t) {
        sum += std::abs(w[t]);
        slope += std::abs(dw[t]);
        min_h = std::min(min_h, w[t]);
      }
      max_sum = std::max(max_sum, sum);
      max_slope = std::max(max_slope, slope);
    }
    if (min_h >= 0 && conditions_.reproduces_constants) return 1.0;
    return max_sum + 1.5 * max_slope * (0.5 / kSteps);
  }

  std::string name_;
  int taps_;
  std::vector<Piece> pieces_;
  FilterConditions conditions_;
  double radius_ = 0;
  mutable std::once_flag lebesgue_once_;
  mutable double lebesgue_ = 0;
};

constexpr FilterConditions kAllConditions{true, true, true, true, true, true};

// Linear (eq. 2.1): 1 - |x|; its derivative jumps at 0 and at +-1.
std::unique_ptr<Filter> make_linear() {
  FilterConditions c = kAllConditions;
  c.continuous_derivative = false;
  return std::make_unique<PiecewiseFilter>("trilinear", 2, std::vector<Piece>{{0, 1, {1, -1, 0, 0, 0}}}, c);
}

// Quadratic B-spline (eq. 2.4): approximating, C1, reproduces lines.
std::unique_ptr<Filter> make_quadratic_bspline() {
  FilterConditions c = kAllConditions;
  c.interpolating = false;
  return std::make_unique<PiecewiseFilter>(
      "quadratic-bspline", 4,
      std::vector<Piece>{{0, 0.5, {0.75, 0, -1, 0, 0}}, {0.5, 1.5, {9.0 / 8, -1.5, 0.5, 0, 0}}}, c);
}

// 3-point quartic interpolator (eq. 2.5): all six conditions.
std::unique_ptr<Filter> make_quartic3() {
  return std::make_unique<PiecewiseFilter>(
      "quartic3", 4,
      std::vector<Piece>{{0, 0.5, {1, 0, -3, 0, 4}}, {0.5, 1.5, {0, 4.5, -10.5, 8, -2}}}, kAllConditions);
}

// Cubic family (eq. 2.6): C1 and a partition of unity for every (B, C);
// interpolating only for B = 0, reproduces lines only for B = 1 - 2C.
std::unique_ptr<Filter> make_cubic(std::string name, double B, double C) {
  FilterConditions c = kAllConditions;
  c.interpolating = B == 0;
  c.reproduces_lines = std::abs(B + 2 * C - 1) <= 1e-12;
  std::vector<Piece> pieces{
      {0, 1, {1 - B / 3, 0, -3 + 2 * B + C, 2 - 1.5 * B - C, 0}},
      {1, 2, {4 * B / 3 + 4 * C, -2 * B - 8 * C, B + 5 * C, -B / 6 - C, 0}}};
  return std::make_unique<PiecewiseFilter>(std::move(name), 4, std::move(pieces), c);
}

// Quartic family (eq. 2.9): Catmull-Rom plus a x^2 (1-|x|)^2 inside and
// minus a (|x|-1)^2 (|x|-2)^2 outside; all six conditions for every a.
std::unique_ptr<Filter> make_quartic(double a) {
  std::vector<Piece> pieces{
      {0, 1, {1, 0, a - 2.5, -2 * a + 1.5, a}},
      {1, 2, {2 - 4 * a, 12 * a - 4, 2.5 - 13 * a, 6 * a - 0.5, -a}}};
  return std::make_unique<PiecewiseFilter>("quartic(a=" + format_number(a) + ")", 4, std::move(pieces),
                                           kAllConditions);
}

// Parameter checks: a family's parameters must be finite; a parameter of
// another family must be left at zero (it would be silently unused).
double require(double p, const char* param, const std::string& filter) {
  if (!std::isfinite(p))
    throw std::invalid_argument("filter \"" + filter + "\": parameter \"" + param + "\" must be finite");
  return p;
}

void forbid(double p, const char* param, const std::string& filter) {
  if (p != 0) throw std::invalid_argument("filter \"" + filter + "\" takes no parameter \"" + param + "\"");
}

}  // namespace

void Filter::weights(double f, double* w, double* dw) const {
  // Tap t reads sample floor(x) + t - (taps/2 - 1), at distance f - (t - (taps/2 - 1)).
  const int n = taps();
  const int first = -(n / 2 - 1);
  for (int t = 0; t < n; ++t) {
    const double d = f - (first + t);
    w[t] = eval(d);
    if (dw) dw[t] = derivative(d);
  }
}

std::unique_ptr<Filter> make_filter(const FilterSpec& spec) {
  const std::string& n = spec.name;
  const bool cubic = n == "cubic", quartic = n == "quartic";
  if (!cubic) {
    forbid(spec.B, "B", n);
    forbid(spec.C, "C", n);
  }
  if (!quartic) forbid(spec.a, "a", n);
  if (n == "trilinear") return make_linear();
  if (n == "quadratic-bspline") return make_quadratic_bspline();
  if (n == "quartic3") return make_quartic3();
  if (n == "cubic-bspline") return make_cubic(n, 1, 0);
  if (n == "catmull-rom") return make_cubic(n, 0, 0.5);
  if (n == "mitchell") return make_cubic(n, 1.0 / 3, 1.0 / 3);
  if (cubic) {
    const double B = require(spec.B, "B", n), C = require(spec.C, "C", n);
    return make_cubic("cubic(B=" + format_number(B) + ",C=" + format_number(C) + ")", B, C);
  }
  if (quartic) return make_quartic(require(spec.a, "a", n));
  throw std::invalid_argument("unknown filter \"" + n + "\"");
}

std::unique_ptr<Filter> make_filter(const std::string& name) {
  FilterSpec spec;
  spec.name = name;
  return make_filter(spec);
}

const std::vector<std::string>& filter_preset_names() {
  static const std::vector<std::string> names{"trilinear",     "quadratic-bspline", "quartic3",
                                              "cubic-bspline", "catmull-rom",       "mitchell"};
  return names;
}

}  // namespace isocast
