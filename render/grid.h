// The renderer's view of a Volume: samples in index space, in the Volume's
// own type (int16 or float32, io/volume.h), with clamp-to-edge access
// (CONVENTIONS.md) and the index<->world transforms. A Grid made from a
// Volume shares or takes that Volume's buffer: one copy of the samples.
// Readers take the typed pointer once per call or row (visit, samples<T>)
// and read `const T*` directly; int16 -> float is exact, so every result is
// the same as from a float grid of the same values.
#pragma once

#include <algorithm>
#include <cstdint>
#include <memory>
#include <type_traits>
#include <utility>
#include <vector>

#include "core/geometry.h"
#include "core/volume.h"

namespace isocast {

struct Grid {
  int nx = 0, ny = 0, nz = 0;
  Mat4 to_world = Mat4::identity();
  Mat4 to_index = Mat4::identity();

  // Takes the Volume's samples (no copy); the Volume is left without samples
  // (its other fields are kept).
  static Grid from_volume(Volume&& volume);
  // Copies the Volume's samples, in their own type.
  static Grid from_volume(const Volume& volume);
  // A grid of the given samples (an identity affine unless told), for tests.
  static Grid make(int nx, int ny, int nz, std::vector<float> v, const Mat4& to_world = Mat4::identity());
  static Grid make_int16(int nx, int ny, int nz, std::vector<std::int16_t> v, const Mat4& to_world = Mat4::identity());

  SampleType type() const { return type_; }
  std::int64_t size() const { return count_; }  // nx * ny * nz, 0 for an empty grid
  bool empty() const { return count_ == 0; }
  std::uint64_t sample_bytes() const {
    return static_cast<std::uint64_t>(count_) * (type_ == SampleType::Int16 ? sizeof(std::int16_t) : sizeof(float));
  }
  // The samples as T, which must be the grid's type (else nullptr).
  template <class T>
  const T* samples() const {
    static_assert(std::is_same_v<T, float> || std::is_same_v<T, std::int16_t>);
    const bool int16 = std::is_same_v<T, std::int16_t>;
    return int16 == (type_ == SampleType::Int16) ? static_cast<const T*>(data_) : nullptr;
  }
  // f(const T* samples) with the grid's type: the one branch per call.
  template <class F>
  decltype(auto) visit(F&& f) const {
    if (type_ == SampleType::Int16) return f(static_cast<const std::int16_t*>(data_));
    return f(static_cast<const float*>(data_));
  }

  std::int64_t index(int i, int j, int k) const {
    return i + static_cast<std::int64_t>(nx) * (j + static_cast<std::int64_t>(ny) * k);
  }
  // One sample (a branch on the type: not for hot loops, which visit()).
  float at(int i, int j, int k) const {
    const std::int64_t n = index(i, j, k);
    return type_ == SampleType::Int16 ? static_cast<const std::int16_t*>(data_)[n] : static_cast<const float*>(data_)[n];
  }
  // Clamp to edge: indices outside the grid repeat the edge sample.
  float at_clamped(int i, int j, int k) const {
    return at(std::clamp(i, 0, nx - 1), std::clamp(j, 0, ny - 1), std::clamp(k, 0, nz - 1));
  }
  float min_value() const { return range().first; }
  float max_value() const { return range().second; }
  // Smallest and largest sample, as std::min_element / max_element (0, 0 for an empty grid).
  std::pair<float, float> range() const;
  // All samples as float32 (a copy, for peers that take float only).
  std::vector<float> to_float() const;

 private:
  template <class T>
  static Grid adopt(int nx, int ny, int nz, std::shared_ptr<const std::vector<T>> v, const Mat4& to_world);

  SampleType type_ = SampleType::Float32;
  const void* data_ = nullptr;
  std::int64_t count_ = 0;
  std::shared_ptr<const void> owner_;  // keeps data_ alive; copies of a Grid share it
};

}  // namespace isocast
