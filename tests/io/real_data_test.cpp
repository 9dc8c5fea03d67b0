// Real scanner data: the NIfTI files of the real data folder against
// nibabel's reading of them, and the thesis' headerless CT head through a
// detached NRRD header.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "io/error.h"
#include "io/load.h"
#include "tests/common/testing.h"
#include "tests/io/io_test_util.h"

namespace isocast {
namespace {

using namespace iotest;

std::vector<fs::path> real_nifti_files() {
  std::vector<fs::path> files;
  auto add = [&](const std::string& folder, const std::string& suffix) {
    const fs::path dir = testing::real_data(folder);
    if (!fs::is_directory(dir)) return;
    for (const auto& e : fs::directory_iterator(dir))
      if (e.path().string().ends_with(suffix)) files.push_back(e.path());
  };
  add("ibsi-sts001/ibsi_validation/nifti/STS_001", ".nii.gz");
  for (const char* f : {"dcm_qa_ts/Ref", "dcm_qa_frag/Ref", "dcm_qa_nih/Ref", "dcm_qa_enh/Ref"}) add(f, ".nii");
  std::sort(files.begin(), files.end());
  return files;
}

// nibabel's affine (RAS), shape and a few scaled samples of each file.
const char* kNibabelScript = R"(
import json, sys
import nibabel as nib
out = {}
for f in sys.argv[1:]:
    img = nib.load(f)
    s = img.shape
    d = img.dataobj
    picks = [(0, 0, 0), (s[0] // 2, s[1] // 2, s[2] // 2), (s[0] - 1, s[1] - 1, s[2] - 1),
             (s[0] // 3, s[1] // 4, (2 * s[2]) // 3)]
    samples = []
    for (i, j, k) in picks:
        idx = (i, j, k) + (0,) * (len(s) - 3)
        samples.append([i, j, k, float(d[idx])])
    out[f] = {"affine": img.affine.tolist(), "shape": list(s), "samples": samples}
print(json.dumps(out))
)";

TEST(RealNifti, AffinesMatchNibabel) {
  ISOCAST_REQUIRE_REAL("ibsi-sts001/ibsi_validation/nifti/STS_001");
  const auto files = real_nifti_files();
  if (testing::run("/usr/bin/python3 -c 'import nibabel'") != 0)
    FAIL() << "python3-nibabel is missing under /usr/bin/python3 (scripts/setup.sh installs it)";
  const auto dir = testing::scratch_dir("real_nifti");
  std::ofstream(dir / "nib.py") << kNibabelScript;
  std::string cmd = "/usr/bin/python3 " + (dir / "nib.py").string();
  for (const auto& f : files) cmd += " '" + f.string() + "'";
  std::string out;
  ASSERT_EQ(testing::run(cmd, &out), 0) << out;
  const auto expected = nlohmann::json::parse(out);
  ASSERT_EQ(expected.size(), files.size());
  EXPECT_GE(files.size(), 19u);  // 6 IBSI + 9 ts + 2 frag + 1 nih + 3 enh

  for (const auto& f : files) {
    SCOPED_TRACE(f.string());
    const auto& e = expected.at(f.string());
    const Volume v = load_volume(f);
    // The affine nibabel gives, after RAS to LPS (negate the first two rows).
    Mat4 want = Mat4::identity();
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c)
        want(r, c) = (r < 2 ? -1.0 : 1.0) * e["affine"][r][c].get<double>();
    EXPECT_LE(v.affine.max_abs_diff(want), 1e-6) << v.affine.to_string() << " vs " << want.to_string();
    const auto shape = e["shape"].get<std::vector<std::int64_t>>();
    EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{shape[0], shape[1], shape[2]}));
    for (const auto& s : e["samples"]) {
      const double x = s[3].get<double>();
      EXPECT_NEAR(v.value(s[0].get<int>(), s[1].get<int>(), s[2].get<int>()), x, 1e-6 * std::abs(x) + 1e-6);
    }
    const bool four_d = shape.size() > 3 && shape[3] > 1;
    // The only warning is the 4D one (sform and qform agree in all of them).
    ASSERT_EQ(v.warnings.size(), four_d ? 1u : 0u);
    if (four_d) {
      EXPECT_NE(v.warnings[0].find("4D file with " + std::to_string(shape[3])), std::string::npos);
    }
  }
}

// The thesis' CT head: 113 headerless big-endian uint16 slices of 256 x 256.
fs::path cthead_slice(int n) { return testing::real_data("cthead-unc/CThead/CThead." + std::to_string(n)); }

std::string cthead_header() {
  return "NRRD0004\n# CT head (UNC), 1 x 1 x 2 mm by convention\ntype: uint16\ndimension: 3\n"
         "sizes: 256 256 113\nendian: big\nencoding: raw\nspacings: 1 1 2\n";
}

// Sample (i, j) of slice k read straight from the raw bytes.
int raw_cthead(int i, int j, int k) {
  std::ifstream in(cthead_slice(k + 1), std::ios::binary);
  in.seekg(2 * (j * 256 + i));
  unsigned char b[2] = {0, 0};
  in.read(reinterpret_cast<char*>(b), 2);
  return b[0] << 8 | b[1];
}

void check_cthead(const Volume& v) {
  ASSERT_EQ(v.dims, (std::array<std::int64_t, 3>{256, 256, 113}));
  EXPECT_EQ(v.type(), SampleType::Int16);
  const auto [lo, hi] = v.range();
  EXPECT_EQ(lo, 0);
  EXPECT_EQ(hi, 3272);
  EXPECT_EQ(v.spacing(), (Vec3{1, 1, 2}));
  const int picks[][3] = {{128, 128, 56}, {100, 60, 30}, {200, 180, 90}, {0, 0, 0}, {255, 255, 112}, {128, 40, 100}};
  int nonzero = 0;
  for (const auto& p : picks) {
    const int want = raw_cthead(p[0], p[1], p[2]);
    nonzero += want != 0;
    EXPECT_EQ(v.value(p[0], p[1], p[2]), want) << p[0] << " " << p[1] << " " << p[2];
  }
  EXPECT_GE(nonzero, 3);  // the picks hit tissue, not only air
}

TEST(RealNrrd, CtHeadThroughListedSlices) {
  ISOCAST_REQUIRE_REAL("cthead-unc/CThead/CThead.1");
  const auto dir = testing::scratch_dir("real_cthead_list");
  std::string h = cthead_header() + "data file: LIST\n";
  for (int n = 1; n <= 113; ++n) h += fs::absolute(cthead_slice(n)).string() + "\n";
  std::ofstream(dir / "cthead.nhdr") << h;
  check_cthead(load_volume(dir / "cthead.nhdr"));
}

TEST(RealNrrd, CtHeadThroughPattern) {
  ISOCAST_REQUIRE_REAL("cthead-unc/CThead/CThead.1");
  const auto dir = testing::scratch_dir("real_cthead_pattern");
  std::ofstream(dir / "cthead.nhdr")
      << cthead_header() + "data file: " + fs::absolute(cthead_slice(1)).parent_path().string() +
             "/CThead.%d 1 113 1 2\n";
  check_cthead(load_volume(dir / "cthead.nhdr"));
}

}  // namespace
}  // namespace isocast
