// Loading any supported source into a Volume, and describing what a path holds.
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "io/progress.h"
#include "io/volume.h"

namespace isocast {

class ReadLog;  // io/load_identity.h
class InputRoot;  // io/file_access.h

// What to do with NaN or infinite samples (NIfTI float data). They never
// reach the renderer: either replaced by the finite minimum with a warning
// that counts them, or the load is refused.
enum class NonFinitePolicy { ReplaceWithMinimum, Refuse };

struct LoadOptions {
  std::optional<std::string> series_uid;  // DICOM: which series (required when several)
  int volume_index = 0;                   // 4D NIfTI / DICOM time series: which volume
  NonFinitePolicy non_finite = NonFinitePolicy::ReplaceWithMinimum;
  bool allow_nonuniform = false;          // DICOM: load series with irregular slice spacing
  Progress* progress = nullptr;           // may be null
  ReadLog* read_log = nullptr;            // may be null: told of every file before it is read
  // Non-null: every file the loader opens (the path itself, folder entries,
  // NIfTI pairs, NRRD data files, DICOM instances) must resolve inside this
  // folder (io/file_access.h). Null: any file, as the CLI opens them. Either
  // way only regular files (and folders to scan) are opened, never blocking.
  const InputRoot* root = nullptr;
};

// Tells options.read_log (when set) that the loader is about to read path.
void note_read(const LoadOptions& options, const std::filesystem::path& path);

// One series (DICOM) or one file (NIfTI/NRRD), as `isocast info` lists it.
struct SeriesInfo {
  std::optional<std::string> uid;  // null for NIfTI / NRRD
  std::array<std::int64_t, 3> dims{0, 0, 0};
  Vec3 spacing;
  Mat4 affine = Mat4::identity();
  std::string modality;
  std::string description;
  SampleType type = SampleType::Int16;
  std::int64_t files = 1;
  std::string confidence = "high";      // "low" when sorted by a fallback
  std::vector<std::string> warnings;
  std::vector<std::string> problems;    // non-empty: convert/render/serve refuse it
};

enum class Format { Nifti, Nrrd, Dicom, Unknown };
Format detect_format(const std::filesystem::path& path);

// Loads a volume; throws IoError naming the file and the problem (also for
// FIFOs, devices and, with options.root, files outside the root).
Volume load_volume(const std::filesystem::path& path, const LoadOptions& options = {});

// Describes every series/file found at path; throws IoError only when the
// path cannot be scanned at all.
std::vector<SeriesInfo> describe(const std::filesystem::path& path,
                                 const LoadOptions& options = {});

// Writes a volume as NIfTI (.nii / .nii.gz) or NRRD (.nrrd), by extension.
void save_volume(const Volume& volume, const std::filesystem::path& path);

}  // namespace isocast
