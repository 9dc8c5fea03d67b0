// A camera ray in the grid's index space, and its clip to the grid box:
// shared by the iso-surface traversal (traverse.cpp) and the projections
// (projection.cpp), which both walk cells along it.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>

#include "render/camera.h"
#include "render/grid.h"

namespace isocast {

// p(t) = a + t b, t in world mm along the normalised ray; inv = 1 / b
// (+inf where b is 0).
struct IndexRay {
  double a[3], b[3], inv[3];
};

inline IndexRay to_index_ray(const Grid& grid, const Ray& ray) {
  // Mat4::transform_point and transform_vector written out (the same sums
  // in the same order; a call each per ray otherwise).
  IndexRay r;
  const Mat4& m = grid.to_index;
  const Vec3& o = ray.origin;
  const Vec3& d = ray.dir;
  for (int ax = 0; ax < 3; ++ax) {
    r.a[ax] = m(ax, 0) * o.x + m(ax, 1) * o.y + m(ax, 2) * o.z + m(ax, 3);
    r.b[ax] = m(ax, 0) * d.x + m(ax, 1) * d.y + m(ax, 2) * d.z;
    r.inv[ax] = r.b[ax] != 0 ? 1.0 / r.b[ax] : std::numeric_limits<double>::infinity();
  }
  return r;
}

// Clip the ray to the grid box [0, n-1]^3 within [t0, t1] (slab test); a
// ray starting inside starts at t0. False when the ray misses the box
// within [t0, t1].
inline bool clip_to_box(const IndexRay& r, const int n[3], double t0, double t1, double* lo, double* hi) {
  for (int ax = 0; ax < 3; ++ax) {
    const double top = n[ax] - 1;
    if (r.b[ax] == 0) {
      if (r.a[ax] < 0 || r.a[ax] > top) return false;
      continue;
    }
    double ta = (0 - r.a[ax]) * r.inv[ax], tb = (top - r.a[ax]) * r.inv[ax];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  *lo = t0;
  *hi = t1;
  return t0 <= t1 && std::isfinite(t0);
}

}  // namespace isocast
