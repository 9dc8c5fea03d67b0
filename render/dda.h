// The cell walk both ray walks share, the iso-surface traversal
// (traverse.cpp) and the projections (projection.cpp): a 3D DDA over the
// cells of the grid along an index-space ray (Amanatides and Woo 1987, "A
// fast voxel traversal algorithm for ray tracing"), and the exit from a box
// of cells (a node of the range tree, range_tree.h) into the cell past it,
// the step of a hierarchical DDA. Cell c spans [c, c + 1] on each axis;
// cells on an axis are 0 .. cells - 1.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <limits>

#include "render/index_ray.h"

namespace isocast::dda {

// The cell holding the ray at t, entering (or leaving) along the ray.
// The same as clamp(down ? ceil(p) - 1 : floor(p), lo, hi), without
// std::floor / std::ceil (a libm call or a long sequence on baseline
// x86-64, no SSE4.1 roundsd: 12 % of a frame): p is first clamped to
// [-2^30, 2^30] (int range; cells lie far inside it, so the final clamp
// gives the same cell), so truncation toward zero plus one correction is
// exact.
inline int cell_at(const IndexRay& r, int ax, double t, bool leaving, int lo, int hi) {
  constexpr double kFar = 1 << 30;
  const double p = std::clamp(r.a[ax] + t * r.b[ax], -kFar, kFar);
  const bool down = (r.b[ax] < 0) != leaving;
  int i = static_cast<int>(p);  // toward zero
  if (down) i -= static_cast<double>(i) >= p;  // ceil(p) - 1
  else i -= static_cast<double>(i) > p;        // floor(p)
  return std::clamp(i, lo, hi);
}

// The cell step per axis: +1, -1, or 0 where the ray runs parallel to it.
inline void steps(const IndexRay& r, int step[3]) {
  for (int ax = 0; ax < 3; ++ax) step[ax] = r.b[ax] > 0 ? 1 : (r.b[ax] < 0 ? -1 : 0);
}

// t of the face of cell c the ray crosses next on axis ax (+inf: never).
inline double next_face(const IndexRay& r, int ax, int c, int step) {
  if (step == 0) return std::numeric_limits<double>::infinity();
  return ((step > 0 ? c + 1 : c) - r.a[ax]) * r.inv[ax];
}

// Leave the box of cells [lo, hi) holding the ray: on true, c is the cell
// just past the face it leaves by (on the other axes the cell where it
// crosses that face, kept inside the box's rows) and *t_in at least where
// it crosses. False when the ray ends (t_end) or leaves the grid first.
inline bool leave_box(const IndexRay& r, const int step[3], const int lo[3], const int hi[3], const int cells[3],
                      double t_end, int c[3], double* t_in) {
  int axis = -1;
  double t = std::numeric_limits<double>::infinity();
  for (int ax = 0; ax < 3; ++ax) {
    if (step[ax] == 0) continue;
    const double ta = ((step[ax] > 0 ? hi[ax] : lo[ax]) - r.a[ax]) * r.inv[ax];
    if (ta < t) {
      t = ta;
      axis = ax;
    }
  }
  if (axis < 0 || t >= t_end) return false;
  const int next = step[axis] > 0 ? hi[axis] : lo[axis] - 1;
  if (next < 0 || next >= cells[axis]) return false;
  *t_in = std::max(*t_in, t);
  for (int ax = 0; ax < 3; ++ax) c[ax] = ax == axis ? next : cell_at(r, ax, t, false, lo[ax], hi[ax] - 1);
  return true;
}

// The cell where the ray leaves at t_end, never behind the start cell
// (rounding at a face), for counting what a walk passed.
inline void end_cell(const IndexRay& r, double t_end, const int step[3], const int c_start[3], const int cells[3],
                     int c_end[3]) {
  for (int ax = 0; ax < 3; ++ax) {
    c_end[ax] = cell_at(r, ax, t_end, true, 0, cells[ax] - 1);
    if (step[ax] > 0) c_end[ax] = std::max(c_end[ax], c_start[ax]);
    if (step[ax] < 0) c_end[ax] = std::min(c_end[ax], c_start[ax]);
    if (step[ax] == 0) c_end[ax] = c_start[ax];
  }
}

// Cells a DDA passes from c_start to c_end, both included: one axis
// changes per step.
inline std::int64_t cells_crossed(const int c_start[3], const int c_end[3]) {
  std::int64_t crossed = 1;
  for (int ax = 0; ax < 3; ++ax) crossed += std::abs(c_end[ax] - c_start[ax]);
  return crossed;
}

}  // namespace isocast::dda
