// The `info` and `convert` commands, run as the isocast executable.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "io/nifti.h"
#include "io/nrrd.h"
#include "tests/common/testing.h"
#include "tests/io/io_test_util.h"

namespace isocast {
namespace {

using namespace iotest;

std::string exe() { return testing::isocast_exe().string(); }

// stdout only (stderr is dropped), so JSON parses cleanly.
int run_stdout(const std::string& args, std::string* out) {
  return testing::run(exe() + " " + args + " 2>/dev/null", out);
}

TEST(CliInfo, JsonDescribesANiftiFile) {
  const auto dir = testing::scratch_dir("cli_info_json");
  Volume v = int16_phantom(oblique_affine());
  v.series_description = "phantom";
  save_nifti(v, dir / "v.nii.gz");
  std::string out;
  ASSERT_EQ(run_stdout("info --json " + (dir / "v.nii.gz").string(), &out), 0) << out;
  const auto j = nlohmann::json::parse(out);
  ASSERT_EQ(j.size(), 2u);
  EXPECT_TRUE(j["unreadable"].empty());
  ASSERT_EQ(j["series"].size(), 1u);
  const auto& s = j["series"][0];
  EXPECT_TRUE(s["uid"].is_null());
  EXPECT_EQ(s["dims"], nlohmann::json({11, 7, 5}));
  EXPECT_EQ(s["type"], "int16");
  EXPECT_EQ(s["description"], "phantom");
  EXPECT_EQ(s["files"], 1);
  EXPECT_TRUE(s["warnings"].empty());
  EXPECT_TRUE(s["problems"].empty());
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) EXPECT_NEAR(s["affine"][r][c].get<double>(), v.affine(r, c), 1e-9);
  const Vec3 sp = v.spacing();
  EXPECT_NEAR(s["spacing"][0].get<double>(), sp.x, 1e-9);
  EXPECT_NEAR(s["spacing"][2].get<double>(), sp.z, 1e-9);
}

TEST(CliInfo, TextAndErrors) {
  const auto dir = testing::scratch_dir("cli_info_text");
  save_nrrd(float_phantom(simple_affine()), dir / "v.nrrd");
  std::string out;
  ASSERT_EQ(testing::run(exe() + " info " + (dir / "v.nrrd").string(), &out), 0) << out;
  EXPECT_NE(out.find("11 x 7 x 5"), std::string::npos) << out;
  EXPECT_NE(out.find("float32"), std::string::npos) << out;
  EXPECT_NE(out.find("RPS"), std::string::npos) << out;  // -x column: +i points right
  EXPECT_EQ(testing::run(exe() + " info " + (dir / "missing.nii").string(), &out), 1);
  EXPECT_NE(out.find("missing.nii: no such file"), std::string::npos) << out;
  write_file(dir / "bad.nii", std::string(400, 'x'));
  EXPECT_EQ(testing::run(exe() + " info --json " + (dir / "bad.nii").string(), &out), 1);
  EXPECT_NE(out.find("bad.nii"), std::string::npos) << out;
  EXPECT_NE(testing::run(exe() + " info", &out), 0);  // PATH is required
}

TEST(CliConvert, RoundTripsThroughEveryFormat) {
  const auto dir = testing::scratch_dir("cli_convert");
  const Volume v = float_phantom(sheared_affine());
  save_nifti(v, dir / "in.nii");
  std::string out;
  const std::pair<std::string, std::string> steps[] = {
      {"in.nii", "a.nrrd"}, {"a.nrrd", "b.nii.gz"}, {"b.nii.gz", "d.nrrd --nrrd-encoding raw"}};
  for (const auto& [from, to] : steps) {
    ASSERT_EQ(testing::run(exe() + " convert " + (dir / from).string() + " --out " + (dir / to).string(), &out), 0)
        << out;
  }
  const Volume back = load_volume(dir / "d.nrrd");
  EXPECT_TRUE(back.samples == v.samples);
  EXPECT_LE(back.affine.max_abs_diff(v.affine), 1e-6);
  EXPECT_EQ(read_file(dir / "d.nrrd").find("encoding: raw"), read_file(dir / "d.nrrd").find("encoding: "));
}

TEST(CliConvert, RefusesToOverwriteInputOrWriteBadOutput) {
  const auto dir = testing::scratch_dir("cli_convert_refuse");
  save_nifti(int16_phantom(simple_affine()), dir / "in.nii");
  const std::string before = read_file(dir / "in.nii");
  std::string out;
  EXPECT_EQ(testing::run(exe() + " convert " + (dir / "in.nii").string() + " --out " + (dir / "in.nii").string(), &out), 1);
  EXPECT_NE(out.find("overwrite the input"), std::string::npos) << out;
  EXPECT_EQ(testing::run(exe() + " convert " + (dir / "in.nii").string() + " --out " + (dir / "x.png").string(), &out), 1);
  EXPECT_NE(out.find("must end in"), std::string::npos) << out;
  // A folder input: the output may not land inside it.
  fs::create_directories(dir / "series");
  EXPECT_EQ(testing::run(exe() + " convert " + (dir / "series").string() + " --out " +
                             (dir / "series" / "x.nii").string(), &out), 1);
  EXPECT_NE(out.find("inside the input folder"), std::string::npos) << out;
  // A load failure leaves no output and no temporary behind.
  write_file(dir / "broken.nii", before.substr(0, 400));
  EXPECT_EQ(testing::run(exe() + " convert " + (dir / "broken.nii").string() + " --out " + (dir / "o.nii").string(), &out), 1);
  EXPECT_NE(out.find("truncated"), std::string::npos) << out;
  EXPECT_EQ(read_file(dir / "in.nii"), before);
  EXPECT_EQ(listing(dir).size(), 3u);  // in.nii, series/, broken.nii
}

}  // namespace
}  // namespace isocast
