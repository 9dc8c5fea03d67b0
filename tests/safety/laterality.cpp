#include "tests/safety/laterality.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>

#include "io/nrrd.h"
#include "samples/dicom_writer.h"
#include "tests/io/io_test_util.h"

namespace isocast::safety {

namespace fs = std::filesystem;

namespace {

constexpr std::int64_t kN = 37;       // samples per axis
constexpr double kSpacing = 2.5;      // mm
constexpr double kCentre = (kN - 1) / 2.0;

double marker_value(const Vec3& p) {
  double v = 0;
  for (const Vec3& c : {kLeft, kAnterior, kSuperior}) {
    const double d = length(p - c);
    v = std::max(v, std::clamp((kMarkerRadius - d) / 3.0 + 0.5, 0.0, 1.0));
  }
  return 1000 * v;
}

// An affine with columns c0, c1, c2 that puts the grid's centre at the origin.
Mat4 centred(const Vec3& c0, const Vec3& c1, const Vec3& c2) {
  return Mat4::from_columns(c0, c1, c2, -kCentre * (c0 + c1 + c2));
}

// Rotation by `deg` about the unit axis `a` (Rodrigues), applied to v.
Vec3 rotate(const Vec3& v, Vec3 a, double deg) {
  a = normalize(a);
  const double t = deg * M_PI / 180, c = std::cos(t), s = std::sin(t);
  return v * c + cross(a, v) * s + a * (dot(a, v) * (1 - c));
}

// LPS <-> RAS: negate x and y.
Vec3 flip_xy(const Vec3& v) { return {-v.x, -v.y, v.z}; }

std::string samples_bytes(const Volume& v) {
  std::string out;
  for (std::int64_t k = 0; k < kN; ++k)
    for (std::int64_t j = 0; j < kN; ++j)
      for (std::int64_t i = 0; i < kN; ++i) {
        const auto s = static_cast<std::int16_t>(v.value(i, j, k));
        out.append(reinterpret_cast<const char*>(&s), sizeof s);
      }
  return out;
}

// NIfTI-1 fields of the phantom grid (int16, 37^3, pixdim 2.5).
iotest::Nifti1Fields nifti_fields() {
  iotest::Nifti1Fields f;
  f.dims = {kN, kN, kN};
  f.pixdim[1] = f.pixdim[2] = f.pixdim[3] = static_cast<float>(kSpacing);
  return f;
}

void write_nifti(const fs::path& path, const iotest::Nifti1Fields& f, const Volume& v) {
  iotest::write_file(path, iotest::nifti1_header(f) + samples_bytes(v));
}

}  // namespace

Volume laterality_volume(std::array<std::int64_t, 3> dims, const Mat4& affine) {
  std::vector<std::int16_t> s(static_cast<std::size_t>(dims[0] * dims[1] * dims[2]));
  for (std::int64_t k = 0; k < dims[2]; ++k)
    for (std::int64_t j = 0; j < dims[1]; ++j)
      for (std::int64_t i = 0; i < dims[0]; ++i) {
        const Vec3 p = affine.transform_point({double(i), double(j), double(k)});
        s[i + dims[0] * (j + dims[1] * k)] = static_cast<std::int16_t>(std::lround(marker_value(p)));
      }
  Volume v = Volume::from_int16(dims, std::move(s), affine);
  v.modality = "CT";
  return v;
}

std::vector<PhantomFile> write_laterality_files(const fs::path& dir) {
  const std::array<std::int64_t, 3> dims{kN, kN, kN};
  const double h = kSpacing;
  std::vector<PhantomFile> out;

  // NIfTI, sform only (code 1): the canonical RAS+ grid, i towards the
  // patient's right, j anterior, k superior (LPS columns -X, -Y, +Z).
  {
    const Mat4 lps = centred({-h, 0, 0}, {0, -h, 0}, {0, 0, h});
    iotest::Nifti1Fields f = nifti_fields();
    f.sform_code = 1;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) f.srow[r][c] = static_cast<float>((r < 2 ? -1 : 1) * lps(r, c));
    write_nifti(dir / "sform_ras.nii", f, laterality_volume(dims, lps));
    out.push_back({"nifti-sform-ras", "sform_ras.nii"});
  }
  // NIfTI, qform only (code 1): rotated 90 degrees about +z (RAS), qfac -1
  // (k towards inferior). R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]], quaternion
  // (a, b, c, d) = (cos 45, 0, 0, sin 45); RAS columns R * diag(h, h, -h).
  {
    const Vec3 ras0{0, h, 0}, ras1{-h, 0, 0}, ras2{0, 0, -h};
    const Mat4 lps = centred(flip_xy(ras0), flip_xy(ras1), flip_xy(ras2));
    iotest::Nifti1Fields f = nifti_fields();
    f.qform_code = 1;
    f.pixdim[0] = -1;
    f.quatern[2] = static_cast<float>(std::sqrt(0.5));
    const Vec3 o = flip_xy(lps.column(3));
    f.qoffset[0] = static_cast<float>(o.x), f.qoffset[1] = static_cast<float>(o.y), f.qoffset[2] = static_cast<float>(o.z);
    write_nifti(dir / "qform_only.nii", f, laterality_volume(dims, lps));
    out.push_back({"nifti-qform-only", "qform_only.nii"});
  }
  // NRRD in LPS (save_nrrd), an oblique grid: 30 degrees about (1, 2, 3).
  {
    const Vec3 a{1, 2, 3};
    const Mat4 lps = centred(rotate({h, 0, 0}, a, 30), rotate({0, h, 0}, a, 30), rotate({0, 0, h}, a, 30));
    save_nrrd(laterality_volume(dims, lps), dir / "lps.nrrd", NrrdEncoding::Raw);
    out.push_back({"nrrd-lps-oblique", "lps.nrrd"});
  }
  // NRRD in RAS, written by hand: i towards the right, j superior, k
  // anterior (a coronal stack), LPS columns -X, +Z, -Y.
  {
    const Mat4 lps = centred({-h, 0, 0}, {0, 0, h}, {0, -h, 0});
    auto v3 = [](const Vec3& v) {
      char b[96];
      std::snprintf(b, sizeof b, "(%.17g,%.17g,%.17g)", v.x, v.y, v.z);
      return std::string(b);
    };
    std::string hdr = "NRRD0004\ntype: int16\ndimension: 3\nspace: right-anterior-superior\nsizes: 37 37 37\n";
    hdr += "space directions: " + v3(flip_xy(lps.column(0))) + " " + v3(flip_xy(lps.column(1))) + " " +
           v3(flip_xy(lps.column(2))) + "\n";
    hdr += "endian: little\nencoding: raw\nspace origin: " + v3(flip_xy(lps.column(3))) + "\n\n";
    iotest::write_file(dir / "ras.nrrd", hdr + samples_bytes(laterality_volume(dims, lps)));
    out.push_back({"nrrd-ras-coronal", "ras.nrrd"});
  }
  // DICOM, flipped: rows towards the patient's right (X = -L), columns
  // towards anterior (Y = -P), slices stored from superior to inferior.
  {
    const Mat4 lps = centred({-h, 0, 0}, {0, -h, 0}, {0, 0, -h});
    DicomWriteOptions o;
    o.reverse_instance_numbers = true;
    o.shuffle_names = true;
    write_dicom_series(laterality_volume(dims, lps), dir / "dicom_flipped", o);
    out.push_back({"dicom-flipped", "dicom_flipped"});
  }
  // DICOM, oblique: the image plane turned 25 degrees about (2, -1, 1).
  {
    const Vec3 a{2, -1, 1};
    const Mat4 lps = centred(rotate({h, 0, 0}, a, 25), rotate({0, h, 0}, a, 25), rotate({0, 0, h}, a, 25));
    write_dicom_series(laterality_volume(dims, lps), dir / "dicom_oblique");
    out.push_back({"dicom-oblique", "dicom_oblique"});
  }
  return out;
}

std::vector<Blob> find_blobs(const Image8& im) {
  const int w = im.width, h = im.height, c = im.channels;
  auto lit = [&](int x, int y) {
    const std::uint8_t* p = &im.pixels[(static_cast<std::size_t>(y) * w + x) * c];
    return c == 4 ? p[3] > 0 : p[0] >= 128;
  };
  std::vector<int> seen(static_cast<std::size_t>(w) * h, 0);
  std::vector<Blob> blobs;
  for (int y0 = 0; y0 < h; ++y0)
    for (int x0 = 0; x0 < w; ++x0) {
      if (seen[y0 * w + x0] || !lit(x0, y0)) continue;
      Blob b;
      std::vector<std::pair<int, int>> stack{{x0, y0}};
      seen[y0 * w + x0] = 1;
      while (!stack.empty()) {
        const auto [x, y] = stack.back();
        stack.pop_back();
        b.x += x, b.y += y, ++b.pixels;
        const int nb[4][2] = {{x + 1, y}, {x - 1, y}, {x, y + 1}, {x, y - 1}};
        for (const auto& n : nb)
          if (n[0] >= 0 && n[0] < w && n[1] >= 0 && n[1] < h && !seen[n[1] * w + n[0]] && lit(n[0], n[1])) {
            seen[n[1] * w + n[0]] = 1;
            stack.push_back({n[0], n[1]});
          }
      }
      b.x /= b.pixels, b.y /= b.pixels;
      blobs.push_back(b);
    }
  return blobs;
}

PixelPos project_orthographic(const Vec3& p, const Vec3& position, const Vec3& look_at, const Vec3& up,
                              double height_mm, int width, int height) {
  const Vec3 f = normalize(look_at - position), r = normalize(cross(f, up)), u = cross(r, f);
  const double width_mm = height_mm * width / height;
  // u_img = (px + 0.5) / width - 0.5, v_img = 0.5 - (py + 0.5) / height.
  const double ui = dot(p - position, r) / width_mm, vi = dot(p - position, u) / height_mm;
  return {(ui + 0.5) * width - 0.5, (0.5 - vi) * height - 0.5};
}

void expect_blobs_at(const Image8& image, const std::vector<std::pair<std::string, PixelPos>>& expected,
                     const std::string& what) {
  const std::vector<Blob> blobs = find_blobs(image);
  ASSERT_EQ(blobs.size(), expected.size()) << what << ": blobs of lit pixels";
  for (const auto& [name, want] : expected) {
    const auto near = std::find_if(blobs.begin(), blobs.end(), [&](const Blob& b) {
      return std::abs(b.x - want.x) <= 1 && std::abs(b.y - want.y) <= 1;
    });
    std::string found;
    for (const Blob& b : blobs) found += " (" + std::to_string(b.x) + ", " + std::to_string(b.y) + ")";
    EXPECT_NE(near, blobs.end()) << what << ": the " << name << " marker should be at pixel (" << want.x << ", "
                                 << want.y << "); blobs at" << found;
    if (near != blobs.end()) {
      EXPECT_GE(near->pixels, 20) << what << ": " << name;
    }
  }
}

void expect_anterior_layout(const Image8& image, const std::string& what) {
  std::vector<Blob> b = find_blobs(image);
  ASSERT_EQ(b.size(), 3u) << what << ": blobs of lit pixels";
  // The rightmost is taken as the left marker, the topmost of the others as
  // the superior one; a flipped image then breaks the rows or columns.
  std::sort(b.begin(), b.end(), [](const Blob& p, const Blob& q) { return p.x > q.x; });
  const Blob left = b[0];
  const Blob superior = b[1].y < b[2].y ? b[1] : b[2], anterior = b[1].y < b[2].y ? b[2] : b[1];
  EXPECT_NEAR(left.y, anterior.y, 1) << what << ": the left marker level with the anterior one";
  EXPECT_GT(left.x, anterior.x + 5) << what << ": the left marker on the image's right";
  EXPECT_NEAR(superior.x, anterior.x, 1) << what << ": the superior marker above the anterior one";
  EXPECT_LT(superior.y, anterior.y - 5) << what << ": the superior marker at the top";
}

}  // namespace isocast::safety
