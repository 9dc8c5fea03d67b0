// Helpers for the io tests: phantom volumes with oblique and sheared
// affines, byte-level file edits, and error capture.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "io/error.h"
#include "io/load.h"

namespace isocast::iotest {

namespace fs = std::filesystem;

// Rotation by 30 degrees about (1, 2, 3), spacing 0.7 x 0.8 x 1.5, origin
// (-100.25, 37.3, 12.1): an oblique affine no float32 holds exactly.
Mat4 oblique_affine();
// A gantry-tilt shear: column 2 leans by (0.3, -0.2) mm per slice.
Mat4 sheared_affine();
// An axis-aligned affine whose elements are all exact in float32.
Mat4 simple_affine();

// 11 x 7 x 5 volumes with distinct values: int16 in [-1200, 2800], or
// float32 non-integers.
Volume int16_phantom(const Mat4& affine);
Volume float_phantom(const Mat4& affine);

std::string read_file(const fs::path& p);
void write_file(const fs::path& p, const std::string& bytes);
std::string gunzip_file(const fs::path& p);
void gzip_file(const fs::path& p, const std::string& bytes);

template <typename T>
void put(std::string& bytes, std::size_t offset, T value) {
  std::memcpy(bytes.data() + offset, &value, sizeof value);
}
template <typename T>
T get(const std::string& bytes, std::size_t offset) {
  T v;
  std::memcpy(&v, bytes.data() + offset, sizeof v);
  return v;
}

// The IoError message of loading path; a test failure when it loads.
std::string load_error(const fs::path& path, const LoadOptions& options = {});

// A NIfTI-1 header (348 bytes + 4 bytes of extension flag) written field
// by field from the NIfTI-1 specification, independent of niftilib.
struct Nifti1Fields {
  std::vector<std::int16_t> dims;  // dim[1..]
  std::int16_t datatype = 4;
  std::int16_t bitpix = 16;
  float pixdim[4] = {1, 1, 1, 1};  // qfac, dx, dy, dz
  float scl_slope = 0, scl_inter = 0;
  std::int16_t qform_code = 0, sform_code = 0;
  float quatern[3] = {0, 0, 0}, qoffset[3] = {0, 0, 0};
  float srow[3][4] = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}};
  bool big_endian = false;   // every field byte-swapped (on this little-endian host)
  const char* magic = "n+1";  // "ni1" for a .hdr/.img pair
  float vox_offset = 352;
};
std::string nifti1_header(const Nifti1Fields& f);

// Files in a folder with their sizes, to check a load wrote nothing there.
std::vector<std::pair<std::string, std::uintmax_t>> listing(const fs::path& dir);

}  // namespace isocast::iotest
