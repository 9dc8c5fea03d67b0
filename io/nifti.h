// NIfTI-1 / NIfTI-2 (.nii, .nii.gz, .hdr/.img) through niftilib.
//
// Reading: sizeof_hdr (348 or 540, either byte order), the magic, dim[] and
// the datatype are checked from the raw header bytes first, so a broken
// file is an IoError that says what is wrong; niftilib then decodes the
// header. Every scalar datatype is read (complex, RGB and binary are
// refused). Samples are raw * scl_slope + scl_inter, with no scaling when
// scl_slope is 0 or not finite. The affine is the sform when sform_code > 0,
// else the qform when qform_code > 0, else diag(pixdim) (CONVENTIONS.md),
// with a warning when sform and qform place the grid's corners more than
// 0.001 mm apart; RAS is turned to LPS by negating the first two rows, and
// metre or micron units are scaled to mm. A 4D file loads
// LoadOptions::volume_index (default 0) with a warning. NaN / infinite
// samples are counted and replaced by the finite minimum with a warning, or
// refused (LoadOptions::non_finite); niftilib is not used for the samples
// because it silently turns them into 0.
#pragma once

#include <filesystem>

#include "io/load_options.h"

namespace isocast {

Volume load_nifti(const std::filesystem::path& path, const LoadOptions& options);
// The header only (dims, sample type, affine, description, warnings): no
// sample is read. The type is the header's (detail::header_sample_type); an
// uncompressed file too short for its samples gets a problem.
SeriesInfo describe_nifti(const std::filesystem::path& path, const LoadOptions& options);

// .nii or .nii.gz; int16 samples as DT_INT16, float32 as DT_FLOAT32. The
// sform (code 1, scanner) holds the exact affine; the qform (code 1) is
// written too unless the affine is sheared, which a qform cannot express.
// NIfTI-1 when its float32 srow holds the affine exactly, NIfTI-2 (double
// srow) otherwise, so a round trip keeps the affine to 1e-6 mm. Atomic: a
// temporary file in the same folder, renamed into place.
void save_nifti(const Volume& volume, const std::filesystem::path& path);

}  // namespace isocast
