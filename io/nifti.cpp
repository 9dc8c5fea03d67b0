// Placeholder until the NIfTI reader lands (foundation issue).
#include "io/nifti.h"

#include "io/error.h"

namespace isocast {
Volume load_nifti(const std::filesystem::path& path, const LoadOptions&) {
  throw IoError(path.string(), "NIfTI reading is not built yet");
}
void save_nifti(const Volume&, const std::filesystem::path& path) {
  throw IoError(path.string(), "NIfTI writing is not built yet");
}
}  // namespace isocast
