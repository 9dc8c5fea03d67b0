// Loading any supported source into a Volume, and describing what a path holds.
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "io/load_options.h"
#include "core/progress.h"
#include "core/volume.h"

namespace isocast {

enum class Format { Nifti, Nrrd, Dicom, Unknown };
Format detect_format(const std::filesystem::path& path);

// Loads a volume; throws IoError naming the file and the problem (also for
// FIFOs, devices and, with options.root, files outside the root).
Volume load_volume(const std::filesystem::path& path, const LoadOptions& options = {});

// Describes every series/file found at path; throws IoError only when the
// path cannot be scanned at all. `unreadable` (may be null) gets the DICOM
// files that cannot be read far enough to tell their series (describe_dicom).
std::vector<SeriesInfo> describe(const std::filesystem::path& path,
                                 const LoadOptions& options = {},
                                 std::vector<std::string>* unreadable = nullptr);

// Writes a volume as NIfTI (.nii / .nii.gz) or NRRD (.nrrd), by extension.
void save_volume(const Volume& volume, const std::filesystem::path& path);

}  // namespace isocast
