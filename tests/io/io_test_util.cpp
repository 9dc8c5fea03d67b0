#include "tests/io/io_test_util.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

namespace isocast::iotest {

namespace {

// Rodrigues' rotation matrix about a unit axis.
void rotation(const Vec3& axis, double angle, double r[3][3]) {
  const Vec3 a = normalize(axis);
  const double c = std::cos(angle), s = std::sin(angle), t = 1 - c;
  r[0][0] = t * a.x * a.x + c;       r[0][1] = t * a.x * a.y - s * a.z; r[0][2] = t * a.x * a.z + s * a.y;
  r[1][0] = t * a.x * a.y + s * a.z; r[1][1] = t * a.y * a.y + c;       r[1][2] = t * a.y * a.z - s * a.x;
  r[2][0] = t * a.x * a.z - s * a.y; r[2][1] = t * a.y * a.z + s * a.x; r[2][2] = t * a.z * a.z + c;
}

}  // namespace

Mat4 oblique_affine() {
  double r[3][3];
  rotation({1, 2, 3}, M_PI / 6, r);
  const double sp[3] = {0.7, 0.8, 1.5};
  auto col = [&](int c) { return Vec3{r[0][c] * sp[c], r[1][c] * sp[c], r[2][c] * sp[c]}; };
  return Mat4::from_columns(col(0), col(1), col(2), {-100.25, 37.3, 12.1});
}

Mat4 sheared_affine() {
  return Mat4::from_columns({0.9, 0, 0}, {0, 0.9, 0}, {0.3, -0.2, 2.5}, {-120.7, -80.1, 33.3});
}

Mat4 simple_affine() {
  return Mat4::from_columns({-0.5, 0, 0}, {0, 0.75, 0}, {0, 0, 2}, {64, -32.5, -100});
}

Volume int16_phantom(const Mat4& affine) {
  const std::array<std::int64_t, 3> d{11, 7, 5};
  std::vector<std::int16_t> v(d[0] * d[1] * d[2]);
  for (std::size_t n = 0; n < v.size(); ++n)
    v[n] = static_cast<std::int16_t>(static_cast<int>(n * 37 % 4001) - 1200);
  return Volume::from_int16(d, std::move(v), affine);
}

Volume float_phantom(const Mat4& affine) {
  const std::array<std::int64_t, 3> d{11, 7, 5};
  std::vector<float> v(d[0] * d[1] * d[2]);
  for (std::size_t n = 0; n < v.size(); ++n) v[n] = static_cast<float>(std::sin(0.37 * n) * 1000.0 + 0.125);
  return Volume::from_float(d, std::move(v), affine);
}

std::string read_file(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void write_file(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::string gunzip_file(const fs::path& p) {
  gzFile gz = gzopen(p.c_str(), "rb");
  std::string out;
  char buf[1 << 14];
  int n;
  while (gz && (n = gzread(gz, buf, sizeof buf)) > 0) out.append(buf, n);
  if (gz) gzclose(gz);
  return out;
}

void gzip_file(const fs::path& p, const std::string& bytes) {
  gzFile gz = gzopen(p.c_str(), "wb");
  gzwrite(gz, bytes.data(), static_cast<unsigned>(bytes.size()));
  gzclose(gz);
}

std::string load_error(const fs::path& path, const LoadOptions& options) {
  try {
    const Volume v = load_volume(path, options);
    ADD_FAILURE() << path << " loaded (" << v.dims[0] << "x" << v.dims[1] << "x" << v.dims[2]
                  << ") but should have failed";
  } catch (const IoError& e) {
    return e.what();
  }
  return "";
}

std::string nifti1_header(const Nifti1Fields& f) {
  std::string h(352, '\0');
  auto w = [&](std::size_t offset, auto value) {
    put(h, offset, value);
    if (f.big_endian) std::reverse(h.begin() + offset, h.begin() + offset + sizeof value);
  };
  w(0, std::int32_t{348});
  w(40, static_cast<std::int16_t>(f.dims.size()));
  for (std::size_t a = 0; a < 7; ++a) w(42 + 2 * a, std::int16_t(a < f.dims.size() ? f.dims[a] : 1));
  w(70, f.datatype);
  w(72, f.bitpix);
  for (int a = 0; a < 4; ++a) w(76 + 4 * a, f.pixdim[a]);
  w(108, f.vox_offset);
  w(112, f.scl_slope);
  w(116, f.scl_inter);
  w(252, f.qform_code);
  w(254, f.sform_code);
  for (int a = 0; a < 3; ++a) w(256 + 4 * a, f.quatern[a]);
  for (int a = 0; a < 3; ++a) w(268 + 4 * a, f.qoffset[a]);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) w(280 + 16 * r + 4 * c, f.srow[r][c]);
  std::memcpy(h.data() + 344, f.magic, 4);
  return h;
}

std::vector<std::pair<std::string, std::uintmax_t>> listing(const fs::path& dir) {
  std::vector<std::pair<std::string, std::uintmax_t>> out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    out.emplace_back(e.path().string(), e.is_regular_file() ? e.file_size() : 0);
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace isocast::iotest
