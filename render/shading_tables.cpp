#include "render/shading_tables.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>

namespace isocast {
namespace {

double sign1(double v) { return v < 0 ? -1.0 : 1.0; }

// Octahedral map: unit n -> (x, y) in [-1, 1]^2.
void encode(const Vec3& n, double* x, double* y) {
  const double s = std::abs(n.x) + std::abs(n.y) + std::abs(n.z);
  double px = n.x / s, py = n.y / s;
  if (n.z < 0) {
    const double qx = (1 - std::abs(py)) * sign1(px), qy = (1 - std::abs(px)) * sign1(py);
    px = qx;
    py = qy;
  }
  *x = px;
  *y = py;
}

// Its inverse: (x, y) -> unit n.
Vec3 decode(double x, double y) {
  Vec3 v{x, y, 1 - std::abs(x) - std::abs(y)};
  if (v.z < 0) {
    const double qx = (1 - std::abs(y)) * sign1(x), qy = (1 - std::abs(x)) * sign1(y);
    v.x = qx;
    v.y = qy;
  }
  return normalize(v);
}

}  // namespace

NormalShade shade_normal(const Vec3& n, const Vec3& to_light, const Vec3& to_observer) {
  const double ndotl = dot(n, to_light);
  const Vec3 r = 2 * ndotl * n - to_light;  // the reflected light
  const double rdo = std::clamp(dot(r, to_observer), -1.0, 1.0);
  return {static_cast<float>(ndotl), static_cast<float>(std::acos(rdo))};
}

Vec3 ShadingTable::node_normal(int u, int v) {
  return decode(-1 + 2.0 * u / kCells, -1 + 2.0 * v / kCells);
}

void ShadingTable::cell_of(const Vec3& n, int* iu, int* iv, double* fu, double* fv) {
  double x, y;
  encode(n, &x, &y);
  const double gu = std::clamp((x + 1) * 0.5 * kCells, 0.0, double(kCells));
  const double gv = std::clamp((y + 1) * 0.5 * kCells, 0.0, double(kCells));
  *iu = std::min(static_cast<int>(gu), kCells - 1);
  *iv = std::min(static_cast<int>(gv), kCells - 1);
  *fu = gu - *iu;
  *fv = gv - *iv;
}

ShadingTable::ShadingTable(const Vec3& to_light, const Vec3& to_observer) {
  const int n = kCells + 1;
  nodes_.resize(static_cast<std::size_t>(n) * n);
  tbb::parallel_for(tbb::blocked_range<int>(0, n, 16), [&](const tbb::blocked_range<int>& rows) {
    for (int v = rows.begin(); v < rows.end(); ++v)
      for (int u = 0; u < n; ++u)
        nodes_[u + static_cast<std::size_t>(n) * v] = shade_normal(node_normal(u, v), to_light, to_observer);
  });
}

PhongTable::PhongTable(const Shading& s)
    : ambient_(static_cast<float>(s.ambient)), diffuse_(static_cast<float>(s.diffuse)), spec_(kEntries) {
  for (int k = 0; k < kEntries; ++k)
    spec_[k] = static_cast<float>(s.specular * std::pow(std::cos(k * kStep), s.exponent));
  spec_[kEntries - 1] = s.exponent > 0 ? 0.f : static_cast<float>(s.specular);  // cos(90 deg) = 0 exactly
}

}  // namespace isocast
