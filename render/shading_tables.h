// Shading by tables (Bosma 2000, ch. 8.4, fig. 8.9 to 8.11): a
// tissue-independent shading table indexed by the normal holds N.L and the
// angle beta between the reflected light R and the observer O; a per-tissue
// Phong table indexed by beta holds S cos(beta)^n, so
// I = A + D (N.L) + S cos(beta)^n (eq. 4.1) costs two look-ups per pixel.
// Beta, not R.O, indexes the Phong table: with n = 100 an R.O index jumps
// between neighbours where beta in steps of 90/255 degrees is smooth.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <vector>

#include "core/geometry.h"
#include "render/scene.h"

namespace isocast {

// N.L and beta (radians, [0, pi]) for one normal.
struct NormalShade {
  float ndotl = 0;
  float beta = 0;
};

// The closed forms the tables sample: R = 2 (N.L) N - L, beta = acos(R.O).
NormalShade shade_normal(const Vec3& n, const Vec3& to_light, const Vec3& to_observer);

// Normals parameterised over the square [-1, 1]^2 by the octahedral map
// (the sphere folded onto |x| + |y| + |z| = 1, the lower half unfolded to
// the corners): kCells x kCells cells, (kCells + 1)^2 nodes, bilinear
// between the four nodes of a normal's cell (the map is continuous on the
// square, so no cell wraps).
class ShadingTable {
 public:
  static constexpr int kCells = 256;

  // to_light, to_observer: unit world vectors towards the light and the eye.
  ShadingTable(const Vec3& to_light, const Vec3& to_observer);

  NormalShade lookup(const Vec3& n) const { return lookup(float(n.x), float(n.y), float(n.z)); }
  // The same in float, inline: the re-compositor's per-pixel path.
  NormalShade lookup(float x, float y, float z) const {
    // Octahedral map of (x, y, z), then the cell and bilinear weights.
    const float s = std::abs(x) + std::abs(y) + std::abs(z);
    float px = x / s, py = y / s;
    if (z < 0) {
      const float qx = (1 - std::abs(py)) * (px < 0 ? -1.f : 1.f), qy = (1 - std::abs(px)) * (py < 0 ? -1.f : 1.f);
      px = qx;
      py = qy;
    }
    constexpr float kHalf = 0.5f * kCells;
    const float gu = std::fmin(std::fmax((px + 1) * kHalf, 0.f), float(kCells));
    const float gv = std::fmin(std::fmax((py + 1) * kHalf, 0.f), float(kCells));
    const int iu = std::min(static_cast<int>(gu), kCells - 1), iv = std::min(static_cast<int>(gv), kCells - 1);
    const float fu = gu - iu, fv = gv - iv;
    const NormalShade* a = &nodes_[iu + static_cast<std::size_t>(kCells + 1) * iv];
    const NormalShade* b = a + (kCells + 1);
    const float w00 = (1 - fu) * (1 - fv), w10 = fu * (1 - fv), w01 = (1 - fu) * fv, w11 = fu * fv;
    return {w00 * a[0].ndotl + w10 * a[1].ndotl + w01 * b[0].ndotl + w11 * b[1].ndotl,
            w00 * a[0].beta + w10 * a[1].beta + w01 * b[0].beta + w11 * b[1].beta};
  }

  // The unit normal at node (u, v), u, v in [0, kCells].
  static Vec3 node_normal(int u, int v);
  // The cell (iu, iv) holding n and the position (fu, fv) in [0, 1]^2 in it.
  static void cell_of(const Vec3& n, int* iu, int* iv, double* fu, double* fv);

 private:
  std::vector<NormalShade> nodes_;  // (kCells + 1)^2, u fastest
};

// S cos(beta)^n over beta in [0, 90] degrees, kEntries nodes (steps of
// 90 / (kEntries - 1) degrees), linear between them; 0 from 90 degrees on.
class PhongTable {
 public:
  static constexpr int kEntries = 256;
  static constexpr double kStep = 1.5707963267948966 / (kEntries - 1);  // radians
  static constexpr float kInvStep = static_cast<float>(1 / kStep);

  explicit PhongTable(const Shading& shading);

  float specular(float beta) const {
    const float x = beta * kInvStep;
    if (!(x < kEntries - 1)) return 0.f;  // R behind the observer's plane
    const int k = x > 0 ? static_cast<int>(x) : 0;
    const float f = x - k;
    return spec_[k] + f * (spec_[k + 1] - spec_[k]);
  }
  // The grey value I = A + D max(N.L, 0) + S cos(beta)^n (eq. 4.1), the
  // specular term only where the light is in front (N.L > 0); not clamped.
  float intensity(const NormalShade& s) const {
    const float d = s.ndotl > 0 ? s.ndotl : 0.f;
    return ambient_ + diffuse_ * d + (s.ndotl > 0 ? specular(s.beta) : 0.f);
  }

 private:
  float ambient_, diffuse_;
  std::vector<float> spec_;
};

}  // namespace isocast
