// Central, intermediate and congruent gradients (Bosma 2000, ch. 2.4).
#include "render/gradient.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>

#include "render/field.h"

namespace isocast {

namespace {

int clamp_index(int i, int size) { return i < 0 ? 0 : (i >= size ? size - 1 : i); }

// The grid's samples read as their own type T (as float, exactly Grid::at).
template <class T>
struct Samples {
  const Grid& grid;
  const T* v;
  int nx, ny, nz;
  Samples(const Grid& g, const T* p) : grid(g), v(p), nx(g.nx), ny(g.ny), nz(g.nz) {}
  float at(int i, int j, int k) const { return static_cast<float>(v[grid.index(i, j, k)]); }
  float at_clamped(int i, int j, int k) const {
    return at(std::clamp(i, 0, nx - 1), std::clamp(j, 0, ny - 1), std::clamp(k, 0, nz - 1));
  }
};

// Central difference at sample (i, j, k) along `axis` (eq. 2.11), with
// clamp to edge.
template <class S>
double central_at(const S& g, int axis, int i, int j, int k) {
  int lo[3] = {i, j, k}, hi[3] = {i, j, k};
  lo[axis] -= 1;
  hi[axis] += 1;
  return 0.5 * (g.at_clamped(hi[0], hi[1], hi[2]) - g.at_clamped(lo[0], lo[1], lo[2]));
}

// Eq. 2.11 reconstructed: sum over the filter's taps of w_i w_j w_k G[n].
template <class S>
Vec3 central(const S& g, const Filter& filter, const Vec3& p) {
  AxisTaps tx, ty, tz;
  axis_taps(filter, p.x, g.nx, &tx);
  axis_taps(filter, p.y, g.ny, &ty);
  axis_taps(filter, p.z, g.nz, &tz);
  Vec3 r;
  for (int c = 0; c < tz.count; ++c)
    for (int b = 0; b < ty.count; ++b)
      for (int a = 0; a < tx.count; ++a) {
        const double w = tx.w[a] * ty.w[b] * tz.w[c];
        const int i = tx.index[a], j = ty.index[b], k = tz.index[c];
        r += Vec3{central_at(g, 0, i, j, k), central_at(g, 1, i, j, k), central_at(g, 2, i, j, k)} * w;
      }
  return r;
}

// One component of eq. 2.12: the staggered grid G[m] = D[m+1] - D[m] along
// `axis` sits at m + 1/2 (m in [0, n-2]); reconstruct it at p with the
// filter, shifting p by -1/2 on that axis.
template <class S>
double intermediate_component(const S& g, const Filter& filter, int axis, const Vec3& p) {
  const int size[3] = {g.nx, g.ny, g.nz};
  if (size[axis] < 2) return 0.0;
  AxisTaps t[3];
  for (int a = 0; a < 3; ++a) {
    const bool own = a == axis;
    axis_taps(filter, own ? p[a] - 0.5 : p[a], own ? size[a] - 1 : size[a], &t[a]);
  }
  double r = 0;
  for (int c = 0; c < t[2].count; ++c)
    for (int b = 0; b < t[1].count; ++b)
      for (int a = 0; a < t[0].count; ++a) {
        int lo[3] = {t[0].index[a], t[1].index[b], t[2].index[c]};
        int hi[3] = {lo[0], lo[1], lo[2]};
        hi[axis] = clamp_index(hi[axis] + 1, size[axis]);
        const double diff = g.at(hi[0], hi[1], hi[2]) - g.at(lo[0], lo[1], lo[2]);
        r += t[0].w[a] * t[1].w[b] * t[2].w[c] * diff;
      }
  return r;
}

// sane_coordinate of field.cpp (axis_taps): NaN to the low end, far-out
// coordinates to a few samples past the edge.
double sane(double x, int size) {
  const double lo = -8.0, hi = size + 8.0;
  if (!(x > lo)) return lo;
  if (!(x < hi)) return hi;
  return x;
}

// The 24 central differences of central_trilinear() where every tap and
// neighbour lies inside the grid (no clamping): the 32 samples they read,
// each read once (a cell's 8 corners and the 24 samples beside its faces),
// then the same differences, weights and sums in the same order.
template <class T>
Vec3 central_trilinear_inside(const T* v, std::int64_t sy, std::int64_t sz, std::int64_t at,
                              const double (&w)[3][2]) {
  auto s = [v](std::int64_t i) { return static_cast<float>(v[i]); };  // as Grid::at
  // x[c][b][i]: the row at corner y + b, z + c, from x - 1 (i = 0) to x + 2.
  // y[c][a][e], z[b][a][e]: beside corner x + a, at y - 1 / y + 2 (e = 0 / 1)
  // and at z - 1 / z + 2.
  float x[2][2][4], y[2][2][2], z[2][2][2];
  for (int c = 0; c < 2; ++c)
    for (int b = 0; b < 2; ++b)
      for (int i = 0; i < 4; ++i) x[c][b][i] = s(at + (i - 1) + b * sy + c * sz);
  for (int c = 0; c < 2; ++c)
    for (int a = 0; a < 2; ++a) {
      y[c][a][0] = s(at + a - sy + c * sz);
      y[c][a][1] = s(at + a + 2 * sy + c * sz);
    }
  for (int b = 0; b < 2; ++b)
    for (int a = 0; a < 2; ++a) {
      z[b][a][0] = s(at + a + b * sy - sz);
      z[b][a][1] = s(at + a + b * sy + 2 * sz);
    }
  Vec3 r;
  for (int c = 0; c < 2; ++c)
    for (int b = 0; b < 2; ++b)
      for (int a = 0; a < 2; ++a) {
        const double wt = w[0][a] * w[1][b] * w[2][c];
        const float y_hi = b == 0 ? x[c][1][a + 1] : y[c][a][1], y_lo = b == 0 ? y[c][a][0] : x[c][0][a + 1];
        const float z_hi = c == 0 ? x[1][b][a + 1] : z[b][a][1], z_lo = c == 0 ? z[b][a][0] : x[0][b][a + 1];
        const double gx = 0.5 * (x[c][b][a + 2] - x[c][b][a]);
        const double gy = 0.5 * (y_hi - y_lo);
        const double gz = 0.5 * (z_hi - z_lo);
        r += Vec3{gx, gy, gz} * wt;
      }
  return r;
}

// central() with the linear filter's taps written out: the same weights
// (1 - |d| at d = f and f - 1, as Filter::weights evaluates the linear
// piece), the same indices and the same order of operations, without the
// virtual filter calls and the general tap loops.
template <class S>
Vec3 central_trilinear(const S& g, const Vec3& p) {
  const int size[3] = {g.nx, g.ny, g.nz};
  int idx[3][2];
  double w[3][2];
  bool inside = true;
  for (int a = 0; a < 3; ++a) {
    const double x = sane(p[a], size[a]);
    // floor(x) for x in [-8, size + 8] (sane): truncate, then step down
    // below a negative non-integer (a -0 gives +0: the same f, weights and index).
    int base = static_cast<int>(x);
    if (base > x) --base;
    const double fl = base;
    const double f = x - fl;
    w[a][0] = 1.0 - std::abs(f);
    w[a][1] = 1.0 - std::abs(f - 1.0);
    // The linear piece is 1 - u for u < 1, else 0 (the same value at u = 1).
    if (!(std::abs(f) < 1)) w[a][0] = 0.0;
    if (!(std::abs(f - 1.0) < 1)) w[a][1] = 0.0;
    idx[a][0] = clamp_index(base, size[a]);
    idx[a][1] = clamp_index(base + 1, size[a]);
    inside = inside && base >= 1 && base + 2 <= size[a] - 1;
  }
  if (inside) {
    const std::int64_t sy = g.nx, sz = static_cast<std::int64_t>(g.nx) * g.ny;
    return central_trilinear_inside(g.v, sy, sz, idx[0][0] + sy * idx[1][0] + sz * idx[2][0], w);
  }
  // Per axis and corner the clamped sample index and its two neighbours
  // (clamped again, as central_at), as element offsets: the eight corners'
  // 48 reads then need no clamping or index arithmetic of their own.
  const std::int64_t stride[3] = {1, g.nx, static_cast<std::int64_t>(g.nx) * g.ny};
  std::int64_t at0[3][2], lo[3][2], hi[3][2];
  for (int a = 0; a < 3; ++a)
    for (int s = 0; s < 2; ++s) {
      const int i = idx[a][s];
      at0[a][s] = i * stride[a];
      lo[a][s] = clamp_index(i - 1, size[a]) * stride[a];
      hi[a][s] = clamp_index(i + 1, size[a]) * stride[a];
    }
  // D[n+1] - D[n-1] in float whatever the stored type (exact for int16).
  auto diff = [v = g.v](std::int64_t hi_at, std::int64_t lo_at) {
    return static_cast<float>(v[hi_at]) - static_cast<float>(v[lo_at]);
  };
  Vec3 r;
  for (int c = 0; c < 2; ++c)
    for (int b = 0; b < 2; ++b)
      for (int a = 0; a < 2; ++a) {
        const double wt = w[0][a] * w[1][b] * w[2][c];
        const std::int64_t i = at0[0][a], j = at0[1][b], k = at0[2][c];
        // (D[n+1] - D[n-1]) / 2 in float then double, as central_at.
        const double gx = 0.5 * diff(hi[0][a] + j + k, lo[0][a] + j + k);
        const double gy = 0.5 * diff(i + hi[1][b] + k, i + lo[1][b] + k);
        const double gz = 0.5 * diff(i + j + hi[2][c], i + j + lo[2][c]);
        r += Vec3{gx, gy, gz} * wt;
      }
  return r;
}

}  // namespace

Vec3 central_gradient_trilinear(const Grid& g, const Vec3& p) {
  if (g.empty()) throw std::invalid_argument("volume_gradient: empty grid");
  return g.visit([&](const auto* v) { return central_trilinear(Samples(g, v), p); });
}

GradientKind parse_gradient(const std::string& name) {
  if (name == "central") return GradientKind::Central;
  if (name == "intermediate") return GradientKind::Intermediate;
  if (name == "congruent") return GradientKind::Congruent;
  if (name == "surface") return GradientKind::Surface;
  throw std::invalid_argument("unknown gradient \"" + name +
                              "\" (expected central, intermediate, congruent or surface)");
}

const char* to_string(GradientKind kind) {
  switch (kind) {
    case GradientKind::Central: return "central";
    case GradientKind::Intermediate: return "intermediate";
    case GradientKind::Congruent: return "congruent";
    case GradientKind::Surface: return "surface";
  }
  return "unknown";
}

Vec3 volume_gradient(const Grid& grid, const Filter& filter, GradientKind kind, const Vec3& p) {
  if (grid.empty()) throw std::invalid_argument("volume_gradient: empty grid");
  switch (kind) {
    case GradientKind::Central:
      return grid.visit([&](const auto* v) { return central(Samples(grid, v), filter, p); });
    case GradientKind::Intermediate:
      return grid.visit([&](const auto* v) {
        const Samples s(grid, v);
        return Vec3{intermediate_component(s, filter, 0, p), intermediate_component(s, filter, 1, p),
                    intermediate_component(s, filter, 2, p)};
      });
    case GradientKind::Congruent: return Field(grid, filter).derivative(p);
    case GradientKind::Surface: break;
  }
  throw std::invalid_argument("volume_gradient: the \"surface\" gradient is computed by the renderer from depth");
}

Vec3 facing_world_normal(const Mat4& inv, const Vec3& g, const Vec3& dir) {
  Vec3 n{inv(0, 0) * g.x + inv(1, 0) * g.y + inv(2, 0) * g.z,
         inv(0, 1) * g.x + inv(1, 1) * g.y + inv(2, 1) * g.z,
         inv(0, 2) * g.x + inv(1, 2) * g.y + inv(2, 2) * g.z};
  const double len = length(n);
  if (!(len > 0) || !std::isfinite(len)) return -dir;
  n = n / len;
  return dot(n, dir) > 0 ? -n : n;
}

}  // namespace isocast
