// The CT series writer: files read back with DCMTK directly carry the
// written geometry, rescale and pixels, and dciodvfy finds no errors.
#include "samples/dicom_writer.h"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <numeric>
#include <set>
#include <sstream>

#include "io/error.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

// One file read back.
struct Slice {
  std::unique_ptr<DcmFileFormat> file = std::make_unique<DcmFileFormat>();
  DcmDataset& ds() { return *file->getDataset(); }

  std::string str(const DcmTagKey& tag) {
    OFString v;
    EXPECT_TRUE(ds().findAndGetOFStringArray(tag, v).good()) << DcmTag(tag).getTagName();
    return v.c_str();
  }
  std::vector<double> numbers(const DcmTagKey& tag) {
    std::vector<double> out;
    std::stringstream in(str(tag));
    std::string part;
    while (std::getline(in, part, '\\')) out.push_back(std::strtod(part.c_str(), nullptr));
    return out;
  }
  double number(const DcmTagKey& tag) {
    const auto v = numbers(tag);
    return v.empty() ? NAN : v[0];
  }
  Uint16 u16(const DcmTagKey& tag) {
    Uint16 v = 0;
    EXPECT_TRUE(ds().findAndGetUint16(tag, v).good()) << DcmTag(tag).getTagName();
    return v;
  }
  std::vector<std::int16_t> pixels() {
    const Uint16* p = nullptr;
    unsigned long n = 0;
    EXPECT_TRUE(ds().findAndGetUint16Array(DCM_PixelData, p, &n).good());
    std::vector<std::int16_t> out(n);
    for (unsigned long i = 0; i < n; ++i) out[i] = static_cast<std::int16_t>(p[i]);
    return out;
  }
};

Slice read(const fs::path& f) {
  Slice s;
  const OFCondition c = s.file->loadFile(f.c_str());
  EXPECT_TRUE(c.good()) << f << ": " << c.text();
  return s;
}

// A small oblique int16 volume with distinct samples: 5 columns, 4 rows, 3 slices.
Volume small_volume() {
  std::vector<std::int16_t> v(5 * 4 * 3);
  for (std::size_t n = 0; n < v.size(); ++n) v[n] = static_cast<std::int16_t>(n * 37 - 1000);
  // Rows along (0.6, 0.8, 0) at 0.5 mm, columns along (0, 0, -1) at 0.75 mm
  // (a coronal-like oblique plane), slices along X x Y at 1.25 mm.
  const Vec3 x{0.6, 0.8, 0}, y{0, 0, -1};
  const Mat4 m = Mat4::from_columns(x * 0.5, y * 0.75, cross(x, y) * 1.25, {-12.5, 30.25, 101});
  return Volume::from_int16({5, 4, 3}, std::move(v), m);
}

TEST(DecimalString, ShortestExactWithinSixteenCharacters) {
  EXPECT_EQ(format_decimal_string(0.7), "0.7");
  EXPECT_EQ(format_decimal_string(-179.2), "-179.2");
  EXPECT_EQ(format_decimal_string(100), "100");
  EXPECT_EQ(format_decimal_string(0), "0");
  EXPECT_EQ(format_decimal_string(-114.75), "-114.75");
  for (double v : {1.0 / 3, -2.0 / 3 * 1e5, 0.8424, 16.260204708311957, -0.33792000000000003}) {
    const std::string s = format_decimal_string(v);
    EXPECT_LE(s.size(), 16u) << s;
    EXPECT_NEAR(std::strtod(s.c_str(), nullptr), v, 1e-13 * std::abs(v)) << s;
  }
  // Exponent forms keep fewer digits: 11 significant in "1.2345678901e-07".
  EXPECT_EQ(format_decimal_string(1.234567890123e-7), "1.2345678901e-07");
  EXPECT_EQ(format_decimal_string(6.123233995736766e-17), "6.1232339957e-17");
  EXPECT_THROW(format_decimal_string(NAN), std::invalid_argument);
}

TEST(DicomWriter, TagsGeometryAndPixelsReadBack) {
  const Volume v = small_volume();
  const fs::path dir = testing::scratch_dir("dicom_writer_tags");
  const auto files = write_dicom_series(v, dir);
  ASSERT_EQ(files.size(), 3u);
  std::set<std::string> instance_uids;
  std::string series_uid;
  for (std::int64_t k = 0; k < 3; ++k) {
    EXPECT_EQ(files[k].filename(), "IM_000" + std::to_string(k + 1) + ".dcm");
    Slice s = read(files[k]);
    EXPECT_EQ(s.file->getDataset()->getOriginalXfer(), EXS_LittleEndianExplicit);
    EXPECT_EQ(s.str(DCM_SOPClassUID), UID_CTImageStorage);
    EXPECT_EQ(s.str(DCM_Modality), "CT");
    EXPECT_EQ(s.u16(DCM_Rows), 4);
    EXPECT_EQ(s.u16(DCM_Columns), 5);
    EXPECT_EQ(s.u16(DCM_BitsAllocated), 16);
    EXPECT_EQ(s.u16(DCM_PixelRepresentation), 1);
    EXPECT_EQ(s.str(DCM_PhotometricInterpretation), "MONOCHROME2");
    // PixelSpacing = row spacing (|column 1|) \ column spacing (|column 0|).
    EXPECT_EQ(s.numbers(DCM_PixelSpacing), (std::vector<double>{0.75, 0.5}));
    const auto iop = s.numbers(DCM_ImageOrientationPatient);
    const std::vector<double> expected_iop = {0.6, 0.8, 0, 0, 0, -1};
    ASSERT_EQ(iop.size(), 6u);
    for (int a = 0; a < 6; ++a) EXPECT_NEAR(iop[a], expected_iop[a], 1e-15) << a;
    // IPP_k = M * (0, 0, k), exactly as the affine computes it.
    const Vec3 ipp = v.affine.transform_point({0, 0, double(k)});
    EXPECT_EQ(s.numbers(DCM_ImagePositionPatient), (std::vector<double>{ipp.x, ipp.y, ipp.z}));
    EXPECT_EQ(s.number(DCM_SliceThickness), 1.25);
    EXPECT_EQ(s.number(DCM_RescaleSlope), 1);
    EXPECT_EQ(s.number(DCM_RescaleIntercept), 0);
    EXPECT_EQ(s.number(DCM_InstanceNumber), k + 1);
    EXPECT_FALSE(s.ds().tagExists(DCM_GantryDetectorTilt));
    const auto px = s.pixels();
    ASSERT_EQ(px.size(), 20u);
    for (int p = 0; p < 20; ++p) EXPECT_EQ(px[p], v.value(k * 20 + p)) << k << " " << p;
    instance_uids.insert(s.str(DCM_SOPInstanceUID));
    if (k == 0) series_uid = s.str(DCM_SeriesInstanceUID);
    EXPECT_EQ(s.str(DCM_SeriesInstanceUID), series_uid);
    EXPECT_EQ(s.str(DCM_PatientName), "Phantom^Isocast");
  }
  EXPECT_EQ(instance_uids.size(), 3u);
}

TEST(DicomWriter, GivenUidsSlopeInterceptAndPrefix) {
  const Volume v = small_volume();
  const fs::path dir = testing::scratch_dir("dicom_writer_rescale");
  DicomWriteOptions o;
  o.series_uid = "1.2.826.0.1.3680043.2.1143.1";
  o.study_uid = "1.2.826.0.1.3680043.2.1143.2";
  o.file_prefix = "CT";
  o.rescale_slope = 0.5;
  o.rescale_intercept = -1024;
  const auto files = write_dicom_series(v, dir, o);
  ASSERT_EQ(files.size(), 3u);
  EXPECT_EQ(files[2].filename(), "CT_0003.dcm");
  Slice s = read(files[2]);
  EXPECT_EQ(s.str(DCM_SeriesInstanceUID), o.series_uid);
  EXPECT_EQ(s.str(DCM_StudyInstanceUID), o.study_uid);
  EXPECT_EQ(s.number(DCM_RescaleSlope), 0.5);
  EXPECT_EQ(s.number(DCM_RescaleIntercept), -1024);
  const auto px = s.pixels();
  for (int p = 0; p < 20; ++p) EXPECT_EQ(px[p], 2 * (v.value(40 + p) + 1024)) << p;
}

TEST(DicomWriter, RefusesValuesTheRescaleCannotHold) {
  const Volume v = small_volume();  // has odd values
  DicomWriteOptions o;
  o.rescale_slope = 2;
  EXPECT_THROW(write_dicom_series(v, testing::scratch_dir("dicom_writer_refuse"), o), IoError);
  o.rescale_slope = 0;
  EXPECT_THROW(write_dicom_series(v, testing::scratch_dir("dicom_writer_refuse"), o),
               std::invalid_argument);
}

TEST(DicomWriter, QuantisesFloatVolumesWithinHalfASlope) {
  const Volume cone = make_phantom("cone");
  const fs::path dir = testing::scratch_dir("dicom_writer_float");
  const auto files = write_dicom_series(cone, dir);
  ASSERT_EQ(files.size(), 32u);
  const auto [lo, hi] = cone.range();
  double max_err = 0;
  for (std::int64_t k = 0; k < 32; ++k) {
    Slice s = read(files[k]);
    const double slope = s.number(DCM_RescaleSlope), icpt = s.number(DCM_RescaleIntercept);
    // As chosen, to the 16 characters of a DS (11 digits in exponent form).
    EXPECT_NEAR(slope, (double(hi) - lo) / 65534, 1e-10 * slope);
    EXPECT_NEAR(icpt, (double(hi) + lo) / 2, 1e-13);
    EXPECT_FALSE(s.ds().tagExists(DCM_RescaleType));  // not HU
    const auto px = s.pixels();
    for (std::size_t p = 0; p < px.size(); ++p)
      max_err = std::max(max_err, std::abs(px[p] * slope + icpt - cone.value(k * 1024 + p)));
  }
  // Half a quantisation step, plus float32 rounding of the samples.
  EXPECT_LE(max_err, (double(hi) - lo) / 131068 + 1e-7);
  DicomWriteOptions o;
  o.quantize_float = false;
  EXPECT_THROW(write_dicom_series(cone, testing::scratch_dir("dicom_writer_float2"), o), IoError);
  // A float volume of integers is written exactly with slope 1.
  const Volume ints = Volume::from_float({2, 1, 1}, {-3.f, 7.f});
  const auto f = write_dicom_series(ints, testing::scratch_dir("dicom_writer_float3"));
  Slice s = read(f[0]);
  EXPECT_EQ(s.number(DCM_RescaleSlope), 1);
  EXPECT_EQ(s.pixels(), (std::vector<std::int16_t>{-3, 7}));
}

TEST(DicomWriter, ShuffledNamesAndReversedInstanceNumbers) {
  std::vector<std::int16_t> samples(4 * 3 * 12);
  std::iota(samples.begin(), samples.end(), 0);
  const Volume v = Volume::from_int16({4, 3, 12}, samples);
  DicomWriteOptions o;
  o.shuffle_names = true;
  o.reverse_instance_numbers = true;
  const fs::path dir = testing::scratch_dir("dicom_writer_shuffle");
  const auto files = write_dicom_series(v, dir, o);
  ASSERT_EQ(files.size(), 12u);
  std::set<std::string> names;
  bool in_order = true;
  for (std::int64_t k = 0; k < 12; ++k) {
    names.insert(files[k].filename().string());
    char expected[32];
    std::snprintf(expected, sizeof expected, "IM_%04d.dcm", int(k + 1));
    in_order = in_order && files[k].filename() == expected;
    Slice s = read(files[k]);
    EXPECT_EQ(s.number(DCM_InstanceNumber), 12 - k);
    EXPECT_EQ(s.numbers(DCM_ImagePositionPatient), (std::vector<double>{0, 0, double(k)}));
    EXPECT_EQ(s.pixels()[0], k * 12);
  }
  EXPECT_FALSE(in_order);
  EXPECT_EQ(names.size(), 12u);
  EXPECT_EQ(*names.begin(), "IM_0001.dcm");
  EXPECT_EQ(*names.rbegin(), "IM_0012.dcm");
}

TEST(DicomWriter, GantryTiltedHeadAndItsShear) {
  const Volume v = make_phantom("head-tilted");
  const fs::path dir = testing::scratch_dir("dicom_writer_tilted");
  const auto files = write_dicom_series(v, dir);
  ASSERT_EQ(files.size(), 113u);
  for (std::int64_t k : {0, 56, 112}) {
    Slice s = read(files[k]);
    EXPECT_NEAR(s.number(DCM_GantryDetectorTilt), std::acos(0.96) * 180 / M_PI, 1e-12);
    const auto iop = s.numbers(DCM_ImageOrientationPatient);
    const Vec3 x = normalize(v.affine.column(0)), y = normalize(v.affine.column(1));
    const std::vector<double> expected = {x.x, x.y, x.z, y.x, y.y, y.z};
    for (int a = 0; a < 6; ++a) EXPECT_NEAR(iop[a], expected[a], 1e-15) << a;
    const auto ipp = s.numbers(DCM_ImagePositionPatient);
    const Vec3 p = v.affine.transform_point({0, 0, double(k)});
    EXPECT_NEAR(ipp[0], p.x, 1e-12);
    EXPECT_NEAR(ipp[1], p.y, 1e-12);
    EXPECT_NEAR(ipp[2], p.z, 1e-12);
    // Slices 2 mm apart along the table, 2 * 0.96 mm along the normal.
    EXPECT_NEAR(s.number(DCM_SliceThickness), 1.92, 1e-12);
    EXPECT_EQ(s.numbers(DCM_PixelSpacing), (std::vector<double>{0.9, 0.9}));
    EXPECT_EQ(s.str(DCM_RescaleType), "HU");
    const auto px = s.pixels();
    for (std::size_t n = 0; n < px.size(); n += 97) ASSERT_EQ(px[n], v.value(k * 65536 + n));
  }
  // The step between first and last slice recovers column 2 (CONVENTIONS.md).
  Slice first = read(files[0]), last = read(files[112]);
  const auto a = first.numbers(DCM_ImagePositionPatient), b = last.numbers(DCM_ImagePositionPatient);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR((b[c] - a[c]) / 112, v.affine(c, 2), 1e-12);
}

// dciodvfy prints "Error - ..." for every violation of the CT Image IOD.
void expect_dciodvfy_clean(const fs::path& file) {
  std::string out;
  const int rc = testing::run("dciodvfy '" + file.string() + "'", &out);
  ASSERT_NE(rc, 127) << "dciodvfy is not installed";
  std::stringstream in(out);
  std::string line;
  int errors = 0;
  while (std::getline(in, line))
    if (line.find("Error") != std::string::npos) {
      ++errors;
      ADD_FAILURE() << file.filename() << ": " << line;
    }
  EXPECT_EQ(errors, 0) << out;
  EXPECT_NE(out.find("CTImage"), std::string::npos) << out;  // it did check the CT IOD
}

// Slices [k0, k0 + n) of a volume, same geometry.
Volume slab(const Volume& v, std::int64_t k0, std::int64_t n) {
  const std::int64_t plane = v.dims[0] * v.dims[1];
  const auto& s = std::get<std::vector<std::int16_t>>(v.samples);
  Mat4 m = v.affine;
  const Vec3 origin = m.transform_point({0, 0, double(k0)});
  for (int a = 0; a < 3; ++a) m(a, 3) = origin[a];
  Volume out = Volume::from_int16({v.dims[0], v.dims[1], n},
                                  {s.begin() + k0 * plane, s.begin() + (k0 + n) * plane}, m);
  out.modality = v.modality;
  out.window = v.window;
  return out;
}

TEST(DicomWriter, DciodvfyReportsNoErrors) {
  const fs::path dir = testing::scratch_dir("dicom_writer_dciodvfy");
  expect_dciodvfy_clean(write_dicom_series(slab(make_phantom("head"), 55, 3), dir / "head")[1]);
  expect_dciodvfy_clean(
      write_dicom_series(slab(make_phantom("head-tilted"), 0, 2), dir / "tilted")[0]);
  expect_dciodvfy_clean(write_dicom_series(make_phantom("cone"), dir / "cone")[16]);
  expect_dciodvfy_clean(write_dicom_series(small_volume(), dir / "small")[1]);
}

TEST(DicomWriter, BadTargetsAndAffines) {
  const fs::path dir = testing::scratch_dir("dicom_writer_bad");
  // A folder below a regular file cannot be made.
  { std::ofstream(dir / "file") << "x"; }
  EXPECT_THROW(write_dicom_series(small_volume(), dir / "file" / "sub"), IoError);
  // Image rows and columns that are not orthogonal cannot be a DICOM plane.
  Volume v = small_volume();
  v.affine = Mat4::from_columns({1, 0, 0}, {0.5, 1, 0}, {0, 0, 1}, {0, 0, 0});
  EXPECT_THROW(write_dicom_series(v, dir / "sheared"), IoError);
  DicomWriteOptions o;
  o.file_prefix = "a/b";
  EXPECT_THROW(write_dicom_series(small_volume(), dir / "prefix", o), std::invalid_argument);
}

}  // namespace
}  // namespace isocast
