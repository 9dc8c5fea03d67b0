// The renderer's view of a Volume: float samples in index space with
// clamp-to-edge access (CONVENTIONS.md) and the index<->world transforms.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "core/geometry.h"
#include "core/volume.h"

namespace isocast {

struct Grid {
  int nx = 0, ny = 0, nz = 0;
  std::vector<float> v;  // i fastest, then j, then k
  Mat4 to_world = Mat4::identity();
  Mat4 to_index = Mat4::identity();

  static Grid from_volume(const Volume& volume);
  // A grid with an identity-spaced affine, for tests.
  static Grid make(int nx, int ny, int nz, std::vector<float> v, const Mat4& to_world = Mat4::identity());

  std::int64_t index(int i, int j, int k) const {
    return i + static_cast<std::int64_t>(nx) * (j + static_cast<std::int64_t>(ny) * k);
  }
  float at(int i, int j, int k) const { return v[index(i, j, k)]; }
  // Clamp to edge: indices outside the grid repeat the edge sample.
  float at_clamped(int i, int j, int k) const {
    return at(std::clamp(i, 0, nx - 1), std::clamp(j, 0, ny - 1), std::clamp(k, 0, nz - 1));
  }
  float min_value() const;
  float max_value() const;
};

}  // namespace isocast
