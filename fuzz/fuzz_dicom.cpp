// libFuzzer: one input = the bytes of one DICOM file, loaded by load_dicom:
// the header reader (dicom::read_header: structure pre-scan, DCMTK header
// parse), series analysis, the frame decoder (dicom::decode_frames: native,
// RLE, JPEG, JPEG-LS, JPEG 2000, mosaics) and rescale. When the series
// analysis refuses a file whose header is sound (geometry), its frames are
// still decoded through decode_frames, so the decoders see those inputs too.
// Anything but a clean return or an isocast::IoError is a finding.
#include <cstdint>
#include <numeric>
#include <string_view>
#include <vector>

#include "fuzz/fuzz_util.h"
#include "io/dicom.h"
#include "io/dicom_file.h"
#include "io/error.h"

namespace {

// Decodes every frame the header declares, as load_dicom's jobs do.
void decode_all(const isocast::dicom::FileInfo& header) {
  std::vector<std::int64_t> frames(static_cast<std::size_t>(header.frames));
  std::iota(frames.begin(), frames.end(), 0);
  const std::size_t expected = std::size_t(header.rows) * header.columns;
  isocast::dicom::decode_frames(header, frames, [&](std::size_t, std::span<const std::int32_t> values) {
    if (values.size() != expected) __builtin_trap();  // the sink's contract
  });
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  isocast::dicom::initialise_dcmtk();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto file = isocast::fuzz::scratch_file("fuzz_dicom", ".dcm");
  isocast::fuzz::write_input(file, data, size);
  try {
    isocast::load_dicom(file, {});
    return 0;
  } catch (const isocast::IoError& e) {
    if (std::string_view(e.what()).find("series ") == std::string_view::npos) return 0;
  }
  try {
    const auto header = isocast::dicom::read_header(file);
    if (header && header->problem.empty()) decode_all(*header);
  } catch (const isocast::IoError&) {
  }
  return 0;
}
