#include "tests/dicom/reference_nifti.h"

#include <zlib.h>

#include <cmath>
#include <cstring>
#include <stdexcept>

namespace isocast::testing {
namespace {

template <class T>
T at(const std::vector<unsigned char>& b, std::size_t offset) {
  T v;
  std::memcpy(&v, b.data() + offset, sizeof v);
  return v;
}

std::vector<unsigned char> read_all(const std::filesystem::path& path) {
  gzFile f = gzopen(path.c_str(), "rb");
  if (!f) throw std::runtime_error("cannot open " + path.string());
  std::vector<unsigned char> out;
  unsigned char buf[1 << 16];
  int n;
  while ((n = gzread(f, buf, sizeof buf)) > 0) out.insert(out.end(), buf, buf + n);
  gzclose(f);
  return out;
}

// NIfTI-1 quaternion to rotation (nifti1.h, "Method 2").
Mat4 qform(const std::vector<unsigned char>& h) {
  const double b = at<float>(h, 256), c = at<float>(h, 260), d = at<float>(h, 264);
  const double a = std::sqrt(std::max(0.0, 1.0 - (b * b + c * c + d * d)));
  double qfac = at<float>(h, 76);
  if (qfac == 0) qfac = 1;
  const double dx = at<float>(h, 80), dy = at<float>(h, 84), dz = at<float>(h, 88) * qfac;
  const Vec3 r0{a * a + b * b - c * c - d * d, 2 * b * c + 2 * a * d, 2 * b * d - 2 * a * c};
  const Vec3 r1{2 * b * c - 2 * a * d, a * a + c * c - b * b - d * d, 2 * c * d + 2 * a * b};
  const Vec3 r2{2 * b * d + 2 * a * c, 2 * c * d - 2 * a * b, a * a + d * d - c * c - b * b};
  return Mat4::from_columns(r0 * dx, r1 * dy, r2 * dz, {at<float>(h, 268), at<float>(h, 272), at<float>(h, 276)});
}

Mat4 sform(const std::vector<unsigned char>& h) {
  Mat4 m = Mat4::identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) m(r, c) = at<float>(h, 280 + 16 * r + 4 * c);
  return m;
}

double sample(const std::vector<unsigned char>& b, std::size_t offset, int datatype) {
  switch (datatype) {
    case 2: return at<std::uint8_t>(b, offset);
    case 4: return at<std::int16_t>(b, offset);
    case 8: return at<std::int32_t>(b, offset);
    case 16: return at<float>(b, offset);
    case 64: return at<double>(b, offset);
    case 256: return at<std::int8_t>(b, offset);
    case 512: return at<std::uint16_t>(b, offset);
  }
  throw std::runtime_error("unsupported NIfTI datatype " + std::to_string(datatype));
}

}  // namespace

ReferenceNifti read_reference_nifti(const std::filesystem::path& path) {
  const auto b = read_all(path);
  if (b.size() < 352 || at<std::int32_t>(b, 0) != 348) throw std::runtime_error("not a little-endian NIfTI-1: " + path.string());
  ReferenceNifti r;
  const int ndim = at<std::int16_t>(b, 40);
  for (int a = 0; a < 4 && a < ndim; ++a) r.dims[a] = at<std::int16_t>(b, 42 + 2 * a);
  const int datatype = at<std::int16_t>(b, 70);
  const int bytes = at<std::int16_t>(b, 72) / 8;
  const auto offset = static_cast<std::size_t>(at<float>(b, 108));
  const float slope = at<float>(b, 112), inter = at<float>(b, 116);
  if (std::isfinite(slope) && slope != 0) r.slope = slope, r.intercept = std::isfinite(inter) ? inter : 0.0;
  const std::int64_t n = r.dims[0] * r.dims[1] * r.dims[2] * r.dims[3];
  if (b.size() < offset + static_cast<std::size_t>(n * bytes)) throw std::runtime_error("short NIfTI: " + path.string());
  r.raw.resize(static_cast<std::size_t>(n));
  for (std::int64_t i = 0; i < n; ++i) r.raw[i] = sample(b, offset + static_cast<std::size_t>(i * bytes), datatype);
  Mat4 ras = at<std::int16_t>(b, 254) > 0 ? sform(b) : qform(b);
  for (int c = 0; c < 4; ++c) ras(0, c) = -ras(0, c), ras(1, c) = -ras(1, c);  // RAS -> LPS
  r.affine_lps = ras;
  return r;
}

Agreement compare_with_reference(const Volume& ours, const ReferenceNifti& ref, std::int64_t t,
                                 const std::function<bool(double, double)>& same) {
  Agreement a;
  // Index map ours -> reference, rounded to a signed permutation + shift.
  const Mat4 p = ref.affine_lps.inverse_affine() * ours.affine;
  std::array<std::array<std::int64_t, 4>, 3> q{};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) {
      q[r][c] = std::llround(p(r, c));
      if (c < 3 && std::abs(p(r, c) - static_cast<double>(q[r][c])) > 0.01) {
        a.error = "index maps are not a permutation: " + p.to_string();
        return a;
      }
    }
  auto map = [&](std::int64_t i, std::int64_t j, std::int64_t k, int r) { return q[r][0] * i + q[r][1] * j + q[r][2] * k + q[r][3]; };
  // Corner agreement in mm.
  for (int c = 0; c < 8; ++c) {
    const std::int64_t i = (c & 1) ? ours.dims[0] - 1 : 0, j = (c & 2) ? ours.dims[1] - 1 : 0, k = (c & 4) ? ours.dims[2] - 1 : 0;
    const Vec3 w = ours.affine.transform_point({double(i), double(j), double(k)});
    const Vec3 v = ref.affine_lps.transform_point({double(map(i, j, k, 0)), double(map(i, j, k, 1)), double(map(i, j, k, 2))});
    a.max_corner_distance_mm = std::max(a.max_corner_distance_mm, length(w - v));
    for (int r = 0; r < 3; ++r)
      if (map(i, j, k, r) < 0 || map(i, j, k, r) >= ref.dims[r]) {
        a.error = "our grid reaches outside the reference grid";
        return a;
      }
  }
  for (std::int64_t k = 0; k < ours.dims[2]; ++k)
    for (std::int64_t j = 0; j < ours.dims[1]; ++j)
      for (std::int64_t i = 0; i < ours.dims[0]; ++i) {
        ++a.compared;
        if (same(ours.value(i, j, k), ref.value(map(i, j, k, 0), map(i, j, k, 1), map(i, j, k, 2), t))) continue;
        ++a.differing;
        if (a.first_bad_k < 0) a.first_bad_k = k;
        a.last_bad_k = k;
      }
  return a;
}

}  // namespace isocast::testing
