// NIfTI: write-read round trips, headers written byte by byte from the
// NIfTI-1 specification, and broken files.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <sstream>

#include "io/load.h"
#include "io/nifti.h"
#include "io/nrrd.h"
#include "tests/common/testing.h"
#include "tests/io/io_test_util.h"

namespace isocast {
namespace {

using namespace iotest;

void expect_same(const Volume& a, const Volume& b) {
  ASSERT_EQ(a.dims, b.dims);
  ASSERT_EQ(a.type(), b.type());
  EXPECT_TRUE(a.samples == b.samples) << "samples differ";
  EXPECT_LE(a.affine.max_abs_diff(b.affine), 1e-6) << a.affine.to_string() << " vs " << b.affine.to_string();
}

struct RoundTrip {
  const char* name;
  const char* file;
  bool is_float;
  Mat4 (*affine)();
};

class NiftiRoundTrip : public ::testing::TestWithParam<RoundTrip> {};

TEST_P(NiftiRoundTrip, SamplesAndAffineSurvive) {
  const RoundTrip& p = GetParam();
  const auto dir = testing::scratch_dir(std::string("nifti_rt_") + p.name);
  Volume v = p.is_float ? float_phantom(p.affine()) : int16_phantom(p.affine());
  v.series_description = "round trip";
  save_volume(v, dir / p.file);
  const Volume back = load_volume(dir / p.file);
  expect_same(v, back);
  EXPECT_EQ(back.series_description, "round trip");
  EXPECT_TRUE(back.warnings.empty()) << back.warnings.front();
  // Only the written file is in the folder (no temporary left behind).
  EXPECT_EQ(listing(dir).size(), 1u);
}

INSTANTIATE_TEST_SUITE_P(
    All, NiftiRoundTrip,
    ::testing::Values(RoundTrip{"i16_oblique_nii", "a.nii", false, oblique_affine},
                      RoundTrip{"i16_oblique_niigz", "a.nii.gz", false, oblique_affine},
                      RoundTrip{"i16_sheared_nii", "a.nii", false, sheared_affine},
                      RoundTrip{"i16_sheared_niigz", "a.nii.gz", false, sheared_affine},
                      RoundTrip{"f32_oblique_nii", "a.nii", true, oblique_affine},
                      RoundTrip{"f32_oblique_niigz", "a.nii.gz", true, oblique_affine},
                      RoundTrip{"f32_sheared_nii", "a.nii", true, sheared_affine},
                      RoundTrip{"f32_sheared_niigz", "a.nii.gz", true, sheared_affine},
                      RoundTrip{"i16_simple_niigz", "a.nii.gz", false, simple_affine}),
    [](const auto& info) { return std::string(info.param.name); });

// NIfTI-1 when float32 holds the affine exactly, NIfTI-2 (double srow)
// otherwise; the qform is written only when there is no shear.
TEST(NiftiWrite, ChoosesVersionAndQform) {
  const auto dir = testing::scratch_dir("nifti_version");
  save_nifti(int16_phantom(simple_affine()), dir / "simple.nii");
  save_nifti(int16_phantom(oblique_affine()), dir / "oblique.nii");
  save_nifti(int16_phantom(sheared_affine()), dir / "sheared.nii.gz");
  const std::string simple = read_file(dir / "simple.nii");
  EXPECT_EQ(get<std::int32_t>(simple, 0), 348);
  EXPECT_EQ(get<std::int16_t>(simple, 70), 4);    // DT_INT16
  EXPECT_EQ(get<std::int16_t>(simple, 252), 1);   // qform_code
  EXPECT_EQ(get<std::int16_t>(simple, 254), 1);   // sform_code
  EXPECT_EQ(get<float>(simple, 280), 0.5f);       // srow_x[0]: LPS -0.5 back to RAS
  EXPECT_EQ(get<float>(simple, 292), -64.0f);     // srow_x[3]
  EXPECT_EQ(simple.size(), 352u + 11 * 7 * 5 * 2);
  const std::string oblique = read_file(dir / "oblique.nii");
  EXPECT_EQ(get<std::int32_t>(oblique, 0), 540);
  EXPECT_EQ(oblique.size(), 544u + 11 * 7 * 5 * 2);
  const std::string sheared = gunzip_file(dir / "sheared.nii.gz");
  ASSERT_GE(sheared.size(), 540u);
  EXPECT_EQ(get<std::int32_t>(sheared, 0), 540);
  // NIfTI-2: qform_code at 344, sform_code at 348.
  EXPECT_EQ(get<std::int32_t>(sheared, 344), 0);
  EXPECT_EQ(get<std::int32_t>(sheared, 348), 1);
}

// nibabel (an independent reader) sees the affine and samples we wrote.
TEST(NiftiWrite, NibabelReadsWhatWeWrite) {
  if (testing::run("/usr/bin/python3 -c 'import nibabel'") != 0)
    FAIL() << "python3-nibabel is missing under /usr/bin/python3 (scripts/setup.sh installs it)";
  const auto dir = testing::scratch_dir("nifti_nibabel");
  const Volume v = float_phantom(sheared_affine());
  save_nifti(v, dir / "v.nii.gz");
  std::string out;
  const std::string script =
      "import nibabel as n, numpy as np; i = n.load('" + (dir / "v.nii.gz").string() +
      "'); a = i.affine; d = np.asanyarray(i.dataobj);"
      "print(' '.join(repr(float(x)) for x in a[:3].ravel()), *d.shape, repr(float(d[3, 2, 1])))";
  ASSERT_EQ(testing::run("/usr/bin/python3 -c \"" + script + "\"", &out), 0) << out;
  std::istringstream in(out);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) {
      double x;
      in >> x;
      const double lps = r < 2 ? -x : x;
      EXPECT_NEAR(lps, v.affine(r, c), 1e-9) << "row " << r << " col " << c;
    }
  int nx = 0, ny = 0, nz = 0;
  double sample = 0;
  in >> nx >> ny >> nz >> sample;
  EXPECT_EQ(nx, 11);
  EXPECT_EQ(ny, 7);
  EXPECT_EQ(nz, 5);
  EXPECT_EQ(sample, v.value(3, 2, 1)) << out;
}

void expect_error(const fs::path& p, const std::string& problem, const LoadOptions& opt = {});

// Writes a hand-made NIfTI-1 file with samples of type T.
template <typename T>
fs::path write_nifti1(const fs::path& dir, const std::string& name, Nifti1Fields f,
                      const std::vector<T>& data) {
  f.bitpix = 8 * sizeof(T);
  std::string bytes = nifti1_header(f);
  bytes.append(reinterpret_cast<const char*>(data.data()), data.size() * sizeof(T));
  write_file(dir / name, bytes);
  return dir / name;
}

Nifti1Fields small(std::int16_t datatype) {
  Nifti1Fields f;
  f.dims = {3, 2, 2};
  f.datatype = datatype;
  return f;
}

TEST(NiftiRead, EveryScalarType) {
  const auto dir = testing::scratch_dir("nifti_types");
  const std::vector<double> want = {0, 1, 2, 3, 4, 5, 6, 7, 100, 120, 126, 127};
  auto check = [&](const fs::path& p, SampleType type, const std::vector<double>& expect) {
    const Volume v = load_volume(p);
    ASSERT_EQ(v.dims, (std::array<std::int64_t, 3>{3, 2, 2})) << p;
    EXPECT_EQ(v.type(), type) << p;
    for (std::size_t n = 0; n < expect.size(); ++n) EXPECT_EQ(v.value(n), expect[n]) << p << " sample " << n;
  };
  auto as = [&](auto zero) {
    std::vector<decltype(zero)> d;
    for (double x : want) d.push_back(static_cast<decltype(zero)>(x));
    return d;
  };
  check(write_nifti1(dir, "u8.nii", small(2), as(std::uint8_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "i8.nii", small(256), as(std::int8_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "u16.nii", small(512), as(std::uint16_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "i32.nii", small(8), as(std::int32_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "u32.nii", small(768), as(std::uint32_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "i64.nii", small(1024), as(std::int64_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "u64.nii", small(1280), as(std::uint64_t{})), SampleType::Int16, want);
  check(write_nifti1(dir, "f64.nii", small(64), as(double{})), SampleType::Int16, want);
  // Values past int16 or fractional ones stay float32.
  std::vector<double> big = want;
  big[0] = 40000;
  check(write_nifti1(dir, "u16big.nii", small(512), std::vector<std::uint16_t>(big.begin(), big.end())),
        SampleType::Float32, big);
  std::vector<float> frac(want.begin(), want.end());
  frac[5] = 5.5f;
  check(write_nifti1(dir, "f32.nii", small(16), frac), SampleType::Float32,
        std::vector<double>(frac.begin(), frac.end()));
}

TEST(NiftiRead, ScaleSlopeAndIntercept) {
  const auto dir = testing::scratch_dir("nifti_scale");
  const std::vector<std::int16_t> raw = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11};
  Nifti1Fields f = small(4);
  f.scl_slope = 2;
  f.scl_inter = -1024;
  const Volume a = load_volume(write_nifti1(dir, "int.nii", f, raw));
  EXPECT_EQ(a.type(), SampleType::Int16);
  for (int n = 0; n < 12; ++n) EXPECT_EQ(a.value(n), 2 * n - 1024);
  f.scl_slope = 0.5;
  f.scl_inter = 0.25;
  const Volume b = load_volume(write_nifti1(dir, "frac.nii", f, raw));
  EXPECT_EQ(b.type(), SampleType::Float32);
  for (int n = 0; n < 12; ++n) EXPECT_EQ(b.value(n), 0.5f * n + 0.25f);
  // Slope 0 or non-finite: no scaling (the intercept is ignored too).
  for (float slope : {0.0f, std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    f.scl_slope = slope;
    f.scl_inter = 7;
    const Volume c = load_volume(write_nifti1(dir, "none.nii", f, raw));
    EXPECT_EQ(c.type(), SampleType::Int16);
    for (int n = 0; n < 12; ++n) EXPECT_EQ(c.value(n), n) << "slope " << slope;
  }
}

// Affine precedence: sform (code > 0), else qform (code > 0), else
// diag(pixdim); then RAS to LPS (negate the first two rows).
TEST(NiftiRead, AffinePrecedence) {
  const auto dir = testing::scratch_dir("nifti_affine");
  const std::vector<std::int16_t> raw(12, 1);
  Nifti1Fields f = small(4);
  f.pixdim[1] = 2, f.pixdim[2] = 3, f.pixdim[3] = 4;
  // Neither: diag(pixdim), flipped to LPS.
  Volume v = load_volume(write_nifti1(dir, "none.nii", f, raw));
  EXPECT_EQ(v.affine, Mat4::from_columns({-2, 0, 0}, {0, -3, 0}, {0, 0, 4}, {0, 0, 0}));
  EXPECT_FALSE(v.warnings.empty());
  // qform only: quaternion (0, 0, 1) is 180 degrees about z, so RAS
  // columns (-2,0,0) (0,-3,0) (0,0,4), offset (10, 20, 30).
  f.qform_code = 1;
  f.quatern[2] = 1;
  f.qoffset[0] = 10, f.qoffset[1] = 20, f.qoffset[2] = 30;
  v = load_volume(write_nifti1(dir, "qform.nii", f, raw));
  EXPECT_LE(v.affine.max_abs_diff(Mat4::from_columns({2, 0, 0}, {0, 3, 0}, {0, 0, 4}, {-10, -20, 30})), 1e-12)
      << v.affine.to_string();
  EXPECT_TRUE(v.warnings.empty());
  // sform too (sheared), disagreeing with the qform: sform wins, warning.
  f.sform_code = 2;
  const float srow[3][4] = {{1, 0, 0.5f, -5}, {0, 2, 0, 6}, {0, 0, 3, 7}};
  std::memcpy(f.srow, srow, sizeof srow);
  v = load_volume(write_nifti1(dir, "both.nii", f, raw));
  EXPECT_EQ(v.affine, Mat4::from_columns({-1, 0, 0}, {0, -2, 0}, {-0.5, 0, 3}, {5, -6, 7}));
  ASSERT_EQ(v.warnings.size(), 1u);
  EXPECT_NE(v.warnings[0].find("disagree"), std::string::npos) << v.warnings[0];
}

TEST(NiftiRead, BigEndianHeaderAndData) {
  const auto dir = testing::scratch_dir("nifti_big_endian");
  Nifti1Fields f = small(4);
  f.big_endian = true;
  f.scl_slope = 1;
  f.scl_inter = -1000;
  f.sform_code = 1;
  f.srow[0][3] = 5;
  std::string bytes = nifti1_header(f);
  for (int n = 0; n < 12; ++n) {
    bytes += static_cast<char>((n * 300) >> 8);
    bytes += static_cast<char>((n * 300) & 0xff);
  }
  write_file(dir / "be.nii", bytes);
  const Volume v = load_volume(dir / "be.nii");
  for (int n = 0; n < 12; ++n) EXPECT_EQ(v.value(n), n * 300 - 1000);
  EXPECT_EQ(v.affine, Mat4::from_columns({-1, 0, 0}, {0, -1, 0}, {0, 0, 1}, {-5, 0, 0}));
}

TEST(NiftiRead, HeaderAndImagePair) {
  const auto dir = testing::scratch_dir("nifti_pair");
  Nifti1Fields f = small(512);  // uint16
  f.magic = "ni1";
  f.vox_offset = 0;
  f.qform_code = 1;
  f.pixdim[1] = 0.5, f.pixdim[2] = 0.5, f.pixdim[3] = 1.25;
  std::string hdr = nifti1_header(f);
  write_file(dir / "p.hdr", hdr.substr(0, 348));
  std::vector<std::uint16_t> raw(12);
  for (int n = 0; n < 12; ++n) raw[n] = static_cast<std::uint16_t>(n * 3000);
  write_file(dir / "p.img", std::string(reinterpret_cast<const char*>(raw.data()), 24));
  for (const char* name : {"p.hdr", "p.img"}) {
    const Volume v = load_volume(dir / name);
    EXPECT_EQ(v.type(), SampleType::Float32) << name;  // 33000 is past int16
    for (int n = 0; n < 12; ++n) EXPECT_EQ(v.value(n), n * 3000) << name;
    EXPECT_EQ(v.affine, Mat4::from_columns({-0.5, 0, 0}, {0, -0.5, 0}, {0, 0, 1.25}, {0, 0, 0}));
  }
  write_file(dir / "p.img", std::string(reinterpret_cast<const char*>(raw.data()), 20));
  expect_error(dir / "p.img", "truncated");
}

TEST(NiftiRead, FourDimensionalPicksVolume) {
  const auto dir = testing::scratch_dir("nifti_4d");
  Nifti1Fields f = small(4);
  f.dims = {3, 2, 2, 3};
  std::vector<std::int16_t> raw(36);
  for (int n = 0; n < 36; ++n) raw[n] = static_cast<std::int16_t>(n);
  const fs::path p = write_nifti1(dir, "t.nii", f, raw);
  const Volume first = load_volume(p);
  EXPECT_EQ(first.dims, (std::array<std::int64_t, 3>{3, 2, 2}));
  EXPECT_EQ(first.value(0), 0);
  // Warnings: no sform/qform, and the 4D one.
  ASSERT_EQ(first.warnings.size(), 2u);
  EXPECT_NE(first.warnings[1].find("4D file with 3 volumes"), std::string::npos) << first.warnings[1];
  LoadOptions opt;
  opt.volume_index = 2;
  const Volume third = load_volume(p, opt);
  for (int n = 0; n < 12; ++n) EXPECT_EQ(third.value(n), 24 + n);
  opt.volume_index = 3;
  EXPECT_NE(load_error(p, opt).find("out of range"), std::string::npos);
}

TEST(NiftiRead, LoadWritesNothingIntoTheSourceFolder) {
  const auto dir = testing::scratch_dir("nifti_readonly");
  save_nifti(int16_phantom(oblique_affine()), dir / "a.nii.gz");
  const auto before = listing(dir);
  (void)load_volume(dir / "a.nii.gz");
  EXPECT_EQ(listing(dir), before);
}

// ---- Broken files: each is a good file with one thing spoiled. ----

fs::path good_nii(const std::string& test) {
  const auto dir = testing::scratch_dir(test);
  save_nifti(int16_phantom(simple_affine()), dir / "good.nii");
  return dir / "good.nii";
}

void expect_error(const fs::path& p, const std::string& problem, const LoadOptions& opt) {
  const std::string msg = load_error(p, opt);
  EXPECT_NE(msg.find(p.filename().string()), std::string::npos) << msg;
  EXPECT_NE(msg.find(problem), std::string::npos) << msg;
}

// Every way a .nii.gz reaches the samples gives the same volume as the
// plain file: one gzip member (inflated whole), two members and trailing
// bytes after the samples (streamed through zlib), a 4D file (streamed),
// int16 read into the final buffer and float data decoded from the
// inflated bytes.
TEST(NiftiRead, CompressedLayoutsLoadLikeThePlainFile) {
  const auto dir = testing::scratch_dir("nifti_gz_layouts");
  for (const Volume& want : {int16_phantom(oblique_affine()), float_phantom(oblique_affine())}) {
    save_nifti(want, dir / "plain.nii");
    const std::string bytes = read_file(dir / "plain.nii");
    expect_same(load_volume(dir / "plain.nii"), want);
    gzip_file(dir / "one.nii.gz", bytes);
    expect_same(load_volume(dir / "one.nii.gz"), want);
    gzip_file(dir / "a.gz", bytes.substr(0, bytes.size() / 3));
    gzip_file(dir / "b.gz", bytes.substr(bytes.size() / 3));
    write_file(dir / "two.nii.gz", read_file(dir / "a.gz") + read_file(dir / "b.gz"));
    expect_same(load_volume(dir / "two.nii.gz"), want);
    gzip_file(dir / "tail.nii.gz", bytes + std::string(1000, '\x7f'));
    expect_same(load_volume(dir / "tail.nii.gz"), want);
  }
  Nifti1Fields f = small(4);
  f.dims = {3, 2, 2, 3};
  std::string four = nifti1_header(f);
  for (int n = 0; n < 36; ++n) {
    const std::int16_t x = static_cast<std::int16_t>(n * 7 - 100);
    four.append(reinterpret_cast<const char*>(&x), 2);
  }
  gzip_file(dir / "four.nii.gz", four);
  LoadOptions opt;
  opt.volume_index = 1;
  const Volume second = load_volume(dir / "four.nii.gz", opt);
  for (int n = 0; n < 12; ++n) EXPECT_EQ(second.value(n), (12 + n) * 7 - 100);
}

// Samples decoded in chunks (1 MiB): a non-finite sample in a late chunk
// is replaced by the minimum found in an early one, and the int16 choice
// covers every chunk (one fractional sample at the end keeps float32).
TEST(NiftiRead, ChunkedDecodeSeesTheWholeVolume) {
  const auto dir = testing::scratch_dir("nifti_chunks");
  const std::array<std::int64_t, 3> dims{100, 100, 90};  // 3.6 MB of float32
  std::vector<float> v(100 * 100 * 90);
  for (std::size_t n = 0; n < v.size(); ++n) v[n] = static_cast<float>(static_cast<int>(n % 2000) - 1000);
  v[17] = -3000;  // the minimum, in the first chunk
  v[v.size() - 5] = std::numeric_limits<float>::quiet_NaN();
  for (const char* name : {"c.nii", "c.nii.gz"}) {
    save_nifti(Volume::from_float(dims, v, simple_affine()), dir / name);
    const Volume a = load_volume(dir / name);
    ASSERT_EQ(a.type(), SampleType::Int16) << name;
    EXPECT_EQ(a.value(static_cast<std::int64_t>(v.size()) - 5), -3000) << name;
    for (std::size_t n = 0; n < v.size(); n += 997) {
      if (n == v.size() - 5) continue;
      ASSERT_EQ(a.value(static_cast<std::int64_t>(n)), v[n]) << name << " " << n;
    }
    ASSERT_EQ(a.warnings.size(), 1u);
    EXPECT_NE(a.warnings[0].find("1 of 900000 samples"), std::string::npos) << a.warnings[0];
  }
  v[v.size() - 1] = 0.5f;
  save_nifti(Volume::from_float(dims, v, simple_affine()), dir / "f.nii");
  const Volume b = load_volume(dir / "f.nii");
  ASSERT_EQ(b.type(), SampleType::Float32);
  EXPECT_EQ(b.value(static_cast<std::int64_t>(v.size()) - 1), 0.5f);
  EXPECT_EQ(b.value(static_cast<std::int64_t>(v.size()) - 5), -3000);
  EXPECT_EQ(b.value(123456), v[123456]);
}

TEST(NiftiBad, BadMagic) {
  const fs::path p = good_nii("nifti_bad_magic");
  std::string b = read_file(p);
  std::memcpy(b.data() + 344, "xyz\0", 4);
  write_file(p, b);
  expect_error(p, "bad magic");
}

TEST(NiftiBad, WrongSizeofHdr) {
  const fs::path p = good_nii("nifti_bad_sizeof");
  std::string b = read_file(p);
  put<std::int32_t>(b, 0, 350);
  write_file(p, b);
  expect_error(p, "sizeof_hdr 350");
}

TEST(NiftiBad, NegativeDim) {
  const fs::path p = good_nii("nifti_bad_negdim");
  std::string b = read_file(p);
  put<std::int16_t>(b, 44, -7);  // dim[2]
  write_file(p, b);
  expect_error(p, "dimension 2 is -7");
}

TEST(NiftiBad, DimsOverflow) {
  const fs::path p = good_nii("nifti_bad_overflow");
  std::string b = read_file(p);
  put<std::int16_t>(b, 40, 7);
  for (int a = 1; a <= 7; ++a) put<std::int16_t>(b, 40 + 2 * a, 32767);
  write_file(p, b);
  expect_error(p, "overflow");
}

TEST(NiftiBad, TruncatedNii) {
  const fs::path p = good_nii("nifti_bad_trunc");
  std::string b = read_file(p);
  write_file(p, b.substr(0, b.size() - 10));
  expect_error(p, "truncated");
}

// describe() (isocast info, the service's series list) reads headers only:
// a file whose samples were cut short is described with its dims, type,
// affine and description, and a NIfTI file whose size is short of its
// samples gets that as a problem; loading it fails naming the file.
TEST(Describe, ReadsTheHeaderOnlyOfATruncatedFile) {
  const auto dir = testing::scratch_dir("describe_header_only");
  Volume v = int16_phantom(oblique_affine());
  v.series_description = "cut short";
  save_nifti(v, dir / "t.nii");
  save_nrrd(v, dir / "t.nrrd", NrrdEncoding::Raw);
  Volume f = float_phantom(oblique_affine());
  save_nifti(f, dir / "f.nii");
  for (const char* name : {"t.nii", "t.nrrd", "f.nii"}) {
    const std::string b = read_file(dir / name);
    write_file(dir / name, b.substr(0, b.size() - 300));  // the header and some samples
    const std::vector<SeriesInfo> d = describe(dir / name);
    ASSERT_EQ(d.size(), 1u) << name;
    EXPECT_EQ(d[0].dims, v.dims) << name;
    for (int n = 0; n < 16; ++n) EXPECT_NEAR(d[0].affine.m[n], v.affine.m[n], 1e-6) << name;
    EXPECT_EQ(d[0].type, name[0] == 'f' ? SampleType::Float32 : SampleType::Int16) << name;
    const bool nifti = std::string(name).ends_with(".nii");
    if (nifti) {
      ASSERT_EQ(d[0].problems.size(), 1u) << name;
      EXPECT_NE(d[0].problems[0].find("truncated"), std::string::npos) << d[0].problems[0];
    }
    if (name[0] == 't') {
      EXPECT_EQ(d[0].description, "cut short") << name;
    }
    const std::string msg = load_error(dir / name, {});
    EXPECT_NE(msg.find(name), std::string::npos) << msg;
    EXPECT_NE(msg.find(nifti ? "truncated" : "size mismatch"), std::string::npos) << msg;
  }
  // An intact file has no problem.
  save_nifti(v, dir / "t.nii");
  const std::vector<SeriesInfo> intact = describe(dir / "t.nii");
  ASSERT_EQ(intact.size(), 1u);
  EXPECT_TRUE(intact[0].problems.empty());
  EXPECT_EQ(intact[0].type, SampleType::Int16);
}

TEST(NiftiBad, TruncatedNiiGz) {
  const auto dir = testing::scratch_dir("nifti_bad_truncgz");
  std::vector<float> v(40 * 40 * 40);
  for (std::size_t n = 0; n < v.size(); ++n) v[n] = static_cast<float>(std::sin(n * 0.731) * 1e4);
  save_nifti(Volume::from_float({40, 40, 40}, v, oblique_affine()), dir / "t.nii.gz");
  const std::string b = read_file(dir / "t.nii.gz");
  write_file(dir / "t.nii.gz", b.substr(0, b.size() / 2));
  expect_error(dir / "t.nii.gz", "truncated or corrupt");
}

Volume nan_volume() {
  std::vector<float> v(4 * 3 * 2);
  for (std::size_t n = 0; n < v.size(); ++n) v[n] = static_cast<float>(n) - 5.5f;
  v[3] = std::numeric_limits<float>::quiet_NaN();
  v[10] = std::numeric_limits<float>::infinity();
  v[0] = -std::numeric_limits<float>::infinity();
  return Volume::from_float({4, 3, 2}, v, simple_affine());
}

TEST(NiftiBad, NonFiniteReplacedByMinimum) {
  const auto dir = testing::scratch_dir("nifti_nan_replace");
  save_nifti(nan_volume(), dir / "nan.nii");
  const Volume v = load_volume(dir / "nan.nii");
  // The finite minimum is sample 1: 1 - 5.5.
  EXPECT_EQ(v.value(0), -4.5f);
  EXPECT_EQ(v.value(3), -4.5f);
  EXPECT_EQ(v.value(10), -4.5f);
  EXPECT_EQ(v.value(2), -3.5f);
  ASSERT_EQ(v.warnings.size(), 1u);
  EXPECT_NE(v.warnings[0].find("3 of 24 samples"), std::string::npos) << v.warnings[0];
}

TEST(NiftiBad, NonFiniteRefused) {
  const auto dir = testing::scratch_dir("nifti_nan_refuse");
  save_nifti(nan_volume(), dir / "nan.nii.gz");
  LoadOptions opt;
  opt.non_finite = NonFinitePolicy::Refuse;
  expect_error(dir / "nan.nii.gz", "3 of 24 samples are NaN or infinite", opt);
}

TEST(NiftiBad, UnsupportedDatatype) {
  const auto dir = testing::scratch_dir("nifti_bad_type");
  const fs::path p = write_nifti1(dir, "rgb.nii", small(128), std::vector<std::uint8_t>(36, 1));
  expect_error(p, "datatype 128");
}

}  // namespace
}  // namespace isocast
