#include "render/grid.h"

#include <stdexcept>

namespace isocast {

namespace {

void check_dims(const Volume& volume) {
  volume.validate();
  for (auto d : volume.dims)
    if (d > (1 << 30)) throw std::invalid_argument("volume dimension too large for the renderer");
}

}  // namespace

template <class T>
Grid Grid::adopt(int nx, int ny, int nz, std::shared_ptr<const std::vector<T>> v, const Mat4& to_world) {
  if (nx <= 0 || ny <= 0 || nz <= 0) throw std::invalid_argument("grid dimensions must be positive");
  if (v->size() != static_cast<std::size_t>(nx) * ny * nz)
    throw std::invalid_argument("grid sample count does not match its dimensions");
  Grid g;
  g.nx = nx;
  g.ny = ny;
  g.nz = nz;
  g.type_ = std::is_same_v<T, std::int16_t> ? SampleType::Int16 : SampleType::Float32;
  g.data_ = v->data();
  g.count_ = static_cast<std::int64_t>(v->size());
  g.owner_ = std::move(v);
  g.to_world = to_world;
  g.to_index = to_world.inverse_affine();
  return g;
}

Grid Grid::from_volume(Volume&& volume) {
  check_dims(volume);
  const int nx = static_cast<int>(volume.dims[0]), ny = static_cast<int>(volume.dims[1]),
            nz = static_cast<int>(volume.dims[2]);
  return std::visit(
      [&](auto& v) {
        using T = typename std::decay_t<decltype(v)>::value_type;
        return adopt<T>(nx, ny, nz, std::make_shared<const std::vector<T>>(std::move(v)), volume.affine);
      },
      volume.samples);
}

Grid Grid::from_volume(const Volume& volume) {
  check_dims(volume);
  const int nx = static_cast<int>(volume.dims[0]), ny = static_cast<int>(volume.dims[1]),
            nz = static_cast<int>(volume.dims[2]);
  return std::visit(
      [&](const auto& v) {
        using T = typename std::decay_t<decltype(v)>::value_type;
        return adopt<T>(nx, ny, nz, std::make_shared<const std::vector<T>>(v), volume.affine);
      },
      volume.samples);
}

Grid Grid::make(int nx, int ny, int nz, std::vector<float> v, const Mat4& to_world) {
  return adopt<float>(nx, ny, nz, std::make_shared<const std::vector<float>>(std::move(v)), to_world);
}

Grid Grid::make_int16(int nx, int ny, int nz, std::vector<std::int16_t> v, const Mat4& to_world) {
  return adopt<std::int16_t>(nx, ny, nz, std::make_shared<const std::vector<std::int16_t>>(std::move(v)), to_world);
}

std::pair<float, float> Grid::range() const {
  if (empty()) return {0.f, 0.f};
  return visit([n = count_](const auto* v) {
    return std::pair<float, float>{static_cast<float>(*std::min_element(v, v + n)),
                                   static_cast<float>(*std::max_element(v, v + n))};
  });
}

std::vector<float> Grid::to_float() const {
  return visit([n = count_](const auto* v) { return std::vector<float>(v, v + n); });
}

}  // namespace isocast
