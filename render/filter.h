// Reconstruction filters and their derivatives (Bosma 2000, ch. 2.3).
// Every filter is separable: the 3D kernel is h(x) h(y) h(z) in index space.
#pragma once

#include <memory>
#include <string>
#include <vector>

namespace isocast {

// How a scene names a filter: "trilinear", "quadratic-bspline", "quartic3",
// "cubic" (B, C), "cubic-bspline", "catmull-rom", "mitchell", "quartic" (a).
// Parameters belong to their family: make_filter rejects a non-zero
// parameter on any other name (it cannot be used) and non-finite values.
struct FilterSpec {
  std::string name = "trilinear";
  double B = 0, C = 0;  // cubic family (eq. 2.6)
  double a = 0;         // quartic family (eq. 2.9)
};

// The six shape-reconstruction conditions of section 2.3 a filter claims.
struct FilterConditions {
  bool continuous = false;
  bool continuous_derivative = false;
  bool symmetric = false;
  bool interpolating = false;
  bool reproduces_constants = false;
  bool reproduces_lines = false;
};

class Filter {
 public:
  // Taps per axis: samples floor(x) - (taps/2 - 1) ... floor(x) + taps/2
  // contribute to a point x. 2 for linear, 4 for every wider filter.
  static constexpr int kMaxTaps = 4;

  virtual ~Filter() = default;
  virtual std::string name() const = 0;
  virtual double radius() const = 0;  // h(x) = 0 for |x| >= radius
  virtual int taps() const = 0;       // 2 or 4
  virtual double eval(double x) const = 0;
  virtual double derivative(double x) const = 0;  // dh/dx
  virtual FilterConditions conditions() const = 0;
  // max over positions of sum_n |h(x - n)|: bounds the reconstructed field
  // by the samples it reads (1 for non-negative kernels, > 1 with negative
  // lobes). The binary shell uses it to stay conservative.
  virtual double lebesgue_constant() const = 0;

  // Weights (and derivative weights, if dw) of the taps() samples around a
  // point with fractional offset f in [0, 1) from its floor sample.
  void weights(double f, double* w, double* dw = nullptr) const;
};

// Throws std::invalid_argument naming the unknown filter or parameter.
std::unique_ptr<Filter> make_filter(const FilterSpec& spec);
// Shorthand for a parameterless name ("trilinear", "catmull-rom", ...).
std::unique_ptr<Filter> make_filter(const std::string& name);
// The parameterless names make_filter accepts (the families "cubic" and
// "quartic" need parameters and are not listed).
const std::vector<std::string>& filter_preset_names();

}  // namespace isocast
