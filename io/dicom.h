// DICOM series (classic and enhanced multi-frame) through DCMTK.
#pragma once

#include <filesystem>
#include <vector>

#include "io/load.h"

namespace isocast {

// path: a folder (scanned recursively) or a single DICOM file.
std::vector<SeriesInfo> describe_dicom(const std::filesystem::path& path, const LoadOptions& options);
Volume load_dicom(const std::filesystem::path& path, const LoadOptions& options);

}  // namespace isocast
