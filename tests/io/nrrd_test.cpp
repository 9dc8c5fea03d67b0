// NRRD: write-read round trips, hand-written headers for each field the
// reader supports, and broken files.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "io/nrrd.h"
#include "tests/common/testing.h"
#include "tests/io/io_test_util.h"

namespace isocast {
namespace {

using namespace iotest;

struct RoundTrip {
  const char* name;
  NrrdEncoding encoding;
  bool is_float;
  Mat4 (*affine)();
};

class NrrdRoundTrip : public ::testing::TestWithParam<RoundTrip> {};

TEST_P(NrrdRoundTrip, SamplesAndAffineSurvive) {
  const RoundTrip& p = GetParam();
  const auto dir = testing::scratch_dir(std::string("nrrd_rt_") + p.name);
  Volume v = p.is_float ? float_phantom(p.affine()) : int16_phantom(p.affine());
  v.series_description = "round trip";
  save_nrrd(v, dir / "a.nrrd", p.encoding);
  const Volume back = load_volume(dir / "a.nrrd");
  ASSERT_EQ(back.dims, v.dims);
  ASSERT_EQ(back.type(), v.type());
  EXPECT_TRUE(back.samples == v.samples);
  EXPECT_LE(back.affine.max_abs_diff(v.affine), 1e-6);
  EXPECT_EQ(back.series_description, "round trip");
  EXPECT_TRUE(back.warnings.empty()) << back.warnings.front();
  EXPECT_EQ(listing(dir).size(), 1u);
}

INSTANTIATE_TEST_SUITE_P(
    All, NrrdRoundTrip,
    ::testing::Values(RoundTrip{"i16_oblique_raw", NrrdEncoding::Raw, false, oblique_affine},
                      RoundTrip{"i16_oblique_gzip", NrrdEncoding::Gzip, false, oblique_affine},
                      RoundTrip{"i16_sheared_gzip", NrrdEncoding::Gzip, false, sheared_affine},
                      RoundTrip{"f32_oblique_raw", NrrdEncoding::Raw, true, oblique_affine},
                      RoundTrip{"f32_sheared_raw", NrrdEncoding::Raw, true, sheared_affine},
                      RoundTrip{"f32_sheared_gzip", NrrdEncoding::Gzip, true, sheared_affine}),
    [](const auto& info) { return std::string(info.param.name); });

TEST(NrrdWrite, HeaderSaysLps) {
  const auto dir = testing::scratch_dir("nrrd_header");
  save_nrrd(int16_phantom(simple_affine()), dir / "a.nrrd", NrrdEncoding::Raw);
  const std::string b = read_file(dir / "a.nrrd");
  EXPECT_EQ(b.rfind("NRRD000", 0), 0u);
  EXPECT_NE(b.find("space: left-posterior-superior\n"), std::string::npos);
  EXPECT_NE(b.find("space directions: (-0.5,0,0) (0,0.75,0) (0,0,2)\n"), std::string::npos);
  EXPECT_NE(b.find("space origin: (64,-32.5,-100)\n"), std::string::npos);
  EXPECT_NE(b.find("type: int16\n"), std::string::npos);
  EXPECT_EQ(b.size(), b.find("\n\n") + 2 + 11 * 7 * 5 * 2);
}

// 4 x 3 x 2 big-endian uint16 values 0..23 times 100.
std::string be_uint16_data(int count = 24) {
  std::string s;
  for (int n = 0; n < count; ++n) {
    const int v = n * 100;
    s += static_cast<char>(v >> 8);
    s += static_cast<char>(v & 0xff);
  }
  return s;
}

void expect_ramp(const Volume& v, float scale = 100) {
  ASSERT_EQ(v.dims, (std::array<std::int64_t, 3>{4, 3, 2}));
  for (int n = 0; n < 24; ++n) EXPECT_EQ(v.value(n), n * scale) << "sample " << n;
}

const char* kBase = "NRRD0004\ntype: unsigned short\ndimension: 3\nsizes: 4 3 2\n";

TEST(NrrdRead, DetachedBigEndianWithSpacings) {
  const auto dir = testing::scratch_dir("nrrd_detached");
  write_file(dir / "d.raw", be_uint16_data());
  write_file(dir / "h.nhdr", std::string(kBase) +
                                 "# a comment\nendian: big\nencoding: raw\nspacings: 0.5 0.25 3\n"
                                 "units: mm:=ignored\ndata file: d.raw\n");
  const Volume v = load_volume(dir / "h.nhdr");
  expect_ramp(v);
  EXPECT_EQ(v.type(), SampleType::Int16);
  EXPECT_EQ(v.affine, Mat4::from_columns({0.5, 0, 0}, {0, 0.25, 0}, {0, 0, 3}, {0, 0, 0}));
}

TEST(NrrdRead, SpacesMapToLps) {
  const auto dir = testing::scratch_dir("nrrd_spaces");
  write_file(dir / "d.raw", be_uint16_data());
  const std::string geo = "space directions: (1,0.5,0) (0,2,0) (0,0,3)\nspace origin: (10,20,30)\n";
  const Mat4 lps = Mat4::from_columns({1, 0.5, 0}, {0, 2, 0}, {0, 0, 3}, {10, 20, 30});
  const Mat4 from_ras = Mat4::from_columns({-1, -0.5, 0}, {0, -2, 0}, {0, 0, 3}, {-10, -20, 30});
  const Mat4 from_las = Mat4::from_columns({1, -0.5, 0}, {0, -2, 0}, {0, 0, 3}, {10, -20, 30});
  const std::pair<const char*, Mat4> cases[] = {{"left-posterior-superior", lps}, {"LPS", lps},
                                                {"right-anterior-superior", from_ras}, {"RAS", from_ras},
                                                {"left-anterior-superior", from_las}};
  for (const auto& [space, want] : cases) {
    write_file(dir / "h.nhdr", std::string(kBase) + "endian: big\nencoding: raw\nspace: " + space +
                                   "\n" + geo + "data file: d.raw\n");
    const Volume v = load_volume(dir / "h.nhdr");
    EXPECT_EQ(v.affine, want) << space;
    EXPECT_TRUE(v.warnings.empty()) << space;
  }
}

TEST(NrrdRead, AttachedGzipLittleEndianFloat) {
  const auto dir = testing::scratch_dir("nrrd_attached_gzip");
  std::string data;
  for (int n = 0; n < 24; ++n) {
    const float f = n * 0.5f;
    data.append(reinterpret_cast<const char*>(&f), 4);
  }
  const std::string hdr = "NRRD0005\ntype: float\ndimension: 3\nsizes: 4 3 2\nendian: little\n"
                          "encoding: gzip\nspace: RAS\nspace directions: (1,0,0) (0,1,0) (0,0,1)\n\n";
  write_file(dir / "a.nrrd", hdr);
  gzip_file(dir / "z.gz", data);
  write_file(dir / "a.nrrd", hdr + read_file(dir / "z.gz"));
  const Volume v = load_volume(dir / "a.nrrd");
  expect_ramp(v, 0.5f);
  EXPECT_EQ(v.type(), SampleType::Float32);
}

TEST(NrrdRead, ByteSkipLineSkipAndAscii) {
  const auto dir = testing::scratch_dir("nrrd_skips");
  write_file(dir / "tail.raw", std::string(37, 'x') + be_uint16_data());
  write_file(dir / "a.nhdr", std::string(kBase) + "endian: big\nencoding: raw\nbyte skip: -1\ndata file: tail.raw\n");
  expect_ramp(load_volume(dir / "a.nhdr"));
  write_file(dir / "lines.raw", "line one\nline two\n" + std::string(5, 'y') + be_uint16_data());
  write_file(dir / "b.nhdr", std::string(kBase) +
                                 "endian: big\nencoding: raw\nline skip: 2\nbyte skip: 5\ndata file: lines.raw\n");
  expect_ramp(load_volume(dir / "b.nhdr"));
  std::string text;
  for (int n = 0; n < 24; ++n) text += std::to_string(n * 100) + (n % 4 == 3 ? "\n" : " ");
  write_file(dir / "c.nrrd", std::string(kBase) + "encoding: ascii\n\n" + text);
  expect_ramp(load_volume(dir / "c.nrrd"));
}

TEST(NrrdRead, ListAndPatternOfSlices) {
  const auto dir = testing::scratch_dir("nrrd_slices");
  const std::string all = be_uint16_data();
  write_file(dir / "s01.raw", all.substr(0, 24));
  write_file(dir / "s02.raw", all.substr(24));
  write_file(dir / "list.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: LIST\ns01.raw\ns02.raw\n");
  expect_ramp(load_volume(dir / "list.nhdr"));
  write_file(dir / "pat.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: s%02d.raw 1 2 1\n");
  expect_ramp(load_volume(dir / "pat.nhdr"));
  // Counting down swaps the slices.
  write_file(dir / "down.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: s%02d.raw 2 1 -1 2\n");
  const Volume v = load_volume(dir / "down.nhdr");
  EXPECT_EQ(v.value(0, 0, 0), 1200);
  EXPECT_EQ(v.value(0, 0, 1), 0);
}

TEST(NrrdRead, FourDimensionalPicksVolume) {
  const auto dir = testing::scratch_dir("nrrd_4d");
  write_file(dir / "d.raw", be_uint16_data(48));
  write_file(dir / "h.nhdr", "NRRD0004\ntype: uint16\ndimension: 4\nsizes: 4 3 2 2\nendian: big\n"
                             "encoding: raw\nspace: LPS\nspace directions: (1,0,0) (0,1,0) (0,0,1) none\n"
                             "data file: d.raw\n");
  LoadOptions opt;
  opt.volume_index = 1;
  const Volume v = load_volume(dir / "h.nhdr", opt);
  ASSERT_EQ(v.dims, (std::array<std::int64_t, 3>{4, 3, 2}));
  for (int n = 0; n < 24; ++n) EXPECT_EQ(v.value(n), (24 + n) * 100);
  ASSERT_EQ(v.warnings.size(), 1u);
  EXPECT_NE(v.warnings[0].find("2 volumes"), std::string::npos);
}

TEST(NrrdRead, LoadWritesNothingIntoTheSourceFolder) {
  const auto dir = testing::scratch_dir("nrrd_readonly");
  write_file(dir / "d.raw", be_uint16_data());
  write_file(dir / "h.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: d.raw\n");
  const auto before = listing(dir);
  (void)load_volume(dir / "h.nhdr");
  EXPECT_EQ(listing(dir), before);
}

// ---- Broken files ----

void expect_error(const fs::path& p, const std::string& names, const std::string& problem) {
  const std::string msg = load_error(p);
  EXPECT_NE(msg.find(names), std::string::npos) << msg;
  EXPECT_NE(msg.find(problem), std::string::npos) << msg;
}

TEST(NrrdBad, MissingDataFile) {
  const auto dir = testing::scratch_dir("nrrd_bad_missing");
  write_file(dir / "h.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: gone.raw\n");
  expect_error(dir / "h.nhdr", "gone.raw", "does not exist");
}

TEST(NrrdBad, SizeMismatch) {
  const auto dir = testing::scratch_dir("nrrd_bad_size");
  write_file(dir / "d.raw", be_uint16_data().substr(0, 47));
  write_file(dir / "h.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: d.raw\n");
  expect_error(dir / "h.nhdr", "d.raw", "size mismatch: 47 bytes of data, 48 needed");
  // A gzip stream that inflates to too few bytes.
  gzip_file(dir / "d.gz", be_uint16_data().substr(0, 40));
  write_file(dir / "g.nhdr", std::string(kBase) + "endian: big\nencoding: gzip\ndata file: d.gz\n");
  expect_error(dir / "g.nhdr", "d.gz", "size mismatch");
}

TEST(NrrdBad, PathEscapingHeaderFolder) {
  const auto root = testing::scratch_dir("nrrd_bad_escape");
  fs::create_directories(root / "inner");
  write_file(root / "outside.raw", be_uint16_data());
  write_file(root / "inner" / "h.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: ../outside.raw\n");
  expect_error(root / "inner" / "h.nhdr", "h.nhdr", "outside the header's folder");
  // A symlink inside the folder that points out of it.
  fs::create_symlink(root / "outside.raw", root / "inner" / "link.raw");
  write_file(root / "inner" / "s.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: link.raw\n");
  expect_error(root / "inner" / "s.nhdr", "s.nhdr", "outside the header's folder");
  // The same file named absolutely is allowed.
  write_file(root / "inner" / "a.nhdr", std::string(kBase) + "endian: big\nencoding: raw\ndata file: " +
                                            (root / "outside.raw").string() + "\n");
  expect_ramp(load_volume(root / "inner" / "a.nhdr"));
}

TEST(NrrdBad, HeaderProblems) {
  const auto dir = testing::scratch_dir("nrrd_bad_header");
  write_file(dir / "d.raw", be_uint16_data());
  write_file(dir / "magic.nhdr", "NRRX0004\n");
  expect_error(dir / "magic.nhdr", "magic.nhdr", "bad magic");
  write_file(dir / "endian.nhdr", std::string(kBase) + "encoding: raw\ndata file: d.raw\n");
  expect_error(dir / "endian.nhdr", "endian.nhdr", "endian");
  write_file(dir / "sizes.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 4 3\nendian: big\ndata file: d.raw\n");
  expect_error(dir / "sizes.nhdr", "sizes.nhdr", "\"sizes\" lists 2");
  write_file(dir / "neg.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 4 -3 2\nendian: big\ndata file: d.raw\n");
  expect_error(dir / "neg.nhdr", "neg.nhdr", "dimension 2 is -3");
  write_file(dir / "type.nhdr", "NRRD0004\ntype: block\ndimension: 3\nsizes: 4 3 2\ndata file: d.raw\n");
  expect_error(dir / "type.nhdr", "type.nhdr", "unsupported type \"block\"");
  write_file(dir / "notype.nhdr", "NRRD0004\ndimension: 3\nsizes: 4 3 2\ndata file: d.raw\n");
  expect_error(dir / "notype.nhdr", "notype.nhdr", "\"type\" is missing");
  write_file(dir / "pat.nhdr", std::string(kBase) + "endian: big\ndata file: s%s.raw 1 2 1\n");
  expect_error(dir / "pat.nhdr", "pat.nhdr", "may only use %d");
}

TEST(NrrdBad, NonFinitePolicy) {
  const auto dir = testing::scratch_dir("nrrd_nan");
  std::string data;
  for (int n = 0; n < 24; ++n) {
    const float f = n == 5 ? std::numeric_limits<float>::quiet_NaN() : n + 1.0f;
    data.append(reinterpret_cast<const char*>(&f), 4);
  }
  write_file(dir / "a.nrrd", "NRRD0004\ntype: float\ndimension: 3\nsizes: 4 3 2\nendian: little\n"
                             "encoding: raw\n\n" + data);
  const Volume v = load_volume(dir / "a.nrrd");
  EXPECT_EQ(v.value(5), 1.0f);
  EXPECT_EQ(v.type(), SampleType::Int16);
  LoadOptions opt;
  opt.non_finite = NonFinitePolicy::Refuse;
  EXPECT_NE(load_error(dir / "a.nrrd", opt).find("1 of 24 samples are NaN"), std::string::npos);
}

}  // namespace
}  // namespace isocast
