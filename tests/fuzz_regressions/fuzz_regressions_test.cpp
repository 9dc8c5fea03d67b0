// Every crash the fuzzers (fuzz/) found, as a regression test: the input
// is kept under inputs/, named after the crash (<harness>_<what>_<hash>),
// and must now be refused with the documented error instead of crashing.
// The fuzz_http input (inputs/http_invalid_utf8_path_*.http: a request path
// of invalid UTF-8 made the 404 body's json dump() throw on an HTTP worker
// thread, std::terminate) is kept for reference; its fix and test are in
// server/server.cpp and tests/server.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/dicom.h"
#include "io/error.h"
#include "render/scene.h"
#include "render/scene_json.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

// The committed inputs whose names start with `prefix`, sorted.
std::vector<fs::path> inputs(const std::string& prefix) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(fs::path(ISOCAST_SOURCE_DIR) / "tests" / "fuzz_regressions" / "inputs"))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

std::string read_text(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// fuzz_scene: numbers beyond double (31e308) made nlohmann's out_of_range
// escape parse_scene / apply_changes, which promise std::invalid_argument.
TEST(FuzzRegressions, SceneInputsAreInvalidArguments) {
  const auto files = inputs("scene_");
  ASSERT_FALSE(files.empty());
  Scene base;
  base.tissues.resize(1);
  for (const auto& f : files) {
    const std::string text = read_text(f);
    try {
      parse_scene(text);
      ADD_FAILURE() << f << ": accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("scene: not valid JSON"), std::string::npos) << e.what();
    }
    EXPECT_THROW(apply_changes(base, text), std::invalid_argument) << f;
  }
}

TEST(FuzzRegressions, NumberOverflowNamesTheProblem) {
  try {
    parse_scene(R"({"tissues": [{"iso": 1e400}]})");
    FAIL() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("number overflow"), std::string::npos) << e.what();
  }
}

// fuzz_scene: a cut-plane normal [1, -2, 0], normalised when parsed,
// normalised again when its JSON was parsed back, moved in the last bit: a
// scene did not round-trip through JSON. Accepted scenes must.
TEST(FuzzRegressions, AcceptedScenesRoundTrip) {
  const auto files = inputs("roundtrip_");
  ASSERT_FALSE(files.empty());
  for (const auto& f : files) {
    const std::string once = scene_to_json(parse_scene(read_text(f)));
    EXPECT_EQ(scene_to_json(parse_scene(once)), once) << f;
  }
}

// fuzz_dicom: every input is refused with an IoError naming the file.
// oom_deflated: (0002,0010) with the unknown VR "UA", which DCMTK reads with
// a 4-byte length (775,040,561) and allocated when the header was read; the
// structure pre-scan took the VR as 2-byte and missed it. Now refused first.
// oom_meta_group_length: a deflated file whose (0002,0000) group length
// covers a (0013,0000) element; DCMTK took it for meta information and began
// inflating after it, the pre-scan before it, and DCMTK allocated a Value
// Length of 1,212,370,720 the pre-scan never saw. DCMTK now ends the meta
// group where the pre-scan does (tests/hostile_dicom bounds its heap).
// timeout_jpeg_tem: a lossless JPEG fragment with a TEM marker (FF 01)
// before its frame header; DCMTK's decoder looped on it forever. Refused
// first (io/dicom_codecs.cpp check_jpeg_markers).
// zero_pixel_spacing: PixelSpacing "0.9\0<byte>9" reads as 0.9 and 0, so the
// affine was singular and Volume::validate's std::invalid_argument escaped
// load_dicom; now a problem of the series, named before decoding.
TEST(FuzzRegressions, DicomInputsAreIoErrors) {
  const auto files = inputs("dicom_");
  ASSERT_FALSE(files.empty());
  for (const auto& f : files) {
    try {
      load_dicom(f, {});
      ADD_FAILURE() << f << ": loaded";
    } catch (const IoError& e) {
      EXPECT_NE(std::string(e.what()).find(f.string()), std::string::npos) << e.what();
      if (f.filename().string().find("oom_deflated") != std::string::npos) {
        EXPECT_NE(std::string(e.what()).find("Value Length 775040561 of TransferSyntaxUID (0002,0010) exceeds"),
                  std::string::npos) << e.what();
      }
      if (f.filename().string().find("zero_pixel_spacing") != std::string::npos) {
        EXPECT_NE(std::string(e.what()).find("pixel spacing 0.9 x 0 mm, slice step 2 mm: the voxel-to-patient affine "
                                             "is singular"),
                  std::string::npos) << e.what();
      }
    }
  }
}

}  // namespace
}  // namespace isocast
