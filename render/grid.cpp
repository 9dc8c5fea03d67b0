#include "render/grid.h"

#include <stdexcept>

namespace isocast {

Grid Grid::from_volume(const Volume& volume) {
  volume.validate();
  for (auto d : volume.dims)
    if (d > (1 << 30)) throw std::invalid_argument("volume dimension too large for the renderer");
  return make(static_cast<int>(volume.dims[0]), static_cast<int>(volume.dims[1]),
              static_cast<int>(volume.dims[2]), volume.to_float(), volume.affine);
}

Grid Grid::make(int nx, int ny, int nz, std::vector<float> v, const Mat4& to_world) {
  if (nx <= 0 || ny <= 0 || nz <= 0) throw std::invalid_argument("grid dimensions must be positive");
  if (v.size() != static_cast<std::size_t>(nx) * ny * nz)
    throw std::invalid_argument("grid sample count does not match its dimensions");
  Grid g;
  g.nx = nx;
  g.ny = ny;
  g.nz = nz;
  g.v = std::move(v);
  g.to_world = to_world;
  g.to_index = to_world.inverse_affine();
  return g;
}

float Grid::min_value() const { return v.empty() ? 0.f : *std::min_element(v.begin(), v.end()); }
float Grid::max_value() const { return v.empty() ? 0.f : *std::max_element(v.begin(), v.end()); }

}  // namespace isocast
