// The laterality phantom: three balls in LPS world space, on the patient's
// left, anterior and superior sides of the origin, sampled on any grid, and
// the files it is written to (every orientation convention the loaders
// read), plus finding its markers in a decoded image.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "io/image_io.h"
#include "core/volume.h"

namespace isocast::safety {

// Marker centres, LPS mm: +x is the patient's left, -y anterior, +z superior.
inline const Vec3 kLeft{30, 0, 0}, kAnterior{0, -30, 0}, kSuperior{0, 0, 30};
inline constexpr double kMarkerRadius = 7;  // mm; the 500 level of each ball
inline constexpr double kIso = 500;

// The phantom sampled at world = affine * (i, j, k): 1000 inside a ball, 0
// outside, a linear ramp 3 mm wide across each surface (500 at the radius).
Volume laterality_volume(std::array<std::int64_t, 3> dims, const Mat4& affine);

// One file (or DICOM folder) of the phantom, and how it was written.
struct PhantomFile {
  std::string name;            // test label
  std::filesystem::path path;  // relative to the folder written into
};

// Writes the phantom as: NIfTI-1 with only an sform (RAS), NIfTI-1 with
// only a qform (RAS, rotated and qfac -1), NRRD in LPS (save_nrrd, oblique),
// NRRD in RAS (written by hand), a DICOM series with flipped rows, columns
// and slice order, and an oblique DICOM series. Grids of 37^3 at 2.5 mm
// centred on the origin (the markers lie well inside every one).
std::vector<PhantomFile> write_laterality_files(const std::filesystem::path& dir);

// 4-connected blobs of lit pixels (alpha > 0 for RGBA images, grey >= 128
// for grey ones): their centroids in pixel coordinates.
struct Blob {
  double x = 0, y = 0;
  int pixels = 0;
};
std::vector<Blob> find_blobs(const Image8& image);

// The continuous pixel coordinate (px, py) a world point projects to in an
// orthographic view (CONVENTIONS.md, written out here).
struct PixelPos {
  double x, y;
};
PixelPos project_orthographic(const Vec3& p, const Vec3& position, const Vec3& look_at, const Vec3& up,
                              double height_mm, int width, int height);

// Expects exactly one blob near each expected position (within 1 px), and
// no others; `what` names the case in failures.
void expect_blobs_at(const Image8& image, const std::vector<std::pair<std::string, PixelPos>>& expected,
                     const std::string& what);

// For a view whose framing the test does not set (a default scene): three
// blobs, the left marker level with the anterior one and to its right, the
// superior one above it in its column (within 1 px, apart by > 5 px).
void expect_anterior_layout(const Image8& image, const std::string& what);

}  // namespace isocast::safety
