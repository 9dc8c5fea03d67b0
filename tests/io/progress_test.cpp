// Progress in bytes: the loaders report bytes read of the exact total
// (NIfTI: the samples; DICOM: the files' sizes), never going back, and the
// rate restarts with each stage.
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "io/load.h"
#include "core/progress.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

struct Recorder final : Progress {
  struct Bytes {
    std::uint64_t done, total;
    std::string stage;
  };
  std::vector<Bytes> bytes;
  void update(double, std::string_view) override {}
  void update_bytes(std::uint64_t done, std::uint64_t total, std::string_view stage) override {
    bytes.push_back({done, total, std::string(stage)});
  }
};

void expect_rising_to(const Recorder& r, const std::string& stage, std::uint64_t total) {
  std::uint64_t last = 0;
  int seen = 0;
  for (const auto& b : r.bytes) {
    if (b.stage != stage) continue;
    ++seen;
    EXPECT_EQ(b.total, total) << stage;
    EXPECT_GE(b.done, last) << stage << ": bytes went back";
    last = b.done;
  }
  EXPECT_GT(seen, 0) << "no bytes reported for " << stage;
  EXPECT_EQ(last, total) << stage;
}

TEST(LoadProgress, NiftiReportsTheSampleBytes) {
  const fs::path dir = testing::scratch_dir("progress_nifti");
  const Volume v = Volume::from_int16({20, 30, 40}, std::vector<std::int16_t>(24000, 5));
  save_volume(v, dir / "v.nii");
  Recorder r;
  LoadOptions o;
  o.progress = &r;
  (void)load_volume(dir / "v.nii", o);
  expect_rising_to(r, "reading samples", 24000 * 2);
}

TEST(LoadProgress, DicomReportsTheFileBytes) {
  const fs::path dir = testing::scratch_dir("progress_dicom");
  PhantomOptions po;
  po.slices = 5;
  std::uint64_t total = 0;
  for (const fs::path& f : write_dicom_series(make_phantom("sphere", po), dir)) total += fs::file_size(f);
  Recorder r;
  LoadOptions o;
  o.progress = &r;
  (void)load_volume(dir, o);
  expect_rising_to(r, "decoding DICOM slices", total);
}

TEST(LoadProgress, ByteRateRestartsWithEachStage) {
  ByteRate rate;
  EXPECT_EQ(rate.add(1000, "a"), 0) << "no time has passed at the first report";
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  const double r = rate.add(1000 + 1000000, "a");
  EXPECT_GT(r, 0);
  EXPECT_LE(r, 1000000 / 0.020) << "at least 20 ms passed for 1 MB";
  EXPECT_EQ(rate.add(5, "b"), 0) << "a new stage starts a new clock";
}

}  // namespace
}  // namespace isocast
