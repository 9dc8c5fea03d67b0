// `isocast phantom`: the executable lists, writes and refuses as documented.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>

#include "io/load.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

// Runs `isocast phantom ARGS [--out 'DIR']` (no --out when dir is empty).
int phantom(const std::string& args, const fs::path& dir, std::string* out) {
  std::string cmd = "'";
  cmd += testing::isocast_exe().string();
  cmd += "' phantom ";
  cmd += args;
  if (!dir.empty()) {
    cmd += " --out '";
    cmd += dir.string();
    cmd += "'";
  }
  return testing::run(cmd, out);
}

std::vector<std::string> names_in(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

TEST(PhantomCommand, ListsEveryPhantom) {
  std::string out;
  ASSERT_EQ(phantom("--list", {}, &out), 0) << out;
  for (const auto& p : phantom_list()) EXPECT_NE(out.find(p.name + " "), std::string::npos) << out;
}

TEST(PhantomCommand, WritesDicomAndRefusesANonEmptyFolder) {
  const fs::path dir = testing::scratch_dir("cli_phantom_dicom") / "cube";
  std::string out;
  ASSERT_EQ(phantom("cube", dir, &out), 0) << out;
  EXPECT_EQ(names_in(dir), (std::vector<std::string>{"IM_0001.dcm", "IM_0002.dcm"}));
  EXPECT_NE(out.find("dims 2 x 2 x 2"), std::string::npos) << out;
  EXPECT_NE(out.find("spacing 1 x 1 x 1 mm"), std::string::npos) << out;
  EXPECT_NE(out.find("wrote 2 files"), std::string::npos) << out;
  // Again: the folder is no longer empty.
  EXPECT_EQ(phantom("cube", dir, &out), 1) << out;
  EXPECT_NE(out.find("not empty"), std::string::npos) << out;
  EXPECT_NE(out.find(dir.string()), std::string::npos) << out;
  EXPECT_EQ(phantom("voxel --force", dir, &out), 0) << out;
  EXPECT_EQ(names_in(dir).size(), 3u);  // IM_0001..3 of the voxel overwrite the cube's
}

TEST(PhantomCommand, WritesNiftiThatLoadsBack) {
  const fs::path dir = testing::scratch_dir("cli_phantom_nifti");
  std::string out;
  ASSERT_EQ(phantom("sphere --slices 5 --format nifti", dir, &out), 0)
      << out;
  const fs::path file = dir / "sphere.nii.gz";
  ASSERT_TRUE(fs::exists(file)) << out;
  EXPECT_NE(out.find(file.string()), std::string::npos) << out;
  PhantomOptions o;
  o.slices = 5;
  const Volume expected = make_phantom("sphere", o), got = load_volume(file);
  EXPECT_EQ(got.dims, expected.dims);
  EXPECT_EQ(got.to_float(), expected.to_float());
  EXPECT_LT(got.affine.max_abs_diff(expected.affine), 1e-4);  // NIfTI stores float32
}

TEST(PhantomCommand, ClearErrors) {
  const fs::path dir = testing::scratch_dir("cli_phantom_errors");
  std::string out;
  EXPECT_EQ(phantom("skull", (dir / "a"), &out), 1);
  EXPECT_NE(out.find("unknown phantom 'skull'"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(dir / "a"));  // nothing made for a bad name
  { std::ofstream(dir / "file") << "x"; }
  EXPECT_EQ(phantom("voxel", (dir / "file"), &out), 1);
  EXPECT_NE(out.find("not a folder"), std::string::npos) << out;
  EXPECT_EQ(phantom("voxel", (dir / "file" / "sub"), &out), 1);
  EXPECT_NE(out.find("cannot create"), std::string::npos) << out;
  EXPECT_NE(phantom("voxel --format png", (dir / "b"), &out), 0);
  EXPECT_EQ(phantom("voxel", {}, &out), 1);
  EXPECT_NE(out.find("--out"), std::string::npos) << out;
}

}  // namespace
}  // namespace isocast
