// NIfTI-1 / NIfTI-2 (.nii, .nii.gz, .hdr/.img) through niftilib.
#pragma once

#include <filesystem>

#include "io/load.h"

namespace isocast {

Volume load_nifti(const std::filesystem::path& path, const LoadOptions& options);
// .nii or .nii.gz; int16 samples as DT_INT16, float32 as DT_FLOAT32.
void save_nifti(const Volume& volume, const std::filesystem::path& path);

}  // namespace isocast
