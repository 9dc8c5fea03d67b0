#include "core/volume.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace isocast {

const char* to_string(SampleType t) { return t == SampleType::Int16 ? "int16" : "float32"; }

float Volume::value(std::int64_t linear) const {
  return std::visit([linear](const auto& v) { return static_cast<float>(v[linear]); }, samples);
}

float Volume::value(std::int64_t i, std::int64_t j, std::int64_t k) const {
  assert(i >= 0 && j >= 0 && k >= 0 && i < dims[0] && j < dims[1] && k < dims[2]);
  return value(index(i, j, k));
}

Vec3 Volume::spacing() const {
  return {length(affine.column(0)), length(affine.column(1)), length(affine.column(2))};
}

std::pair<float, float> Volume::range() const {
  return std::visit(
      [](const auto& v) -> std::pair<float, float> {
        if (v.empty()) return {0.f, 0.f};
        auto [lo, hi] = std::minmax_element(v.begin(), v.end());
        return {static_cast<float>(*lo), static_cast<float>(*hi)};
      },
      samples);
}

std::vector<float> Volume::to_float() const {
  return std::visit([](const auto& v) { return std::vector<float>(v.begin(), v.end()); }, samples);
}

void Volume::validate() const {
  for (int a = 0; a < 3; ++a)
    if (dims[a] <= 0) throw std::invalid_argument("volume has a non-positive dimension");
  const std::size_t n = std::visit([](const auto& v) { return v.size(); }, samples);
  if (static_cast<std::int64_t>(n) != voxel_count())
    throw std::invalid_argument("volume sample count does not match its dimensions");
  for (double x : affine.m)
    if (!std::isfinite(x)) throw std::invalid_argument("volume affine has a non-finite element");
  if (affine(3, 0) != 0 || affine(3, 1) != 0 || affine(3, 2) != 0 || affine(3, 3) != 1)
    throw std::invalid_argument("volume affine's last row is not (0, 0, 0, 1)");
  if (!(std::abs(affine.determinant3()) > 0))
    throw std::invalid_argument("volume affine is singular");
}

namespace {

template <class T>
Volume volume_of(std::array<std::int64_t, 3> dims, std::vector<T> v, const Mat4& affine) {
  Volume vol;
  vol.dims = dims;
  vol.samples = std::move(v);
  vol.affine = affine;
  vol.validate();
  return vol;
}

}  // namespace

Volume Volume::from_float(std::array<std::int64_t, 3> dims, std::vector<float> v,
                          const Mat4& affine) {
  return volume_of(dims, std::move(v), affine);
}

Volume Volume::from_int16(std::array<std::int64_t, 3> dims, std::vector<std::int16_t> v,
                          const Mat4& affine) {
  return volume_of(dims, std::move(v), affine);
}

bool fits_int16_exactly(const std::vector<float>& v) {
  for (float x : v)
    if (!(x >= -32768.f && x <= 32767.f) || x != std::nearbyint(x)) return false;
  return true;
}

Volume Volume::from_float_compact(std::array<std::int64_t, 3> dims, std::vector<float> v,
                                  const Mat4& affine) {
  if (!fits_int16_exactly(v)) return from_float(dims, std::move(v), affine);
  std::vector<std::int16_t> s(v.size());
  std::transform(v.begin(), v.end(), s.begin(), [](float x) { return static_cast<std::int16_t>(x); });
  return from_int16(dims, std::move(s), affine);
}

}  // namespace isocast
