// Independent reference computations for the render tests: trilinear
// evaluation by weights, box clipping, and the exact roots of the per-cell
// cubic along a ray. Written separately from render/traverse.cpp.
#pragma once

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <optional>
#include <vector>

#include "render/camera.h"
#include "render/grid.h"
#include "render/pipeline.h"
#include "render/scene.h"

namespace isocast::test {

constexpr double kInf = std::numeric_limits<double>::infinity();

inline Tissue tissue(float iso, const std::string& name, std::array<double, 3> color = {1, 1, 1}) {
  Tissue t;
  t.iso = iso;
  t.name = name;
  t.color = color;
  return t;
}

// The scene's frame through the pipeline façade (render/pipeline.h), as
// `isocast render` and the service make it: with one layer (the default),
// each tissue's first hit per pixel, depth at [p] and normal at [3 p].
inline LayerFrame first_hits(const Grid& g, const Scene& s, int threads = 2) {
  Pipeline pipeline(std::make_shared<const Grid>(g));
  return pipeline.layers(s)->render(threads);
}

// Samples v(i, j, k) = f(i, j, k) on an nx x ny x nz grid.
inline Grid grid_of(int nx, int ny, int nz, const std::function<double(int, int, int)>& f,
                    const Mat4& m = Mat4::identity()) {
  std::vector<float> v(static_cast<std::size_t>(nx) * ny * nz);
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) v[i + nx * (j + static_cast<std::size_t>(ny) * k)] = static_cast<float>(f(i, j, k));
  return Grid::make(nx, ny, nz, std::move(v), m);
}

// Trilinear F at an index-space point (clamped into the box), by weights.
inline double trilinear(const Grid& g, const Vec3& p) {
  const int n[3] = {g.nx, g.ny, g.nz};
  int i0[3];
  double f[3];
  for (int a = 0; a < 3; ++a) {
    const double x = std::clamp(p[a], 0.0, n[a] - 1.0);
    i0[a] = std::min(static_cast<int>(std::floor(x)), std::max(n[a] - 2, 0));
    f[a] = x - i0[a];
  }
  double s = 0;
  for (int c = 0; c < 8; ++c) {
    const int di = c & 1, dj = (c >> 1) & 1, dk = (c >> 2) & 1;
    const double w = (di ? f[0] : 1 - f[0]) * (dj ? f[1] : 1 - f[1]) * (dk ? f[2] : 1 - f[2]);
    if (w != 0) s += w * g.at_clamped(i0[0] + di, i0[1] + dj, i0[2] + dk);
  }
  return s;
}

// The ray through pixel (px, py) as CONVENTIONS.md writes it, computed
// here rather than by render/camera: forward = normalize(look_at -
// position), right = normalize(forward x up), up' = right x forward,
// u = (px + 0.5) / w - 0.5, v = 0.5 - (py + 0.5) / h.
inline Ray conventions_ray(const CameraSpec& c, int px, int py, int w, int h) {
  const Vec3 fwd = normalize(c.look_at - c.position), right = normalize(cross(fwd, c.up)), up = cross(right, fwd);
  const double u = (px + 0.5) / w - 0.5, v = 0.5 - (py + 0.5) / h, aspect = static_cast<double>(w) / h;
  if (c.projection == Projection::Orthographic)
    return {c.position + u * c.height_mm * aspect * right + v * c.height_mm * up, fwd};
  const double t = std::tan(c.fov_deg * M_PI / 360);
  return {c.position, normalize(fwd + 2 * u * t * aspect * right + 2 * v * t * up)};
}

struct IndexLine {
  Vec3 a, b;  // p(t) = a + t b in index space, t in world mm
  Vec3 at(double t) const { return a + t * b; }
};

inline IndexLine index_line(const Grid& g, const Ray& r) {
  return {g.to_index.transform_point(r.origin), g.to_index.transform_vector(r.dir)};
}

// [t_lo, t_hi] of the line inside the box [0, n-1]^3 with t >= 0, if any.
inline std::optional<std::pair<double, double>> clip(const Grid& g, const IndexLine& l) {
  const int n[3] = {g.nx, g.ny, g.nz};
  double lo = 0, hi = kInf;
  for (int a = 0; a < 3; ++a) {
    if (l.b[a] == 0) {
      if (l.a[a] < 0 || l.a[a] > n[a] - 1) return std::nullopt;
      continue;
    }
    double t0 = -l.a[a] / l.b[a], t1 = (n[a] - 1 - l.a[a]) / l.b[a];
    if (t0 > t1) std::swap(t0, t1);
    lo = std::max(lo, t0);
    hi = std::min(hi, t1);
  }
  if (lo > hi) return std::nullopt;
  return std::make_pair(lo, hi);
}

// The t's where the line crosses integer planes inside [lo, hi], sorted,
// with lo and hi: consecutive pairs bound segments inside one cell, where
// trilinear F is an exact cubic in t (eq. 2.3).
inline std::vector<double> cell_breaks(const IndexLine& l, double lo, double hi) {
  std::vector<double> t{lo, hi};
  for (int a = 0; a < 3; ++a) {
    if (l.b[a] == 0) continue;
    const double p0 = l.a[a] + lo * l.b[a], p1 = l.a[a] + hi * l.b[a];
    for (double c = std::ceil(std::min(p0, p1)); c <= std::floor(std::max(p0, p1)); ++c) {
      const double tc = (c - l.a[a]) / l.b[a];
      if (tc > lo && tc < hi) t.push_back(tc);
    }
  }
  std::sort(t.begin(), t.end());
  return t;
}

// Roots of g in (t0, t1] where g is a cubic: split at the zeros of the
// derivative of the interpolating cubic, then bisect each monotone piece
// to double precision. Sign changes only (touching roots are not roots).
inline std::vector<double> cubic_roots(const std::function<double(double)>& g, double t0, double t1) {
  // Interpolating cubic through 4 points -> derivative coefficients.
  const double h = t1 - t0;
  if (!(h > 0)) return {};
  const double s[4] = {0, h / 3, 2 * h / 3, h};
  double y[4];
  for (int i = 0; i < 4; ++i) y[i] = g(t0 + s[i]);
  // Newton divided differences -> monomial coefficients in s.
  const double d1 = (y[1] - y[0]) / s[1];
  const double d2 = ((y[2] - y[1]) / (s[2] - s[1]) - d1) / s[2];
  const double d3 = (((y[3] - y[2]) / (s[3] - s[2]) - (y[2] - y[1]) / (s[2] - s[1])) / (s[3] - s[1]) - d2) / s[3];
  // p(s) = y0 + d1 s + d2 s (s - s1) + d3 s (s - s1)(s - s2)
  const double c3 = d3;
  const double c2 = d2 - d3 * (s[1] + s[2]);
  const double c1 = d1 - d2 * s[1] + d3 * s[1] * s[2];
  std::vector<double> cuts{0};
  const double A = 3 * c3, B = 2 * c2, C = c1;
  if (std::abs(A) > 1e-12 * (std::abs(B) + std::abs(C))) {
    const double disc = B * B - 4 * A * C;
    if (disc > 0) {
      for (double r : {(-B - std::sqrt(disc)) / (2 * A), (-B + std::sqrt(disc)) / (2 * A)})
        if (r > 0 && r < h) cuts.push_back(r);
    }
  } else if (B != 0) {
    const double r = -C / B;
    if (r > 0 && r < h) cuts.push_back(r);
  }
  cuts.push_back(h);
  std::sort(cuts.begin(), cuts.end());
  std::vector<double> roots;
  for (std::size_t i = 0; i + 1 < cuts.size(); ++i) {
    double a = t0 + cuts[i], b = t0 + cuts[i + 1];
    double ga = g(a), gb = g(b);
    if (!((ga < 0 && gb > 0) || (ga > 0 && gb < 0))) continue;
    for (int it = 0; it < 200 && b - a > 1e-14 * std::max(1.0, std::abs(a)); ++it) {
      const double m = 0.5 * (a + b), gm = g(m);
      if ((gm < 0) == (ga < 0)) {
        a = m;
        ga = gm;
      } else {
        b = m;
      }
    }
    roots.push_back(0.5 * (a + b));
  }
  return roots;
}

}  // namespace isocast::test
