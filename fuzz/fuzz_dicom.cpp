// libFuzzer: one input = the bytes of one DICOM file. It goes through the
// header reader and the frame decoder exactly as load_dicom calls them, then
// through load_dicom itself (scan, series analysis, decoding, rescale).
// Anything but a clean return or an isocast::IoError is a finding.
#include <cstdint>
#include <numeric>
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
    const auto header = isocast::dicom::read_header(file);
    if (header && header->problem.empty()) decode_all(*header);
  } catch (const isocast::IoError&) {
  }
  try {
    isocast::load_dicom(file, {});
  } catch (const isocast::IoError&) {
  }
  return 0;
}
