// Placeholder until the DICOM writer lands.
#include "samples/dicom_writer.h"

#include "io/error.h"

namespace isocast {
void write_dicom_series(const Volume&, const std::filesystem::path& dir, const DicomWriteOptions&) {
  throw IoError(dir.string(), "DICOM writing is not built yet");
}
}  // namespace isocast
