// Small fixed-size linear algebra for world (LPS mm) and index space.
// Conventions: ../shared/CONVENTIONS.md (world = M * (i, j, k, 1)).
#pragma once

#include <array>
#include <cmath>
#include <string>

namespace isocast {

struct Vec3 {
  double x = 0, y = 0, z = 0;

  constexpr double operator[](int a) const { return a == 0 ? x : (a == 1 ? y : z); }
  constexpr double& operator[](int a) { return a == 0 ? x : (a == 1 ? y : z); }
  constexpr Vec3 operator+(const Vec3& o) const { return {x + o.x, y + o.y, z + o.z}; }
  constexpr Vec3 operator-(const Vec3& o) const { return {x - o.x, y - o.y, z - o.z}; }
  constexpr Vec3 operator-() const { return {-x, -y, -z}; }
  constexpr Vec3 operator*(double s) const { return {x * s, y * s, z * s}; }
  constexpr Vec3 operator/(double s) const { return {x / s, y / s, z / s}; }
  constexpr Vec3& operator+=(const Vec3& o) { x += o.x; y += o.y; z += o.z; return *this; }
  constexpr bool operator==(const Vec3&) const = default;
};

constexpr Vec3 operator*(double s, const Vec3& v) { return v * s; }
constexpr double dot(const Vec3& a, const Vec3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
constexpr Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline double length(const Vec3& v) { return std::sqrt(dot(v, v)); }
inline Vec3 normalize(const Vec3& v) {
  const double l = length(v);
  return l > 0 ? v / l : Vec3{};
}

// Row-major 4x4 matrix; for an affine the last row is (0, 0, 0, 1).
struct Mat4 {
  std::array<double, 16> m{};

  static constexpr Mat4 identity() {
    Mat4 r;
    r.m[0] = r.m[5] = r.m[10] = r.m[15] = 1.0;
    return r;
  }
  // Affine from its three columns (directions scaled by spacing) and origin.
  static Mat4 from_columns(const Vec3& c0, const Vec3& c1, const Vec3& c2, const Vec3& origin);

  constexpr double operator()(int r, int c) const { return m[r * 4 + c]; }
  constexpr double& operator()(int r, int c) { return m[r * 4 + c]; }

  Vec3 column(int c) const { return {(*this)(0, c), (*this)(1, c), (*this)(2, c)}; }
  Vec3 transform_point(const Vec3& p) const;
  Vec3 transform_vector(const Vec3& v) const;
  Mat4 operator*(const Mat4& o) const;
  // Inverse of an affine matrix; throws std::domain_error when singular.
  Mat4 inverse_affine() const;
  double determinant3() const;
  // Largest absolute element-wise difference.
  double max_abs_diff(const Mat4& o) const;
  std::string to_string() const;
  bool operator==(const Mat4&) const = default;
};

}  // namespace isocast
