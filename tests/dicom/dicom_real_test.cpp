// The DICOM loader on real scanner data (../shared/data/real): each data
// set loads, or fails the way its SOURCE.md leads one to expect, and agrees
// with the dcm2niix / NIfTI references beside it.
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <cmath>
#include <map>
#include <set>

#include "io/dicom.h"
#include "io/error.h"
#include "io/load.h"
#include "tests/common/testing.h"
#include "tests/dicom/reference_nifti.h"

namespace isocast {
namespace {

using testing::real_data;

#define REQUIRE_REAL(rel) ISOCAST_REQUIRE_REAL(rel)

bool contains(const std::vector<std::string>& v, const std::string& needle) {
  for (const auto& s : v)
    if (s.find(needle) != std::string::npos) return true;
  return false;
}

auto exact = [](double a, double b) { return a == b; };

// Expects our volume to sit on the reference grid within 0.05 mm with
// identical samples.
void expect_matches_reference(const Volume& v, const std::string& ref, std::int64_t t = 0) {
  const auto nii = testing::read_reference_nifti(real_data(ref));
  const auto a = testing::compare_with_reference(v, nii, t, exact);
  ASSERT_TRUE(a.error.empty()) << a.error;
  EXPECT_LE(a.max_corner_distance_mm, 0.05) << ref;
  EXPECT_EQ(a.compared, nii.dims[0] * nii.dims[1] * nii.dims[2]) << ref;
  EXPECT_EQ(a.differing, 0) << ref;
}

std::string uid_of(const Volume& v) { return v.series_uid.value_or(""); }

TEST(DicomReal, GeTiltedNonUniformRefusedByDefault) {
  REQUIRE_REAL("dcm_qa_ct/In/GE");
  const auto dir = real_data("dcm_qa_ct/In/GE");
  try {
    load_dicom(dir, {});
    FAIL() << "non-uniform GE series loaded without allow_nonuniform";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("non-uniform slice spacing"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("allow_nonuniform"), std::string::npos) << e.what();
  }
  const auto listed = describe_dicom(dir, {});
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].files, 28);
  EXPECT_TRUE(contains(listed[0].problems, "non-uniform"));
}

TEST(DicomReal, GeTiltedNonUniformLoadsWithOptIn) {
  REQUIRE_REAL("dcm_qa_ct/In/GE");
  LoadOptions o;
  o.allow_nonuniform = true;
  const Volume v = load_dicom(real_data("dcm_qa_ct/In/GE"), o);
  // 28 slices 1.08 to 7.0 mm apart, resampled onto round(span / median step) + 1.
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{512, 512, 37}));
  EXPECT_TRUE(contains(v.warnings, "resampled (allow_nonuniform) onto 37 slices"));
  EXPECT_EQ(v.modality, "CT");
  EXPECT_TRUE(contains(v.warnings, "non-uniform slice spacing"));
  EXPECT_TRUE(contains(v.warnings, "gantry tilt"));
  // In-plane columns: PixelSpacing x IOP (1,0,0, 0,0.948324,-0.317305).
  EXPECT_NEAR(v.affine(0, 0), 0.4882812, 1e-6);
  EXPECT_NEAR(v.affine(1, 1), 0.4882812 * 0.948324, 1e-6);
  EXPECT_NEAR(v.affine(2, 1), -0.4882812 * 0.317305, 1e-6);
  // The slice step leaves the normal by the gantry tilt, 18.5 degrees.
  const Vec3 n = normalize(cross(v.affine.column(0), v.affine.column(1)));
  const double angle = std::acos(dot(normalize(v.affine.column(2)), n)) * 180 / M_PI;
  EXPECT_NEAR(angle, 18.5, 0.05);
}

TEST(DicomReal, PhilipsTiltedIsShearedNotResampled) {
  REQUIRE_REAL("dcm_qa_ct/In/Philips/S21610/S2010");
  const Volume v = load_dicom(real_data("dcm_qa_ct/In/Philips/S21610/S2010"), {});
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{512, 512, 54}));
  EXPECT_EQ(v.series_description, "STEREOTAXIS");
  EXPECT_TRUE(contains(v.warnings, "gantry tilt"));
  const Vec3 n = normalize(cross(v.affine.column(0), v.affine.column(1)));
  // Distance along the normal 2.5 * cos(18.5 deg) = 2.371 mm; step 2.5 mm.
  EXPECT_NEAR(dot(v.affine.column(2), n), 2.5 * std::cos(18.5 * M_PI / 180), 2e-3);
  EXPECT_NEAR(length(v.affine.column(2)), 2.5, 2e-3);
  // 12 of 16 bits unsigned, intercept -1024: air near -1024 HU.
  EXPECT_EQ(v.type(), SampleType::Int16);
  EXPECT_GE(v.range().first, -1024.0f);
}

TEST(DicomReal, NihTimeSeriesLoadsEachTimePointLikeDcm2niix) {
  REQUIRE_REAL("dcm_qa_nih/In/20180918GE/mr_0004");
  const auto dir = real_data("dcm_qa_nih/In/20180918GE/mr_0004");
  const auto nii = testing::read_reference_nifti(real_data("dcm_qa_nih/Ref/DCM2NIIX_regression_test_4.nii"));
  ASSERT_EQ(nii.dims[3], 10);
  for (int t = 0; t < 10; ++t) {
    LoadOptions o;
    o.volume_index = t;
    const Volume v = load_dicom(dir, o);
    ASSERT_EQ(v.dims, (std::array<std::int64_t, 3>{64, 64, 15}));
    EXPECT_TRUE(contains(v.warnings, "time series")) << t;
    EXPECT_NEAR(v.spacing().z, 5.0, 1e-4);  // from positions, not SliceThickness 3
    const auto a = testing::compare_with_reference(v, nii, t, exact);
    ASSERT_TRUE(a.error.empty()) << a.error;
    EXPECT_LE(a.max_corner_distance_mm, 0.05);
    EXPECT_EQ(a.differing, 0) << "time point " << t;
  }
  LoadOptions past;
  past.volume_index = 10;
  EXPECT_THROW(load_dicom(dir, past), IoError);
}

TEST(DicomReal, SagittalEnhancedEqualsClassicExceptTheBurntLine) {
  REQUIRE_REAL("dcm_qa_sag/In/XA30");
  const Volume e = load_dicom(real_data("dcm_qa_sag/In/XA30/enhanced"), {});
  const Volume c = load_dicom(real_data("dcm_qa_sag/In/XA30/classic"), {});
  ASSERT_EQ(e.dims, (std::array<std::int64_t, 3>{86, 86, 63}));
  ASSERT_EQ(c.dims, e.dims);
  EXPECT_LE(e.affine.max_abs_diff(c.affine), 1e-4) << e.affine.to_string() << c.affine.to_string();
  // Sagittal: slices step along patient x, 2.2 mm, from -68.2 to +68.2.
  EXPECT_NEAR(std::abs(e.affine(0, 2)), 2.2, 1e-4);
  std::int64_t differing = 0;
  std::set<std::int64_t> slices;
  for (std::int64_t k = 0; k < e.dims[2]; ++k)
    for (std::int64_t j = 0; j < e.dims[1]; ++j)
      for (std::int64_t i = 0; i < e.dims[0]; ++i)
        if (e.value(i, j, k) != c.value(i, j, k)) ++differing, slices.insert(k);
  EXPECT_EQ(differing, 56);
  EXPECT_EQ(slices.size(), 1u);
}

TEST(DicomReal, FragmentedJpegLosslessMatchesReference) {
  REQUIRE_REAL("dcm_qa_frag/In/5001_anat-T1w_acq-tfl");
  const Volume v = load_dicom(real_data("dcm_qa_frag/In/5001_anat-T1w_acq-tfl"), {});
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{128, 128, 96}));
  expect_matches_reference(v, "dcm_qa_frag/Ref/anat-T1w_acq-tfl_5001.nii");
  EXPECT_EQ(v.range().second, 2712.0f);
}

TEST(DicomReal, FragmentedJpeg2000MatchesReference) {
  REQUIRE_REAL("dcm_qa_frag/In/6001_anat-T1w_acq-tfl");
  const Volume v = load_dicom(real_data("dcm_qa_frag/In/6001_anat-T1w_acq-tfl"), {});
  expect_matches_reference(v, "dcm_qa_frag/Ref/anat-T1w_acq-tfl_6001.nii");
  EXPECT_EQ(v.range().second, 678.0f);
}

TEST(DicomReal, EnhancedSiemensFourDimensionalMatchesReference) {
  REQUIRE_REAL("dcm_qa_enh/In/Siemens/XA10");
  for (int t = 0; t < 4; ++t) {
    LoadOptions o;
    o.volume_index = t;
    const Volume v = load_dicom(real_data("dcm_qa_enh/In/Siemens/XA10"), o);
    EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{64, 64, 6}));
    expect_matches_reference(v, "dcm_qa_enh/Ref/Siemens_REST1_w_SMS_PF7-8_6.nii", t);
  }
}

// The Philips object mixes magnitude and field-map frames: split by
// FrameType into two series with the same UID. dcm2niix stores the raw
// values with Philips' private scale, ours are RescaleSlope-scaled, so the
// stored integers must agree: ours = RescaleSlope * raw + RescaleIntercept.
TEST(DicomReal, EnhancedPhilipsSplitsMagnitudeAndFieldMap) {
  REQUIRE_REAL("dcm_qa_enh/In/Philips/IM_0027_fMAP.dcm");
  const auto file = real_data("dcm_qa_enh/In/Philips/IM_0027_fMAP.dcm");
  const auto listed = describe_dicom(file, {});
  ASSERT_EQ(listed.size(), 2u);
  for (const auto& s : listed) {
    EXPECT_EQ(s.dims, (std::array<std::int64_t, 3>{64, 64, 32}));
    EXPECT_TRUE(s.problems.empty());
  }
  const std::string uid = *listed[0].uid;
  EXPECT_EQ(*listed[1].uid, uid + "#2");
  struct Case { std::string id, ref; double slope, intercept; };
  // The frames' own Pixel Value Transformation (dcmdump +P 0028,1053 +P
  // 0028,1052): magnitude RescaleSlope 1.27985347985347, RescaleIntercept 0;
  // field map (B0 MAP) RescaleSlope 0.24420024420024, RescaleIntercept -500.
  const Case cases[] = {
      {uid, "dcm_qa_enh/Ref/Philips_WIP_B0_NS_801_e1.nii", 1.27985347985347, 0},
      {uid + "#2", "dcm_qa_enh/Ref/Philips_WIP_B0_NS_801_e2_fieldmaphz.nii", 0.24420024420024, -500}};
  for (const auto& c : cases) {
    LoadOptions o;
    o.series_uid = c.id;
    const Volume v = load_dicom(file, o);
    auto nii = testing::read_reference_nifti(real_data(c.ref));
    nii.slope = 1, nii.intercept = 0;  // compare stored integers
    // Fit ours = s * raw + b through the voxels of smallest and largest raw.
    double rmin = 1e300, rmax = -1e300, omin = 0, omax = 0;
    testing::compare_with_reference(v, nii, 0, [&](double ours, double raw) {
      if (raw < rmin) rmin = raw, omin = ours;
      if (raw > rmax) rmax = raw, omax = ours;
      return true;
    });
    // The stored integers span a real range (not one constant value).
    ASSERT_GT(rmax - rmin, 1000) << c.ref;
    const double slope = (omax - omin) / (rmax - rmin), intercept = omin - slope * rmin;
    EXPECT_NEAR(slope, c.slope, 1e-6) << c.ref;  // our samples are float32
    EXPECT_NEAR(intercept, c.intercept, 1e-3) << c.ref;
    // Every voxel follows the DICOM's own map (float32 rounding).
    const auto a = testing::compare_with_reference(v, nii, 0, [&](double ours, double raw) {
      return std::abs(ours - (c.slope * raw + c.intercept)) <= 1e-4 * std::max(1.0, std::abs(ours));
    });
    ASSERT_TRUE(a.error.empty()) << a.error;
    EXPECT_LE(a.max_corner_distance_mm, 0.05) << c.ref;
    EXPECT_EQ(a.compared, 64 * 64 * 32) << c.ref;
    EXPECT_EQ(a.differing, 0) << c.ref << " slope " << slope << " intercept " << intercept;
  }
}

TEST(DicomReal, IbsiCtEqualsItsNifti) {
  REQUIRE_REAL("ibsi-sts001/ibsi_validation/dicom/STS_001/CT/image");
  const Volume v = load_dicom(real_data("ibsi-sts001/ibsi_validation/dicom/STS_001/CT/image"), {});
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{198, 202, 59}));
  EXPECT_EQ(v.type(), SampleType::Int16);
  expect_matches_reference(v, "ibsi-sts001/ibsi_validation/nifti/STS_001/CT_image.nii.gz");
}

TEST(DicomReal, IbsiFolderListsThreeSeriesAndLoadsTheOneAsked) {
  REQUIRE_REAL("ibsi-sts001/ibsi_validation/dicom/STS_001");
  const auto dir = real_data("ibsi-sts001/ibsi_validation/dicom/STS_001");
  const auto listed = describe_dicom(dir, {});
  ASSERT_EQ(listed.size(), 3u);  // the RT structure sets are not images
  std::map<std::string, SeriesInfo> by_modality;
  for (const auto& s : listed) by_modality[s.modality] = s;
  ASSERT_EQ(by_modality.count("CT") + by_modality.count("MR") + by_modality.count("PT"), 3u);
  EXPECT_EQ(by_modality["PT"].dims, (std::array<std::int64_t, 3>{41, 43, 59}));
  EXPECT_EQ(by_modality["PT"].type, SampleType::Float32);  // RescaleSlope 7.35e-5
  try {
    load_dicom(dir, {});
    FAIL() << "loaded one of three series without series_uid";
  } catch (const IoError& e) {
    for (const auto& s : listed) EXPECT_NE(std::string(e.what()).find(*s.uid), std::string::npos);
  }
  LoadOptions o;
  o.series_uid = by_modality["PT"].uid;
  const Volume pet = load_dicom(dir, o);
  EXPECT_EQ(pet.type(), SampleType::Float32);
  EXPECT_EQ(uid_of(pet), *by_modality["PT"].uid);
  expect_matches_reference(load_dicom(dir, [&] { LoadOptions m; m.series_uid = by_modality["MR"].uid; return m; }()),
                           "ibsi-sts001/ibsi_validation/nifti/STS_001/MR_T1_image.nii.gz");
}

// Nine transfer syntaxes of one Siemens mosaic decode to the same samples;
// un-tiled, each equals dcm2niix's reference at the same world points.
TEST(DicomReal, EveryTransferSyntaxOfDcmQaTsDecodesAlikeAndMatchesDcm2niix) {
  REQUIRE_REAL("dcm_qa_ts/In/1.dcm");
  const Volume ref = load_dicom(real_data("dcm_qa_ts/In/1.dcm"), {});
  EXPECT_EQ(ref.dims, (std::array<std::int64_t, 3>{64, 64, 35}));
  EXPECT_TRUE(contains(ref.warnings, "35 tiles of 64 x 64 un-tiled"));
  EXPECT_NEAR(ref.spacing().z, 3.6, 1e-6);  // SpacingBetweenSlices, not SliceThickness 3
  for (int n = 1; n <= 9; ++n) {
    const std::string name = std::to_string(n);
    const Volume v = load_dicom(real_data("dcm_qa_ts/In/" + name + ".dcm"), {});
    EXPECT_EQ(v.samples, ref.samples) << name << ".dcm";
    EXPECT_EQ(v.affine, ref.affine) << name << ".dcm";
    expect_matches_reference(v, "dcm_qa_ts/Ref/" + name + ".nii");
  }
  // The folder: one SeriesInstanceUID, nine SeriesNumbers, never stacked together.
  const auto listed = describe_dicom(real_data("dcm_qa_ts/In"), {});
  ASSERT_EQ(listed.size(), 9u);
  for (const auto& s : listed) EXPECT_EQ(s.dims, ref.dims);
}

TEST(DicomReal, PydicomCompressedTwinsDecodeAlike) {
  REQUIRE_REAL("pydicom-data/data_store/data");
  const std::string d = "pydicom-data/data_store/data/";
  const std::pair<const char*, const char*> twins[] = {
      {"693_UNCR.dcm", "693_J2KR.dcm"},
      {"MR2_UNCR.dcm", "MR2_J2KR.dcm"},
      {"emri_small.dcm", "emri_small_RLE.dcm"},
      {"emri_small.dcm", "emri_small_big_endian.dcm"},
      {"emri_small.dcm", "emri_small_jpeg_2k_lossless.dcm"},
      {"emri_small.dcm", "emri_small_jpeg_ls_lossless.dcm"}};
  for (const auto& [plain, packed] : twins) {
    const Volume a = load_dicom(real_data(d + plain), {});
    const Volume b = load_dicom(real_data(d + packed), {});
    EXPECT_EQ(a.dims, b.dims) << packed;
    EXPECT_EQ(a.to_float(), b.to_float()) << packed;
  }
  EXPECT_EQ(load_dicom(real_data(d + "emri_small.dcm"), {}).dims, (std::array<std::int64_t, 3>{64, 64, 10}));
}

TEST(DicomReal, PydicomTruncatedFileIsAnErrorNamingIt) {
  REQUIRE_REAL("pydicom-data/data_store/data");
  const auto f = real_data("pydicom-data/data_store/data/emri_small_jpeg_2k_lossless_too_short.dcm");
  try {
    load_dicom(f, {});
    FAIL();
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("emri_small_jpeg_2k_lossless_too_short.dcm"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("PixelData (7FE0,0010)"), std::string::npos) << e.what();
  }
}

TEST(DicomReal, PydicomEnhancedCtGeometryFromFunctionalGroups) {
  REQUIRE_REAL("pydicom-data/data_store/data/eCT_Supplemental.dcm");
  const Volume v = load_dicom(real_data("pydicom-data/data_store/data/eCT_Supplemental.dcm"), {});
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{512, 512, 2}));
  EXPECT_NEAR(v.spacing().x, 0.388672, 1e-6);
  // IOP (-1,0,0, 0,1,0): the normal X x Y is -z, so the frame at z -149
  // comes first and the slice step is -10 mm along z.
  EXPECT_EQ(v.affine.column(0), (Vec3{-0.388672, 0, 0}));
  EXPECT_NEAR(v.affine(2, 3), -149, 1e-9);
  EXPECT_EQ(v.affine.column(2), (Vec3{0, 0, -10}));
  EXPECT_NEAR(v.affine(0, 3), 99.5, 1e-9);
}

TEST(DicomReal, EmriWithoutGeometryIsLowConfidence) {
  REQUIRE_REAL("pydicom-data/data_store/data/emri_small.dcm");
  const auto listed = describe_dicom(real_data("pydicom-data/data_store/data/emri_small.dcm"), {});
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].confidence, "low");
  EXPECT_TRUE(contains(listed[0].warnings, "InstanceNumber"));
}

// Parallel decoding gives the same volume with one worker or several.
TEST(DicomReal, ResultDoesNotDependOnThreadCount) {
  REQUIRE_REAL("dcm_qa_frag/In/6001_anat-T1w_acq-tfl");
  const auto dir = real_data("dcm_qa_frag/In/6001_anat-T1w_acq-tfl");
  const Volume many = load_dicom(dir, {});
  tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
  const Volume single = load_dicom(dir, {});
  EXPECT_EQ(single.samples, many.samples);
  EXPECT_EQ(single.affine, many.affine);
  EXPECT_EQ(single.warnings, many.warnings);
}

// isocast::load_volume / describe dispatch folders and files here.
TEST(DicomReal, LoadVolumeDispatchesToDicom) {
  REQUIRE_REAL("dcm_qa_sag/In/XA30/enhanced/5_Product_EPI_Sag_Ascending/0063.dcm");
  const auto file = real_data("dcm_qa_sag/In/XA30/enhanced/5_Product_EPI_Sag_Ascending/0063.dcm");
  EXPECT_EQ(load_volume(file).samples, load_dicom(file, {}).samples);
  const auto dir = real_data("dcm_qa_sag/In/XA30/classic");
  EXPECT_EQ(load_volume(dir).samples, load_dicom(dir, {}).samples);
  ASSERT_EQ(describe(dir).size(), 1u);
  EXPECT_EQ(describe(dir)[0].dims, (std::array<std::int64_t, 3>{86, 86, 63}));
}

// Every real DICOM folder: describe never throws, and every series listed
// either loads or carries a problem; only the GE set is expected to refuse.
TEST(DicomReal, EveryRealSeriesLoadsOrFailsAsDocumented) {
  REQUIRE_REAL("dcm_qa_ct");
  const char* folders[] = {"dcm_qa_ct/In", "dcm_qa_enh/In", "dcm_qa_frag/In", "dcm_qa_nih/In", "dcm_qa_sag/In",
                           "dcm_qa_ts/In", "ibsi-sts001/ibsi_validation/dicom"};
  std::map<std::string, int> loaded, refused;
  for (const char* folder : folders) {
    for (const auto& s : describe_dicom(real_data(folder), {})) {
      LoadOptions o;
      o.series_uid = s.uid;
      if (!s.problems.empty()) {
        EXPECT_EQ(std::string(folder), "dcm_qa_ct/In") << *s.uid << ": " << s.problems[0];
        EXPECT_THROW(load_dicom(real_data(folder), o), IoError);
        ++refused[folder];
        continue;
      }
      ++loaded[folder];
      const Volume v = load_dicom(real_data(folder), o);
      EXPECT_EQ(v.dims, s.dims) << folder << " " << *s.uid;
      EXPECT_EQ(v.affine, s.affine) << folder << " " << *s.uid;
      EXPECT_EQ(v.type(), s.type) << folder << " " << *s.uid;
      EXPECT_EQ(v.warnings, s.warnings) << folder << " " << *s.uid;
    }
  }
  // Not a pass on an empty listing: the series each folder holds, counted
  // from the data itself: one per dcm2niix reference in Ref/ (enh 3, frag 2,
  // nih 1, ts 9), the IBSI patient's CT, MR_T1 and PET folders, the XA30
  // sagittal series as classic and as enhanced, and dcm_qa_ct's Philips
  // series loaded beside its GE series, the one refused (non-uniform tilt).
  const std::map<std::string, int> want_loaded = {{"dcm_qa_ct/In", 1},  {"dcm_qa_enh/In", 3}, {"dcm_qa_frag/In", 2},
                                                  {"dcm_qa_nih/In", 1}, {"dcm_qa_sag/In", 2}, {"dcm_qa_ts/In", 9},
                                                  {"ibsi-sts001/ibsi_validation/dicom", 3}};
  const std::map<std::string, int> want_refused = {{"dcm_qa_ct/In", 1}};
  EXPECT_EQ(loaded, want_loaded);
  EXPECT_EQ(refused, want_refused);
}

}  // namespace
}  // namespace isocast
