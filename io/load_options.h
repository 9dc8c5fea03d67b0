// What a load is asked for (LoadOptions) and what a scan finds
// (SeriesInfo): shared by the dispatcher (io/load.h) and the format
// readers (io/nifti.h, io/nrrd.h, io/dicom.h), which include only this.
#pragma once

#include <array>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry.h"
#include "core/progress.h"
#include "core/volume.h"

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

// Tells options.progress (Progress::reserve) the bytes of the final sample
// buffer of a volume of dims and type, before the loader allocates it.
void reserve_samples(const LoadOptions& options, const std::array<std::int64_t, 3>& dims, SampleType type);

// One series (DICOM) or one file (NIfTI/NRRD), as `isocast info` lists it.
struct SeriesInfo {
  std::optional<std::string> uid;  // null for NIfTI / NRRD
  std::optional<long> series_number;     // DICOM SeriesNumber (0020,0011), when present
  std::optional<std::string> study_uid;  // DICOM StudyInstanceUID (0020,000D), when present
  bool invert_display = false;           // MONOCHROME1: values kept, display inverted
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

}  // namespace isocast
