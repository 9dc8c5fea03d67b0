// Field evaluation: a specialised trilinear path and a general separable
// path over taps^3 samples for every other filter.
#include "render/field.h"

#include <cmath>

namespace isocast {

namespace {

// Clamp a coordinate into [-8, size + 8]; NaN goes to the low end. Past
// the edge by more than a filter radius every tap reads the edge sample.
double sane_coordinate(double x, int size) {
  const double lo = -8.0, hi = size + 8.0;
  if (!(x > lo)) return lo;
  if (!(x < hi)) return hi;
  return x;
}

int clamp_index(int i, int size) { return i < 0 ? 0 : (i >= size ? size - 1 : i); }

}  // namespace

void axis_taps(const Filter& filter, double x, int size, AxisTaps* taps) {
  x = sane_coordinate(x, size);
  const double fl = std::floor(x);
  const int base = static_cast<int>(fl);
  const int first = base - (filter.taps() / 2 - 1);
  taps->count = filter.taps();
  filter.weights(x - fl, taps->w, taps->dw);
  for (int t = 0; t < taps->count; ++t) taps->index[t] = clamp_index(first + t, size);
}

Field::Field(const Grid& grid, const Filter& filter)
    : grid_(&grid), filter_(&filter), linear_(filter.taps() == 2 && filter.name() == "trilinear") {}

// The sample type chosen once per evaluation.
double Field::evaluate(const Vec3& p, Vec3* d) const {
  return grid_->visit([&](const auto* v) { return linear_ ? trilinear(v, p, d) : separable(v, p, d); });
}

double Field::value(const Vec3& p) const {
  if (grid_->empty()) return 0.0;
  return evaluate(p, nullptr);
}

Vec3 Field::derivative(const Vec3& p) const {
  Vec3 d;
  if (grid_->empty()) return d;
  evaluate(p, &d);
  return d;
}

double Field::value_and_derivative(const Vec3& p, Vec3* d) const {
  if (grid_->empty()) {
    *d = {};
    return 0.0;
  }
  return evaluate(p, d);
}

// Trilinear (eq. 2.1 per axis): lerp along i, then j, then k; the
// derivative is the congruent one (eq. 2.14), constant along its own axis
// inside a cell, right-sided on cell faces.
template <class T>
double Field::trilinear(const T* v, const Vec3& p, Vec3* d) const {
  const Grid& g = *grid_;
  const int size[3] = {g.nx, g.ny, g.nz};
  int i0[3], i1[3];
  double f[3];
  for (int a = 0; a < 3; ++a) {
    const double x = sane_coordinate(p[a], size[a]);
    const double fl = std::floor(x);
    f[a] = x - fl;
    i0[a] = clamp_index(static_cast<int>(fl), size[a]);
    i1[a] = clamp_index(static_cast<int>(fl) + 1, size[a]);
  }
  // Gather the eight corners c[k][j][i].
  double c[2][2][2];
  for (int k = 0; k < 2; ++k)
    for (int j = 0; j < 2; ++j) {
      const T* row = v + g.index(0, j ? i1[1] : i0[1], k ? i1[2] : i0[2]);
      c[k][j][0] = row[i0[0]];
      c[k][j][1] = row[i1[0]];
    }
  // Lerp along i, then j, then k.
  double cx[2][2];
  for (int k = 0; k < 2; ++k)
    for (int j = 0; j < 2; ++j) cx[k][j] = c[k][j][0] + f[0] * (c[k][j][1] - c[k][j][0]);
  const double cy0 = cx[0][0] + f[1] * (cx[0][1] - cx[0][0]);
  const double cy1 = cx[1][0] + f[1] * (cx[1][1] - cx[1][0]);
  if (d) {
    double dxk[2];
    for (int k = 0; k < 2; ++k) {
      const double e0 = c[k][0][1] - c[k][0][0], e1 = c[k][1][1] - c[k][1][0];
      dxk[k] = e0 + f[1] * (e1 - e0);
    }
    const double dy0 = cx[0][1] - cx[0][0], dy1 = cx[1][1] - cx[1][0];
    d->x = dxk[0] + f[2] * (dxk[1] - dxk[0]);
    d->y = dy0 + f[2] * (dy1 - dy0);
    d->z = cy1 - cy0;
  }
  return cy0 + f[2] * (cy1 - cy0);
}

// General separable filter: F = sum w_i w_j w_k D, and each derivative
// component swaps in the derivative weights on its own axis (eq. 2.14).
template <class T>
double Field::separable(const T* v, const Vec3& p, Vec3* d) const {
  const Grid& g = *grid_;
  AxisTaps tx, ty, tz;
  axis_taps(*filter_, p.x, g.nx, &tx);
  axis_taps(*filter_, p.y, g.ny, &ty);
  axis_taps(*filter_, p.z, g.nz, &tz);
  double value = 0, gx = 0, gy = 0, gz = 0;
  for (int c = 0; c < tz.count; ++c) {
    double vz = 0, gxz = 0, gyz = 0;
    for (int b = 0; b < ty.count; ++b) {
      const T* row = v + g.index(0, ty.index[b], tz.index[c]);
      double s = 0, ds = 0;
      for (int a = 0; a < tx.count; ++a) {
        const double sample = row[tx.index[a]];
        s += tx.w[a] * sample;
        ds += tx.dw[a] * sample;
      }
      vz += ty.w[b] * s;
      gxz += ty.w[b] * ds;
      gyz += ty.dw[b] * s;
    }
    value += tz.w[c] * vz;
    gx += tz.w[c] * gxz;
    gy += tz.w[c] * gyz;
    gz += tz.dw[c] * vz;
  }
  if (d) *d = {gx, gy, gz};
  return value;
}

}  // namespace isocast
