// Broken and unusual inputs, made by altering copies of a real CT series
// (IBSI STS_001, 59 slices) in scratch folders: each is a clear error
// naming the file and tag, or loads with exactly the expected samples.
#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctk.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <map>
#include <string>

#include "io/dicom.h"
#include "io/error.h"
#include "tests/common/testing.h"
#include "tests/dicom/dicom_edit.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;
const char* kCt = "ibsi-sts001/ibsi_validation/dicom/STS_001/CT/image";

class DicomBadInput : public ::testing::Test {
 protected:
  void SetUp() override {
    ISOCAST_REQUIRE_REAL(kCt);
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = testing::scratch_dir(std::string("dicom_") + info->name());
    files_ = testing::copy_series(testing::real_data(kCt), dir_);
    ASSERT_EQ(files_.size(), 59u);
  }
  // The error load_dicom throws (fails the test when it loads).
  std::string load_error(const LoadOptions& o = {}) {
    try {
      load_dicom(dir_, o);
    } catch (const IoError& e) {
      return e.what();
    }
    ADD_FAILURE() << "loaded without error";
    return {};
  }
  Volume original() const { return load_dicom(testing::real_data(kCt), {}); }
  fs::path dir_;
  std::vector<fs::path> files_;  // ordered by z
};

bool has(const std::string& text, const std::string& needle) { return text.find(needle) != std::string::npos; }
std::string name(const fs::path& p) { return p.filename().string(); }

TEST_F(DicomBadInput, TruncatedFileNamesTheFile) {
  const auto victim = files_[20];
  fs::resize_file(victim, fs::file_size(victim) * 6 / 10);
  const std::string e = load_error();
  EXPECT_TRUE(has(e, name(victim))) << e;
  EXPECT_TRUE(has(e, "PixelData (7FE0,0010)")) << e;
  const auto listed = describe_dicom(dir_, {});
  ASSERT_EQ(listed.size(), 1u);
  ASSERT_FALSE(listed[0].problems.empty());
  EXPECT_TRUE(has(listed[0].problems[0], name(victim)));
}

TEST_F(DicomBadInput, MissingPixelData) {
  testing::edit_dicom(files_[5], [](DcmDataset& d) { delete d.remove(DCM_PixelData); });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, name(files_[5])) && has(e, "missing PixelData (7FE0,0010)")) << e;
}

TEST_F(DicomBadInput, PixelDataShorterThanRowsTimesColumns) {
  testing::edit_dicom(files_[7], [](DcmDataset& d) {
    const Uint16* px = nullptr;
    ASSERT_TRUE(d.findAndGetUint16Array(DCM_PixelData, px).good());
    std::vector<Uint16> half(px, px + 198 * 101);
    ASSERT_TRUE(d.putAndInsertUint16Array(DCM_PixelData, half.data(), half.size()).good());
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, name(files_[7])) && has(e, "PixelData (7FE0,0010) holds 39996 bytes")) << e;
}

TEST_F(DicomBadInput, HostileRowsColumnsAndFramesAreCheckedBeforeAllocating) {
  const auto one = testing::scratch_dir("dicom_hostile_one");
  fs::copy_file(files_[0], one / "a.dcm");
  testing::edit_dicom(one / "a.dcm", [](DcmDataset& d) {
    d.putAndInsertUint16(DCM_Rows, 65535);
    d.putAndInsertUint16(DCM_Columns, 65535);
  });
  try {
    load_dicom(one / "a.dcm", {});
    FAIL();
  } catch (const IoError& e) {
    EXPECT_TRUE(has(e.what(), "a.dcm") && has(e.what(), "needs 8589672450")) << e.what();
  }
  testing::edit_dicom(one / "a.dcm", [](DcmDataset& d) {
    d.putAndInsertUint16(DCM_Rows, 202);
    d.putAndInsertUint16(DCM_Columns, 198);
    d.putAndInsertString(DCM_NumberOfFrames, "2000000000");
  });
  try {
    load_dicom(one / "a.dcm", {});
    FAIL();
  } catch (const IoError& e) {
    EXPECT_TRUE(has(e.what(), "NumberOfFrames (0028,0008)")) << e.what();
  }
}

TEST_F(DicomBadInput, HostileRowsColumnsOfCompressedDataAreRefusedBeforeDecoding) {
  ISOCAST_REQUIRE_REAL("pydicom-data/data_store/data/693_J2KR.dcm");
  const auto src = testing::real_data("pydicom-data/data_store/data/693_J2KR.dcm");
  const auto one = testing::scratch_dir("dicom_hostile_j2k");
  fs::copy_file(src, one / "j.dcm");
  testing::edit_dicom(one / "j.dcm", [](DcmDataset& d) {
    d.putAndInsertUint16(DCM_Rows, 65535);
    d.putAndInsertUint16(DCM_Columns, 65535);
  });
  try {
    load_dicom(one / "j.dcm", {});
    FAIL();
  } catch (const IoError& e) {
    EXPECT_TRUE(has(e.what(), "j.dcm") && has(e.what(), "implausible")) << e.what();
  }
}

// Without ImagePositionPatient the slices are ordered by InstanceNumber,
// reported as low confidence.
TEST_F(DicomBadInput, NoPositionsFallsBackToInstanceNumber) {
  std::vector<std::pair<long, std::size_t>> by_instance;  // (InstanceNumber, z rank)
  for (std::size_t z = 0; z < files_.size(); ++z)
    testing::edit_dicom(files_[z], [&](DcmDataset& d) {
      Sint32 n = 0;
      ASSERT_TRUE(d.findAndGetSint32(DCM_InstanceNumber, n).good());
      by_instance.emplace_back(n, z);
      delete d.remove(DCM_ImagePositionPatient);
    });
  std::sort(by_instance.begin(), by_instance.end());
  const auto listed = describe_dicom(dir_, {});
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].confidence, "low");
  const Volume v = load_dicom(dir_, {});
  const Volume o = original();
  ASSERT_EQ(v.dims, o.dims);
  for (std::int64_t k = 0; k < v.dims[2]; ++k)
    for (std::int64_t i = 0; i < v.dims[0]; i += 7)
      ASSERT_EQ(v.value(i, 101, k), o.value(i, 101, static_cast<std::int64_t>(by_instance[k].second))) << k;
}

TEST_F(DicomBadInput, EmptyFolder) {
  const auto empty = testing::scratch_dir("dicom_empty");
  EXPECT_TRUE(describe_dicom(empty, {}).empty());
  try {
    load_dicom(empty, {});
    FAIL();
  } catch (const IoError& e) {
    EXPECT_TRUE(has(e.what(), "no DICOM images")) << e.what();
  }
}

TEST_F(DicomBadInput, NonDicomFilesAmongSlicesAreIgnored) {
  std::ofstream(dir_ / "README.txt") << "not an image\n";
  std::ofstream bin(dir_ / "noise.bin", std::ios::binary);
  for (int i = 0; i < 5000; ++i) bin.put(static_cast<char>((i * 7919) & 0xFF));
  bin.close();
  std::ofstream(dir_ / "DICOMDIR") << "ignored by name";
  fs::create_directories(dir_ / "sub");
  std::ofstream(dir_ / "sub" / "notes") << "x";
  const Volume v = load_dicom(dir_, {});
  const Volume o = original();
  EXPECT_EQ(v.samples, o.samples);
  EXPECT_EQ(v.affine, o.affine);
}

TEST_F(DicomBadInput, DuplicatePositionNamesBothFiles) {
  fs::copy_file(files_[30], dir_ / "copy_of_30.dcm");
  testing::edit_dicom(dir_ / "copy_of_30.dcm", [](DcmDataset& d) {
    d.putAndInsertString(DCM_SOPInstanceUID, "1.2.826.0.1.3680043.2.1143.999");
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "duplicate ImagePositionPatient (0020,0032)")) << e;
  EXPECT_TRUE(has(e, name(files_[30])) && has(e, "copy_of_30.dcm")) << e;
}

// The series exported twice into one folder (once more byte for byte,
// one file re-saved with an extra element, so compared by its values): one
// instance per SOPInstanceUID, not a 2-point time series.
TEST_F(DicomBadInput, SeriesCopiedTwiceIsOneSeries) {
  fs::create_directories(dir_ / "again");
  for (const auto& f : files_) fs::copy_file(f, dir_ / "again" / f.filename());
  testing::edit_dicom(dir_ / "again" / files_[7].filename(),
                      [](DcmDataset& d) { d.putAndInsertString(DCM_ImageComments, "re-exported"); });
  ASSERT_NE(fs::file_size(dir_ / "again" / files_[7].filename()), fs::file_size(files_[7]));
  const Volume v = load_dicom(dir_, {});
  const Volume o = original();
  EXPECT_EQ(v.dims, o.dims);
  EXPECT_EQ(v.samples, o.samples);
  EXPECT_EQ(v.affine, o.affine);
  ASSERT_FALSE(v.warnings.empty());
  EXPECT_TRUE(has(v.warnings[0], "59 file(s) repeat instances already read")) << v.warnings[0];
  const auto listed = describe_dicom(dir_, {});
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].files, 59);
  EXPECT_TRUE(listed[0].problems.empty());
}

// One SOPInstanceUID on two files whose pixels differ (in one sample) is a
// problem naming both files, not a silent choice of one.
TEST_F(DicomBadInput, OneSopInstanceUidWithOtherPixelsIsAProblem) {
  fs::copy_file(files_[12], dir_ / "zz_other.dcm");
  testing::edit_dicom(dir_ / "zz_other.dcm", [](DcmDataset& d) {
    const Uint16* px = nullptr;
    ASSERT_TRUE(d.findAndGetUint16Array(DCM_PixelData, px).good());
    std::vector<Uint16> changed(px, px + 198 * 202);
    changed[5000] ^= 1;
    ASSERT_TRUE(d.putAndInsertUint16Array(DCM_PixelData, changed.data(), changed.size()).good());
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "SOPInstanceUID (0008,0018)") && has(e, "differ in pixel data")) << e;
  EXPECT_TRUE(has(e, name(files_[12])) && has(e, "zz_other.dcm")) << e;
  // The same file moved by 1 mm differs in its position.
  testing::edit_dicom(dir_ / "zz_other.dcm", [&](DcmDataset& d) {
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(files_[12].c_str()).good());
    const Uint16* px = nullptr;
    ASSERT_TRUE(ff.getDataset()->findAndGetUint16Array(DCM_PixelData, px).good());
    d.putAndInsertUint16Array(DCM_PixelData, px, 198 * 202);
    d.putAndInsertString(DCM_ImagePositionPatient, "0\\0\\1");
  });
  EXPECT_TRUE(has(load_error(), "differ in ImagePositionPatient (0020,0032)"));
}

TEST_F(DicomBadInput, MissingSliceRefusedThenLoadedOnRequest) {
  fs::remove(files_[29]);
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "missing slice")) << e;
  EXPECT_TRUE(has(e, name(files_[28])) && has(e, name(files_[30]))) << e;
  LoadOptions o;
  o.allow_nonuniform = true;
  const Volume v = load_dicom(dir_, o);
  // Resampled onto the original grid: slice 29 the mean of its neighbours.
  const Volume w = original();
  ASSERT_EQ(v.dims, w.dims);
  EXPECT_LE(v.affine.max_abs_diff(w.affine), 1e-9);
  for (std::int64_t k = 0; k < 59; ++k)
    for (std::int64_t i = 0; i < 198; i += 5) {
      const float want = k == 29 ? 0.5f * (w.value(i, 101, 28) + w.value(i, 101, 30)) : w.value(i, 101, k);
      ASSERT_EQ(v.value(i, 101, k), want) << i << " " << k;
    }
  ASSERT_FALSE(v.warnings.empty());
  EXPECT_TRUE(has(v.warnings[0], "missing slice") && has(v.warnings[0], "onto 59 slices")) << v.warnings[0];
}

TEST_F(DicomBadInput, OrientationNotOrthonormal) {
  for (const auto& f : files_)
    testing::edit_dicom(f, [](DcmDataset& d) { d.putAndInsertString(DCM_ImageOrientationPatient, "1\\0\\0\\0\\1.001\\0"); });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "ImageOrientationPatient (0020,0037)") && has(e, "not orthonormal")) << e;
}

TEST_F(DicomBadInput, OrientationOffByLessThanTheToleranceLoads) {
  for (const auto& f : files_)
    testing::edit_dicom(f, [](DcmDataset& d) { d.putAndInsertString(DCM_ImageOrientationPatient, "1\\0\\0\\0\\1.00005\\0"); });
  const Volume v = load_dicom(dir_, {});
  EXPECT_NEAR(v.affine(1, 1), 0.976562 * 1.00005, 1e-9);
}

// A slice of other Rows is split off and listed; what remains loads when
// the odd slice was at an end of the stack, and fails on its own merits
// (a missing slice) when it was inside.
TEST_F(DicomBadInput, SliceOfOtherSizeIsSplitOff) {
  auto crop = [](DcmDataset& d) {
    const Uint16* px = nullptr;
    ASSERT_TRUE(d.findAndGetUint16Array(DCM_PixelData, px).good());
    std::vector<Uint16> part(px, px + 198 * 100);
    d.putAndInsertUint16(DCM_Rows, 100);
    ASSERT_TRUE(d.putAndInsertUint16Array(DCM_PixelData, part.data(), part.size()).good());
  };
  testing::edit_dicom(files_.front(), crop);
  const auto listed = describe_dicom(dir_, {});
  ASSERT_EQ(listed.size(), 2u);
  EXPECT_EQ(listed[0].dims, (std::array<std::int64_t, 3>{198, 202, 58}));
  EXPECT_EQ(listed[1].dims, (std::array<std::int64_t, 3>{198, 100, 1}));
  EXPECT_EQ(*listed[1].uid, *listed[0].uid + "#2");
  EXPECT_TRUE(has(listed[1].warnings[0], "Rows/Columns"));
  const Volume v = load_dicom(dir_, {});
  const Volume o = original();
  ASSERT_EQ(v.dims[2], 58);
  const auto slice = 198 * 202;
  const auto& a = std::get<std::vector<std::int16_t>>(v.samples);
  const auto& b = std::get<std::vector<std::int16_t>>(o.samples);
  EXPECT_TRUE(std::equal(a.begin(), a.end(), b.begin() + slice));
  EXPECT_LE(length(v.affine.column(3) - o.affine.transform_point({0, 0, 1})), 1e-9);
  EXPECT_LE(length(v.affine.column(2) - o.affine.column(2)), 1e-9);
  // The same change inside the stack leaves a hole.
  testing::edit_dicom(files_[20], crop);
  EXPECT_TRUE(has(load_error(), "missing slice"));
}

TEST_F(DicomBadInput, UndecodableTransferSyntaxIsNamed) {
  ISOCAST_REQUIRE_REAL("pydicom-data/data_store/data/JPEG-LL.dcm");
  const auto src = testing::real_data("pydicom-data/data_store/data/JPEG-LL.dcm");
  const auto one = testing::scratch_dir("dicom_xfer");
  // Re-label JPEG Lossless (.4.70) as JPEG 2000 Part 2 (.4.92), same length.
  std::ifstream in(src, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), {});
  const auto at = bytes.find("1.2.840.10008.1.2.4.70");
  ASSERT_NE(at, std::string::npos);
  bytes.replace(at, 22, "1.2.840.10008.1.2.4.92");
  std::ofstream(one / "x.dcm", std::ios::binary) << bytes;
  try {
    load_dicom(one / "x.dcm", {});
    FAIL();
  } catch (const IoError& e) {
    EXPECT_TRUE(has(e.what(), "transfer syntax 1.2.840.10008.1.2.4.92") && has(e.what(), "cannot be decoded")) << e.what();
  }
}

TEST_F(DicomBadInput, Monochrome1KeepsValuesAndInvertsDisplay) {
  for (const auto& f : files_)
    testing::edit_dicom(f, [](DcmDataset& d) { d.putAndInsertString(DCM_PhotometricInterpretation, "MONOCHROME1"); });
  const Volume v = load_dicom(dir_, {});
  EXPECT_TRUE(v.invert_display);
  EXPECT_TRUE(describe_dicom(dir_, {}).at(0).invert_display);
  EXPECT_EQ(v.samples, original().samples);
  EXPECT_FALSE(original().invert_display);
}

TEST_F(DicomBadInput, PerSliceRescaleSlopeAndIntercept) {
  testing::edit_dicom(files_[3], [](DcmDataset& d) {
    d.putAndInsertString(DCM_RescaleSlope, "2");
    d.putAndInsertString(DCM_RescaleIntercept, "-7");
  });
  const Volume o = original();
  const Volume v = load_dicom(dir_, {});
  ASSERT_EQ(v.type(), SampleType::Int16);  // integral rescale, in range
  for (std::int64_t j = 0; j < 202; ++j)
    for (std::int64_t i = 0; i < 198; ++i) {
      ASSERT_EQ(v.value(i, j, 3), 2 * o.value(i, j, 3) - 7);  // IBSI CT: slope 1, intercept 0
      ASSERT_EQ(v.value(i, j, 4), o.value(i, j, 4));
    }
  testing::edit_dicom(files_[10], [](DcmDataset& d) { d.putAndInsertString(DCM_RescaleSlope, "0.5"); });
  const Volume f = load_dicom(dir_, {});
  ASSERT_EQ(f.type(), SampleType::Float32);
  for (std::int64_t i = 0; i < 198; ++i) {
    EXPECT_EQ(f.value(i, 100, 10), 0.5f * o.value(i, 100, 10));
    EXPECT_EQ(f.value(i, 100, 3), 2 * o.value(i, 100, 3) - 7);
  }
}

// BitsStored 12 of 16: bits above HighBit are garbage; signed data is sign
// extended from bit 11, unsigned data masked.
TEST_F(DicomBadInput, BitsStoredBelowBitsAllocated) {
  for (int sign = 0; sign <= 1; ++sign) {
    const auto one = testing::scratch_dir("dicom_bits" + std::to_string(sign));
    fs::copy_file(files_[0], one / "a.dcm");
    std::vector<Uint16> words(198 * 202);
    for (std::size_t p = 0; p < words.size(); ++p)
      words[p] = static_cast<Uint16>(((p * 40503u) & 0xF000u) | (p % 4096));  // garbage high nibble
    testing::edit_dicom(one / "a.dcm", [&](DcmDataset& d) {
      d.putAndInsertUint16(DCM_BitsStored, 12);
      d.putAndInsertUint16(DCM_HighBit, 11);
      d.putAndInsertUint16(DCM_PixelRepresentation, static_cast<Uint16>(sign));
      d.putAndInsertUint16Array(DCM_PixelData, words.data(), words.size());
    });
    const Volume v = load_dicom(one / "a.dcm", {});
    for (std::size_t p = 0; p < words.size(); ++p) {
      const int low = static_cast<int>(p % 4096);
      const int expected = sign && low >= 2048 ? low - 4096 : low;
      ASSERT_EQ(v.value(static_cast<std::int64_t>(p)), expected) << "pixel " << p << " signed " << sign;
    }
  }
}

TEST_F(DicomBadInput, UnknownSeriesUidListsWhatExists) {
  LoadOptions o;
  o.series_uid = "1.2.3.4";
  const std::string e = load_error(o);
  EXPECT_TRUE(has(e, "no series 1.2.3.4") && has(e, "found: 1.3.6.1.4.1.14519")) << e;
}

struct Recorder : Progress {
  std::vector<std::pair<double, std::string>> calls;
  int done_calls = 0;
  void update(double f, std::string_view stage) override { calls.emplace_back(f, std::string(stage)); }
  void done() override { ++done_calls; }
};

TEST_F(DicomBadInput, ProgressRisesToOnePerStage) {
  Recorder r;
  LoadOptions o;
  o.progress = &r;
  load_dicom(dir_, o);
  ASSERT_FALSE(r.calls.empty());
  std::map<std::string, double> last;
  for (const auto& [f, stage] : r.calls) {
    EXPECT_GE(f, last[stage]) << stage;
    EXPECT_LE(f, 1.0);
    last[stage] = f;
  }
  EXPECT_EQ(last["reading DICOM headers"], 1.0);
  EXPECT_EQ(last["decoding DICOM slices"], 1.0);
  EXPECT_EQ(r.done_calls, 1);
}

}  // namespace
}  // namespace isocast
