// Placeholder until the DICOM series loader lands (DICOM issue).
#include "io/dicom.h"

#include "io/error.h"

namespace isocast {
std::vector<SeriesInfo> describe_dicom(const std::filesystem::path& path, const LoadOptions&) {
  throw IoError(path.string(), "DICOM reading is not built yet");
}
Volume load_dicom(const std::filesystem::path& path, const LoadOptions&) {
  throw IoError(path.string(), "DICOM reading is not built yet");
}
}  // namespace isocast
