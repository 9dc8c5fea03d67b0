#include "core/geometry.h"

#include <cstdio>
#include <stdexcept>

namespace isocast {

Mat4 Mat4::from_columns(const Vec3& c0, const Vec3& c1, const Vec3& c2, const Vec3& origin) {
  Mat4 r = identity();
  const Vec3 cols[4] = {c0, c1, c2, origin};
  for (int c = 0; c < 4; ++c)
    for (int a = 0; a < 3; ++a) r(a, c) = cols[c][a];
  return r;
}

Vec3 Mat4::transform_point(const Vec3& p) const {
  return {m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3], m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
          m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]};
}

Vec3 Mat4::transform_vector(const Vec3& v) const {
  return {m[0] * v.x + m[1] * v.y + m[2] * v.z, m[4] * v.x + m[5] * v.y + m[6] * v.z,
          m[8] * v.x + m[9] * v.y + m[10] * v.z};
}

Mat4 Mat4::operator*(const Mat4& o) const {
  Mat4 r;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int k = 0; k < 4; ++k) s += (*this)(i, k) * o(k, j);
      r(i, j) = s;
    }
  return r;
}

double Mat4::determinant3() const {
  const Mat4& a = *this;
  return a(0, 0) * (a(1, 1) * a(2, 2) - a(1, 2) * a(2, 1)) -
         a(0, 1) * (a(1, 0) * a(2, 2) - a(1, 2) * a(2, 0)) +
         a(0, 2) * (a(1, 0) * a(2, 1) - a(1, 1) * a(2, 0));
}

Mat4 Mat4::inverse_affine() const {
  const Mat4& a = *this;
  const double det = determinant3();
  if (!(std::abs(det) > 0) || !std::isfinite(det))
    throw std::domain_error("affine matrix is singular");
  Mat4 r = identity();
  r(0, 0) = (a(1, 1) * a(2, 2) - a(1, 2) * a(2, 1)) / det;
  r(0, 1) = (a(0, 2) * a(2, 1) - a(0, 1) * a(2, 2)) / det;
  r(0, 2) = (a(0, 1) * a(1, 2) - a(0, 2) * a(1, 1)) / det;
  r(1, 0) = (a(1, 2) * a(2, 0) - a(1, 0) * a(2, 2)) / det;
  r(1, 1) = (a(0, 0) * a(2, 2) - a(0, 2) * a(2, 0)) / det;
  r(1, 2) = (a(0, 2) * a(1, 0) - a(0, 0) * a(1, 2)) / det;
  r(2, 0) = (a(1, 0) * a(2, 1) - a(1, 1) * a(2, 0)) / det;
  r(2, 1) = (a(0, 1) * a(2, 0) - a(0, 0) * a(2, 1)) / det;
  r(2, 2) = (a(0, 0) * a(1, 1) - a(0, 1) * a(1, 0)) / det;
  const Vec3 t = r.transform_vector(column(3));
  r(0, 3) = -t.x;
  r(1, 3) = -t.y;
  r(2, 3) = -t.z;
  return r;
}

double Mat4::max_abs_diff(const Mat4& o) const {
  double d = 0;
  for (int i = 0; i < 16; ++i) d = std::max(d, std::abs(m[i] - o.m[i]));
  return d;
}

std::string Mat4::to_string() const {
  std::string s;
  char buf[96];
  for (int r = 0; r < 4; ++r) {
    std::snprintf(buf, sizeof buf, "[%.6g %.6g %.6g %.6g]%s", m[r * 4], m[r * 4 + 1], m[r * 4 + 2],
                  m[r * 4 + 3], r < 3 ? " " : "");
    s += buf;
  }
  return s;
}

}  // namespace isocast
