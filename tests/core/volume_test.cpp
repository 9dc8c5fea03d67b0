#include "core/volume.h"

#include <gtest/gtest.h>

namespace isocast {

TEST(Volume, CompactStoresIntegersAsInt16AndFractionsAsFloat) {
  auto a = Volume::from_float_compact({2, 1, 1}, {-1024.f, 3071.f});
  EXPECT_EQ(a.type(), SampleType::Int16);
  EXPECT_EQ(a.value(1, 0, 0), 3071.f);
  auto b = Volume::from_float_compact({2, 1, 1}, {0.5f, 1.f});
  EXPECT_EQ(b.type(), SampleType::Float32);
  auto c = Volume::from_float_compact({2, 1, 1}, {40000.f, 1.f});
  EXPECT_EQ(c.type(), SampleType::Float32);
}

TEST(Volume, IndexIsColumnFastestThenRowThenSlice) {
  std::vector<float> v(2 * 3 * 4);
  for (size_t n = 0; n < v.size(); ++n) v[n] = static_cast<float>(n);
  auto vol = Volume::from_float({2, 3, 4}, v);
  EXPECT_EQ(vol.value(1, 0, 0), 1.f);
  EXPECT_EQ(vol.value(0, 1, 0), 2.f);
  EXPECT_EQ(vol.value(0, 0, 1), 6.f);
  EXPECT_EQ(vol.range(), std::make_pair(0.f, 23.f));
}

TEST(Volume, ValidateRejectsInconsistentVolumes) {
  EXPECT_THROW(Volume::from_float({2, 2, 2}, std::vector<float>(7)), std::invalid_argument);
  EXPECT_THROW(Volume::from_float({0, 2, 2}, {}), std::invalid_argument);
  Mat4 singular = Mat4::identity();
  singular(2, 2) = 0;
  EXPECT_THROW(Volume::from_float({1, 1, 1}, {1.f}, singular), std::invalid_argument);
}

TEST(Volume, SpacingIsColumnLengths) {
  auto vol = Volume::from_float({1, 1, 1}, {0.f},
                                Mat4::from_columns({0, 0.7, 0}, {-0.7, 0, 0}, {0, 1.5, 2}, {}));
  EXPECT_DOUBLE_EQ(vol.spacing().x, 0.7);
  EXPECT_DOUBLE_EQ(vol.spacing().y, 0.7);
  EXPECT_DOUBLE_EQ(vol.spacing().z, 2.5);
}

}  // namespace isocast
