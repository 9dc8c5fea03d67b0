// libFuzzer: one input = a NIfTI-1 or NIfTI-2 single file, loaded through
// load_nifti as .nii.gz when it starts with the gzip magic, else as .nii.
// Anything but a Volume or an isocast::IoError is a finding.
#include <cstdint>

#include "fuzz/fuzz_util.h"
#include "io/error.h"
#include "io/nifti.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto plain = isocast::fuzz::scratch_file("fuzz_nifti", ".nii");
  static const auto gzipped = isocast::fuzz::scratch_file("fuzz_nifti", ".nii.gz");
  const bool gz = size >= 2 && data[0] == 0x1f && data[1] == 0x8b;
  const auto& file = gz ? gzipped : plain;
  isocast::fuzz::write_input(file, data, size);
  try {
    const isocast::Volume v = isocast::load_nifti(file, {});
    v.validate();
  } catch (const isocast::IoError&) {
  }
  return 0;
}
