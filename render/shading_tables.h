// Shading by tables (Bosma 2000, ch. 8.4, fig. 8.9 to 8.11): a
// tissue-independent shading table indexed by the normal holds N.L and the
// angle beta between the reflected light R and the observer O; a per-tissue
// Phong table indexed by beta holds S cos(beta)^n, so
// I = A + D (N.L) + S cos(beta)^n (eq. 4.1) costs two look-ups per pixel.
// Beta, not R.O, indexes the Phong table: with n = 100 an R.O index jumps
// between neighbours where beta in steps of 90/255 degrees is smooth.
#pragma once

#include <vector>

#include "io/geometry.h"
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

  NormalShade lookup(const Vec3& n) const;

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

  explicit PhongTable(const Shading& shading);

  float specular(float beta) const;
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
