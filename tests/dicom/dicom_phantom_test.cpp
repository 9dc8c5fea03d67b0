// Round trips through the phantom CT writer (samples/dicom_writer.h):
// axial, oblique and gantry-tilted series, shuffled file names, reversed
// InstanceNumbers and rescaled samples load to exactly the written samples
// and affine; dcm2niix, run on the same files, agrees where it applies.
#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctk.h>
#include <gtest/gtest.h>

#include <cmath>

#include "io/dicom.h"
#include "io/error.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"
#include "tests/dicom/dicom_edit.h"
#include "tests/dicom/reference_nifti.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

bool has_warning(const Volume& v, const std::string& needle) {
  for (const auto& w : v.warnings)
    if (w.find(needle) != std::string::npos) return true;
  return false;
}

// A small int16 volume whose samples identify their voxel.
Volume pattern(const Mat4& affine) {
  const std::array<std::int64_t, 3> dims{24, 20, 16};
  std::vector<std::int16_t> v(static_cast<std::size_t>(dims[0] * dims[1] * dims[2]));
  for (std::int64_t k = 0; k < dims[2]; ++k)
    for (std::int64_t j = 0; j < dims[1]; ++j)
      for (std::int64_t i = 0; i < dims[0]; ++i)
        v[static_cast<std::size_t>(i + dims[0] * (j + dims[1] * k))] =
            static_cast<std::int16_t>((i * 37 + j * 101 + k * 211) % 3000 - 1000);
  return Volume::from_int16(dims, std::move(v), affine);
}

// Image rows turned by a about z, the image plane tilted by b about them.
struct Frame {
  Vec3 x, y, n;
};
Frame oblique_frame(double a, double b) {
  const Vec3 x{std::cos(a), std::sin(a), 0};
  const Vec3 y{-std::sin(a) * std::cos(b), std::cos(a) * std::cos(b), std::sin(b)};
  return {x, y, cross(x, y)};
}

Mat4 axial() { return Mat4::from_columns({0.8, 0, 0}, {0, 0.8, 0}, {0, 0, 1.5}, {-10, -8, -12}); }
Mat4 oblique() {
  const Frame f = oblique_frame(0.35, 0.2);
  return Mat4::from_columns(f.x * 0.8, f.y * 0.6, f.n * 1.25, {3.5, -7.25, 40});
}
Mat4 tilted_oblique() {
  const Frame f = oblique_frame(0.35, 0.2);
  return Mat4::from_columns(f.x * 0.8, f.y * 0.6, f.n * 1.25 + f.y * 0.4, {3.5, -7.25, 40});
}

void expect_round_trip(const Volume& written, const Volume& read) {
  EXPECT_EQ(read.dims, written.dims);
  EXPECT_EQ(read.to_float(), written.to_float());
  EXPECT_LE(read.affine.max_abs_diff(written.affine), 1e-6) << read.affine.to_string() << " vs "
                                                            << written.affine.to_string();
}

struct Geometry {
  const char* name;
  Mat4 (*affine)();
  bool tilted;
};
const Geometry kGeometries[] = {{"axial", axial, false}, {"oblique", oblique, false},
                                {"tilted_oblique", tilted_oblique, true}};

TEST(DicomPhantom, EveryGeometryShuffledAndReversedRoundTrips) {
  for (const auto& g : kGeometries) {
    for (int variant = 0; variant < 4; ++variant) {
      const Volume v = pattern(g.affine());
      const auto dir = testing::scratch_dir(std::string("dicom_phantom_") + g.name + std::to_string(variant));
      DicomWriteOptions o;
      o.shuffle_names = variant & 1;
      o.reverse_instance_numbers = variant & 2;
      write_dicom_series(v, dir, o);
      const Volume r = load_dicom(dir, {});
      SCOPED_TRACE(std::string(g.name) + " variant " + std::to_string(variant));
      expect_round_trip(v, r);
      EXPECT_EQ(r.type(), SampleType::Int16);
      EXPECT_EQ(r.modality, "CT");
      EXPECT_EQ(has_warning(r, "gantry tilt"), g.tilted);
      const auto listed = describe_dicom(dir, {});
      ASSERT_EQ(listed.size(), 1u);
      EXPECT_EQ(listed[0].confidence, "high");
      EXPECT_EQ(listed[0].files, 16);
    }
  }
}

TEST(DicomPhantom, RescaledSamplesRoundTrip) {
  const Volume v = pattern(oblique());
  for (auto [slope, intercept] : {std::pair{1.0, -1024.0}, std::pair{2.0, -3.0}}) {
    std::vector<float> f = v.to_float();
    for (auto& x : f) x = static_cast<float>(std::round((x - intercept) / slope) * slope + intercept);
    const Volume exact = Volume::from_float_compact(v.dims, f, v.affine);
    const auto dir = testing::scratch_dir("dicom_phantom_rescale");
    DicomWriteOptions o;
    o.rescale_slope = slope;
    o.rescale_intercept = intercept;
    write_dicom_series(exact, dir, o);
    expect_round_trip(exact, load_dicom(dir, {}));
  }
  // A fractional slope gives float samples, still exact.
  std::vector<float> half = v.to_float();
  for (auto& x : half) x *= 0.5f;
  const Volume hv = Volume::from_float(v.dims, half, v.affine);
  const auto dir = testing::scratch_dir("dicom_phantom_half");
  DicomWriteOptions o;
  o.rescale_slope = 0.5;
  write_dicom_series(hv, dir, o);
  const Volume r = load_dicom(dir, {});
  EXPECT_EQ(r.type(), SampleType::Float32);
  expect_round_trip(hv, r);
}

TEST(DicomPhantom, HeadTiltedLoadsExactly) {
  const Volume head = make_phantom("head-tilted");
  const auto dir = testing::scratch_dir("dicom_phantom_head_tilted");
  DicomWriteOptions o;
  o.shuffle_names = true;
  o.reverse_instance_numbers = true;
  write_dicom_series(head, dir, o);
  const Volume r = load_dicom(dir, {});
  expect_round_trip(head, r);
  EXPECT_TRUE(has_warning(r, "gantry tilt: slices step at 16.26 deg"));
}

// dcm2niix keeps an oblique, untilted series on its own grid: the same
// world points must hold the same samples.
TEST(DicomPhantom, AgreesWithDcm2niix) {
  ISOCAST_REQUIRE(testing::run("command -v dcm2niix") == 0, "dcm2niix not installed (scripts/setup.sh installs it)");
  for (const auto& g : kGeometries) {
    if (g.tilted) continue;  // dcm2niix resamples tilted series
    const Volume v = pattern(g.affine());
    const auto dir = testing::scratch_dir(std::string("dicom_dcm2niix_in_") + g.name);
    const auto out = testing::scratch_dir(std::string("dicom_dcm2niix_out_") + g.name);
    DicomWriteOptions o;
    o.shuffle_names = true;
    write_dicom_series(v, dir, o);
    std::string log;
    ASSERT_EQ(testing::run("dcm2niix -z n -b n -f ref -o '" + out.string() + "' '" + dir.string() + "'", &log), 0) << log;
    const Volume ours = load_dicom(dir, {});
    const auto ref = testing::read_reference_nifti(out / "ref.nii");
    const auto a = testing::compare_with_reference(ours, ref, 0, [](double x, double y) { return x == y; });
    ASSERT_TRUE(a.error.empty()) << a.error;
    EXPECT_LE(a.max_corner_distance_mm, 0.05) << g.name;
    EXPECT_EQ(a.compared, v.voxel_count());
    EXPECT_EQ(a.differing, 0) << g.name;
  }
}

// SeriesDescription bytes in their SpecificCharacterSet read as UTF-8;
// bytes not valid in it (or with none declared) are read as Latin-1 with a
// warning, so the description is always valid UTF-8.
TEST(DicomPhantom, DescriptionsAreReadInTheirCharacterSet) {
  const std::string latin1 = "Sch\xe4" "del nativ", utf8 = "Sch\xc3\xa4" "del nativ";
  struct Case {
    const char* charset;
    std::string raw, expected;
    bool warned;
  };
  const Case cases[] = {
      {"ISO_IR 100", latin1, utf8, false},
      {"ISO_IR 192", "T\xc3\xaate \xe2\x88\x86 \xe9\xa0\xad\xe9\x83\xa8", "T\xc3\xaate \xe2\x88\x86 \xe9\xa0\xad\xe9\x83\xa8", false},
      {"GB18030", "\xd0\xd8\xb2\xbf \xc6\xbd\xc9\xa8", "\xe8\x83\xb8\xe9\x83\xa8 \xe5\xb9\xb3\xe6\x89\xab", false},  // "胸部 平扫"
      {"", latin1, utf8, true},            // none declared
      {"ISO_IR 192", latin1, utf8, true},  // not UTF-8 after all
  };
  int n = 0;
  for (const Case& c : cases) {
    const auto dir = testing::scratch_dir("dicom_charset" + std::to_string(n++));
    DicomWriteOptions o;
    o.specific_character_set = c.charset;
    o.series_description = c.raw;
    write_dicom_series(Volume::from_int16({4, 3, 2}, std::vector<std::int16_t>(24, 7)), dir, o);
    const auto listed = describe_dicom(dir, {});
    ASSERT_EQ(listed.size(), 1u);
    EXPECT_EQ(listed[0].description, c.expected) << c.charset;
    bool warned = false;
    for (const auto& w : listed[0].warnings) warned |= w.find("SeriesDescription (0008,103E)") != std::string::npos;
    EXPECT_EQ(warned, c.warned) << c.charset;
    EXPECT_EQ(load_dicom(dir, {}).series_description, c.expected) << c.charset;
  }
}

// describe_dicom names each series' SeriesNumber and StudyInstanceUID (no
// second header pass needed to list series by number), and so does the
// loaded Volume.
TEST(DicomPhantom, SeriesNumberAndStudyUidAreDescribed) {
  const auto dir = testing::scratch_dir("dicom_numbers");
  const std::string study = "1.2.826.0.1.3680043.2.1143.4242";
  for (long number : {7L, 3L}) {
    DicomWriteOptions o;
    o.series_number = number;
    o.study_uid = study;
    o.series_uid = "1.2.826.0.1.3680043.2.1143.4242." + std::to_string(number);
    o.file_prefix = "S" + std::to_string(number);
    write_dicom_series(pattern(axial()), dir, o);
  }
  const auto listed = describe_dicom(dir, {});
  ASSERT_EQ(listed.size(), 2u);
  for (const SeriesInfo& s : listed) {
    const long number = std::stol(s.uid->substr(s.uid->rfind('.') + 1));
    EXPECT_EQ(s.series_number, std::optional<long>(number));
    EXPECT_EQ(s.study_uid, std::optional<std::string>(study));
    EXPECT_FALSE(s.invert_display);
  }
  LoadOptions o;
  o.series_uid = "1.2.826.0.1.3680043.2.1143.4242.3";
  const Volume v = load_dicom(dir, o);
  EXPECT_EQ(v.series_number, std::optional<long>(3));
  EXPECT_EQ(v.study_uid, std::optional<std::string>(study));
}

// One irregular gap (slices 6 to 15 moved 0.7 mm further along z): refused
// by default; allow_nonuniform resamples onto a uniform grid through the
// first and last slice, at about the median step, each sample the linear
// interpolation along z of the two slices around it.
TEST(DicomPhantom, NonUniformSlicesAreResampledLinearlyOntoAUniformGrid) {
  const Volume written = pattern(axial());  // z = -12 + 1.5 k, 16 slices
  const auto dir = testing::scratch_dir("dicom_gap");
  const auto files = write_dicom_series(written, dir);
  std::vector<double> z;
  for (std::int64_t k = 0; k < 16; ++k) z.push_back(-12 + 1.5 * static_cast<double>(k) + (k >= 6 ? 0.7 : 0.0));
  for (std::size_t k = 6; k < 16; ++k)
    testing::edit_dicom(files[k], [&](DcmDataset& d) {
      d.putAndInsertString(DCM_ImagePositionPatient, ("-10\\-8\\" + format_decimal_string(z[k])).c_str());
    });
  EXPECT_THROW(load_dicom(dir, {}), IoError);
  LoadOptions o;
  o.allow_nonuniform = true;
  const Volume v = load_dicom(dir, o);
  // span 23.2 mm, median step 1.5: round(23.2 / 1.5) + 1 = 16 slices 23.2 / 15 apart.
  const std::int64_t m = 16;
  ASSERT_EQ(v.dims, (std::array<std::int64_t, 3>{24, 20, m}));
  const double step = (z.back() - z.front()) / static_cast<double>(m - 1);
  EXPECT_LE(v.affine.max_abs_diff(Mat4::from_columns({0.8, 0, 0}, {0, 0.8, 0}, {0, 0, step}, {-10, -8, -12})), 1e-9);
  for (std::int64_t j = 0; j < m; ++j) {
    const double t = z.front() + step * static_cast<double>(j);
    std::size_t k = 0;
    while (k + 2 < z.size() && z[k + 1] < t) ++k;
    const double w = std::clamp((t - z[k]) / (z[k + 1] - z[k]), 0.0, 1.0);
    for (std::int64_t y = 0; y < 20; ++y)
      for (std::int64_t x = 0; x < 24; ++x) {
        const double want = (1 - w) * written.value(x, y, static_cast<std::int64_t>(k)) +
                            w * written.value(x, y, static_cast<std::int64_t>(k + 1));
        ASSERT_NEAR(v.value(x, y, j), want, 1e-3) << x << " " << y << " " << j;
      }
  }
  // The warning names the largest displacement from the uniform stack of 16
  // slices through the first and last: slice 6, by 0.7 - 6 * 0.7 / 15 mm.
  double worst = 0;
  for (std::size_t k = 0; k < z.size(); ++k) worst = std::max(worst, std::abs(z[k] - (z.front() + step * static_cast<double>(k))));
  char text[32];
  std::snprintf(text, sizeof text, "was %.3f mm", worst);
  EXPECT_NEAR(worst, 0.7 * 9 / 15, 1e-9);
  EXPECT_TRUE(has_warning(v, "resampled (allow_nonuniform) onto 16 slices")) << v.warnings[0];
  EXPECT_TRUE(has_warning(v, text)) << v.warnings[0] << " / " << text;
  const auto listed = describe_dicom(dir, o);
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].dims, v.dims);
  EXPECT_EQ(listed[0].type, SampleType::Float32);
}

}  // namespace
}  // namespace isocast
