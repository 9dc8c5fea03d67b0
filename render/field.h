// The continuous field F: a reconstruction filter applied to the samples of
// a Grid, in index space, clamp to edge (CONVENTIONS.md), with its
// congruent gradient (Bosma 2000, eq. 2.14).
#pragma once

#include <cstdint>

#include "core/geometry.h"
#include "render/filter.h"
#include "render/grid.h"

namespace isocast {

// The taps of a separable filter along one axis at coordinate x: sample
// indices (clamped to [0, size-1]), weights and derivative weights.
struct AxisTaps {
  int count = 0;
  int index[Filter::kMaxTaps] = {};
  double w[Filter::kMaxTaps] = {};
  double dw[Filter::kMaxTaps] = {};
};

// Fills `taps` for coordinate x on an axis of `size` samples. Non-finite or
// far-out coordinates are first clamped to a few samples past the edge
// (where clamp to edge makes the field constant anyway).
void axis_taps(const Filter& filter, double x, int size, AxisTaps* taps);

class Field {
 public:
  // Keeps references: grid and filter must outlive the field.
  Field(const Grid& grid, const Filter& filter);

  double value(const Vec3& p) const;       // F(p)
  Vec3 derivative(const Vec3& p) const;    // dF/d(i, j, k), eq. 2.14
  // Both in one pass over the samples.
  double value_and_derivative(const Vec3& p, Vec3* d) const;

  const Grid& grid() const { return *grid_; }
  const Filter& filter() const { return *filter_; }

 private:
  // Both paths read the grid's samples as their own type T.
  double evaluate(const Vec3& p, Vec3* d) const;
  template <class T>
  double trilinear(const T* v, const Vec3& p, Vec3* d) const;
  template <class T>
  double separable(const T* v, const Vec3& p, Vec3* d) const;

  const Grid* grid_;
  const Filter* filter_;
  bool linear_;  // the specialised trilinear path
};

}  // namespace isocast
