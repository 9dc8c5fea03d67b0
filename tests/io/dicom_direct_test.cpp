// DICOM native pixel data read directly (pread at the offset the structure
// pre-scan found, no second DCMTK parse) against DCMTK's decode of the same
// files: identical stored values for every frame, over real files of every
// transfer syntax in dcm_qa_ts, an enhanced multi-frame file and the
// Philips CT, and over a phantom series written with DCMTK.
#include <gtest/gtest.h>

#include <filesystem>
#include <vector>

#include "io/dicom_file.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

std::vector<std::vector<std::int32_t>> frames_of(const dicom::FileInfo& f) {
  std::vector<std::int64_t> all;
  for (std::int64_t k = 0; k < f.frames; ++k) all.push_back(k);
  std::vector<std::vector<std::int32_t>> out(all.size());
  dicom::decode_frames(f, all, [&](std::size_t w, std::span<const std::int32_t> v) {
    out[w].assign(v.begin(), v.end());
  });
  return out;
}

// Decodes every image file under dir both ways; returns how many files
// took the direct path.
int compare_folder(const fs::path& dir) {
  int direct = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (!e.is_regular_file()) continue;
    const auto info = dicom::read_header(e.path());
    if (!info || !info->problem.empty()) continue;
    std::string name;
    if (!dicom::can_decode(info->transfer_syntax, &name)) continue;
    if (info->pixel_length == 0) continue;
    ++direct;
    dicom::FileInfo through_dcmtk = *info;
    through_dcmtk.pixel_offset = through_dcmtk.pixel_length = 0;
    const auto a = frames_of(*info), b = frames_of(through_dcmtk);
    EXPECT_EQ(a.size(), static_cast<std::size_t>(info->frames)) << e.path();
    EXPECT_TRUE(a == b) << e.path() << ": direct read differs from DCMTK";
  }
  return direct;
}

TEST(DicomDirect, PhantomSeriesMatchesDcmtk) {
  const fs::path dir = testing::scratch_dir("dicom_direct_phantom");
  PhantomOptions o;
  o.slices = 6;
  DicomWriteOptions w;
  w.rescale_intercept = -1024;
  write_dicom_series(make_phantom("sphere", o), dir, w);
  EXPECT_EQ(compare_folder(dir), 6);
}

TEST(DicomDirect, RealFilesMatchDcmtk) {
  ISOCAST_REQUIRE_REAL("dcm_qa_ts/In");
  ISOCAST_REQUIRE_REAL("dcm_qa_enh");
  ISOCAST_REQUIRE_REAL("dcm_qa_ct/In/Philips");
  // dcm_qa_ts: implicit and explicit little endian are read directly; big
  // endian, deflated and compressed files go through DCMTK (not counted).
  EXPECT_EQ(compare_folder(testing::real_data("dcm_qa_ts/In")), 2);
  // The same image in explicit little and explicit big endian: only the
  // first is read directly, both give the same values.
  const auto little = dicom::read_header(testing::real_data("dcm_qa_ts/In/1.dcm"));
  const auto big = dicom::read_header(testing::real_data("dcm_qa_ts/In/3.dcm"));
  ASSERT_TRUE(little && big);
  EXPECT_GT(little->pixel_length, 0u);
  EXPECT_EQ(big->pixel_length, 0u);
  EXPECT_TRUE(frames_of(*little) == frames_of(*big));
  EXPECT_EQ(compare_folder(testing::real_data("dcm_qa_enh")), 5);
  EXPECT_EQ(compare_folder(testing::real_data("dcm_qa_ct/In/Philips")), 54);
}

}  // namespace
}  // namespace isocast
