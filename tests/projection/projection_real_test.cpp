// MIP, MinIP and CVP of real scans (../shared/data/real): finite wherever a
// ray meets the volume, and the same with and without skipping.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>

#include "io/load.h"
#include "render/grid.h"
#include "render/projection.h"
#include "render/projection_json.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

void expect_mip_matches_no_skip(const std::string& folder, const std::string& mode_json) {
  ISOCAST_REQUIRE_REAL(folder);
  const auto path = testing::real_data(folder);
  const Grid grid = Grid::from_volume(load_volume(path));
  // The default camera: an anterior view of the whole volume.
  ProjectionSpec spec = parse_projection(R"({"width": 96, "height": 80, )" + mode_json + "}", grid);
  const ProjectionResult skipped = project(grid, spec, 2);
  spec.skip = false;
  const ProjectionResult plain = project(grid, spec, 2);
  ASSERT_EQ(skipped.values.size(), plain.values.size());
  EXPECT_EQ(std::memcmp(skipped.values.data(), plain.values.data(), plain.values.size() * sizeof(float)), 0)
      << folder << " " << mode_json;
  EXPECT_LT(skipped.stats.cells_visited, plain.stats.cells_visited) << folder << " " << mode_json;
  // The default view fits the volume: the centre ray meets it, and every
  // ray that meets it has a finite value within the data range.
  const float lo = grid.min_value(), hi = grid.max_value();
  EXPECT_FALSE(std::isnan(plain.values[40 * 96 + 48]));
  std::size_t inside = 0;
  for (float v : plain.values) {
    if (std::isnan(v)) continue;
    ++inside;
    EXPECT_TRUE(std::isfinite(v));
    EXPECT_GE(v, lo);
    EXPECT_LE(v, hi);
  }
  EXPECT_GT(inside, plain.values.size() / 4) << folder;
}

TEST(ProjectionReal, IbsiCtMip) {
  expect_mip_matches_no_skip("ibsi-sts001/ibsi_validation/dicom/STS_001/CT/image", R"("mode": "mip")");
}
TEST(ProjectionReal, IbsiCtMinIp) {
  expect_mip_matches_no_skip("ibsi-sts001/ibsi_validation/dicom/STS_001/CT/image", R"("mode": "minip")");
}
// The gantry-tilted Philips CT phantom (a sheared affine).
TEST(ProjectionReal, TiltedCtMip) {
  expect_mip_matches_no_skip("dcm_qa_ct/In/Philips/S21610/S2010", R"("mode": "mip")");
}
// A 3D T1 MR (sagittal acquisition), with the exact in-cell maximum.
TEST(ProjectionReal, SagittalMrExactMip) {
  expect_mip_matches_no_skip("dcm_qa_frag/In/5001_anat-T1w_acq-tfl", R"("mode": "mip", "exact": true)");
}

}  // namespace
}  // namespace isocast
