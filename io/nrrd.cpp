// Placeholder until the NRRD reader lands (foundation issue).
#include "io/nrrd.h"

#include "io/error.h"

namespace isocast {
Volume load_nrrd(const std::filesystem::path& path, const LoadOptions&) {
  throw IoError(path.string(), "NRRD reading is not built yet");
}
void save_nrrd(const Volume&, const std::filesystem::path& path) {
  throw IoError(path.string(), "NRRD writing is not built yet");
}
}  // namespace isocast
