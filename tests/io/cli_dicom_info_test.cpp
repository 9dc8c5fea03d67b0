// `isocast info` and `project` on DICOM folders, run as the isocast
// executable: text in other character sets, folders without a loadable
// series, MONOCHROME1 grey output.
#include <gtest/gtest.h>

#include <fstream>
#include <set>
#include <nlohmann/json.hpp>

#include "io/image_io.h"
#include "samples/dicom_writer.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

std::string exe() { return testing::isocast_exe().string(); }

// `isocast ARGS` with stdout only (testing::run adds stderr to the output).
std::string quiet(const std::string& args) { return "(" + exe() + " " + args + " 2>/dev/null)"; }

Volume small(std::int64_t slices = 2) {
  return Volume::from_int16({4, 3, slices}, std::vector<std::int16_t>(static_cast<std::size_t>(12 * slices), 7));
}

// A GB18030 description, and a problem naming files whose names are not
// UTF-8 (a slice removed from the middle): JSON that parses.
TEST(CliDicomInfo, JsonOfOtherCharacterSetsParses) {
  const auto dir = testing::scratch_dir("cli_info_gb18030");
  DicomWriteOptions o;
  o.specific_character_set = "GB18030";
  o.series_description = "\xd0\xd8\xb2\xbf";  // "胸部"
  o.file_prefix = "IM\xe9";                   // Latin-1 in the file name
  const auto files = write_dicom_series(small(4), dir, o);
  std::string out;
  ASSERT_EQ(testing::run(quiet("info --json '" + dir.string() + "'"), &out), 0) << out;
  auto j = nlohmann::json::parse(out);
  ASSERT_EQ(j["series"].size(), 1u);
  EXPECT_EQ(j["series"][0]["description"], "\xe8\x83\xb8\xe9\x83\xa8");
  fs::remove(files[1]);
  // The only series has a problem: nothing loadable, a failure after the listing.
  EXPECT_EQ(testing::run(quiet("info --json '" + dir.string() + "'"), &out), 1);
  j = nlohmann::json::parse(out);
  ASSERT_EQ(j["series"].size(), 1u);
  const std::string problem = j["series"][0]["problems"].at(0);
  EXPECT_NE(problem.find("slice spacing"), std::string::npos) << problem;
  EXPECT_NE(problem.find("IM\xef\xbf\xbd_0003.dcm"), std::string::npos) << problem;  // U+FFFD for the byte
}

// Files that cannot be read as DICOM are listed as unreadable files, not
// as a series of 0 x 0 x 0; with nothing loadable, info exits 1.
TEST(CliDicomInfo, UnreadableFilesAreListedAndNothingLoadableFails) {
  const auto dir = testing::scratch_dir("cli_info_unreadable");
  const auto files = write_dicom_series(small(), dir);
  for (const auto& f : files) fs::resize_file(f, 200);  // inside the file meta information
  std::string out;
  ASSERT_EQ(testing::run(quiet("info --json '" + dir.string() + "'"), &out), 1) << out;
  const auto j = nlohmann::json::parse(out);
  EXPECT_TRUE(j["series"].empty()) << out;
  ASSERT_EQ(j["unreadable"].size(), 2u) << out;
  for (std::size_t n = 0; n < 2; ++n) {
    const std::string u = j["unreadable"][n];
    EXPECT_EQ(u.rfind(files[n].string() + ": cannot be read as DICOM", 0), 0u) << u;
  }
  ASSERT_EQ(testing::run(exe() + " info '" + dir.string() + "'", &out), 1) << out;
  EXPECT_NE(out.find(": 0 series"), std::string::npos) << out;
  EXPECT_NE(out.find("unreadable file: " + files[0].string()), std::string::npos) << out;
  EXPECT_EQ(out.find("confidence"), std::string::npos) << out;
  EXPECT_NE(out.find("no loadable series (0 with problems, 2 unreadable file(s))"), std::string::npos) << out;
  // An empty folder has nothing loadable either.
  EXPECT_EQ(testing::run(exe() + " info '" + testing::scratch_dir("cli_info_empty").string() + "'", &out), 1) << out;
}

// MONOCHROME1: the same samples project to the inverted grey (255 - g).
TEST(CliDicomProject, Monochrome1IsInvertedInGreyOutput) {
  const auto dir = testing::scratch_dir("cli_project_mono");
  std::vector<std::int16_t> v(24 * 20 * 6);
  for (std::size_t p = 0; p < v.size(); ++p) v[p] = static_cast<std::int16_t>((p * 37) % 2000 - 1000);
  const Volume volume = Volume::from_int16({24, 20, 6}, v, Mat4::from_columns({0.8, 0, 0}, {0, 0.8, 0}, {0, 0, 2}, {0, 0, 0}));
  std::ofstream(dir / "spec.json") << R"({"mode": "mpr", "width": 24, "height": 20,
      "plane": {"orientation": "axial", "pixel_mm": 0.8}, "window": {"center": 0, "width": 2000}})";
  Image8 grey[2];
  for (int mono1 = 0; mono1 < 2; ++mono1) {
    DicomWriteOptions o;
    o.monochrome1 = mono1 == 1;
    const auto series = dir / ("m" + std::to_string(mono1 + 1));
    write_dicom_series(volume, series, o);
    const auto png = dir / ("m" + std::to_string(mono1 + 1) + ".png");
    std::string out;
    ASSERT_EQ(testing::run(exe() + " project --input '" + series.string() + "' --spec '" + (dir / "spec.json").string() +
                               "' --out '" + png.string() + "'", &out), 0) << out;
    grey[mono1] = read_png(png);
  }
  ASSERT_EQ(grey[0].pixels.size(), grey[1].pixels.size());
  ASSERT_EQ(grey[0].pixels.size(), 24u * 20u * static_cast<std::size_t>(grey[0].channels));
  std::set<int> levels;
  for (std::size_t p = 0; p < grey[0].pixels.size(); ++p) {
    ASSERT_EQ(grey[1].pixels[p], 255 - grey[0].pixels[p]) << p;
    levels.insert(grey[0].pixels[p]);
  }
  EXPECT_GT(levels.size(), 50u);
}

}  // namespace
}  // namespace isocast
