// libFuzzer: one input = an attached-header NRRD file (.nrrd), loaded
// through load_nrrd. Anything but a Volume or an isocast::IoError is a finding.
#include <cstdint>

#include "fuzz/fuzz_util.h"
#include "io/error.h"
#include "io/nrrd.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto file = isocast::fuzz::scratch_file("fuzz_nrrd", ".nrrd");
  isocast::fuzz::write_input(file, data, size);
  try {
    const isocast::Volume v = isocast::load_nrrd(file, {});
    v.validate();
  } catch (const isocast::IoError&) {
  }
  return 0;
}
