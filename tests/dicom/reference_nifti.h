// A minimal NIfTI-1 reader for the DICOM tests (.nii or .nii.gz through
// zlib), independent of the project's own NIfTI loader, and a comparison of
// a loaded DICOM volume with a dcm2niix reference at the same world points.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "core/volume.h"

namespace isocast::testing {

struct ReferenceNifti {
  std::array<std::int64_t, 4> dims{1, 1, 1, 1};  // x, y, z, t
  std::vector<double> raw;       // stored values, before scl_slope
  double slope = 1, intercept = 0;  // scl_slope / scl_inter (1, 0 when unset)
  Mat4 affine_lps;               // sform, else qform, RAS negated to LPS
  double value(std::int64_t i, std::int64_t j, std::int64_t k, std::int64_t t = 0) const {
    return raw[static_cast<std::size_t>(i + dims[0] * (j + dims[1] * (k + dims[2] * t)))] * slope + intercept;
  }
};

// Throws std::runtime_error on anything it does not understand.
ReferenceNifti read_reference_nifti(const std::filesystem::path& path);

struct Agreement {
  double max_corner_distance_mm = 0;  // |M_ours c - M_ref P(c)| over the 8 corners
  std::int64_t compared = 0;          // voxels compared
  std::int64_t differing = 0;         // voxels where `same` was false
  std::int64_t first_bad_k = -1, last_bad_k = -1;  // slices holding them
  std::string error;                  // non-empty: the grids do not map onto each other
};

// Maps every voxel of `ours` to the reference voxel at the same world point
// (the index maps must be a signed permutation plus an integer shift) and
// compares samples with `same(ours, ref)`.
Agreement compare_with_reference(const Volume& ours, const ReferenceNifti& ref, std::int64_t t,
                                 const std::function<bool(double, double)>& same);

}  // namespace isocast::testing
