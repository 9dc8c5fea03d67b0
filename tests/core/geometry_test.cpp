#include "core/geometry.h"

#include <gtest/gtest.h>

namespace isocast {

TEST(Mat4, InverseOfShearedAnisotropicAffineIsExact) {
  // A gantry-tilted CT: column 2 not orthogonal to the slice plane.
  const Mat4 m = Mat4::from_columns({0.7, 0, 0}, {0, 0.7 * 0.948, -0.7 * 0.317}, {0, 0.8, 2.4},
                                    {-120, 35.5, 1e5});
  const Mat4 inv = m.inverse_affine();
  // Translation 1e5 mm: double rounding allows ~1e5 * 2.2e-16 * a few per element.
  EXPECT_LT((m * inv).max_abs_diff(Mat4::identity()), 1e5 * 1e-15);
  const Vec3 p{3.25, 100.5, 7};
  const Vec3 back = inv.transform_point(m.transform_point(p));
  EXPECT_NEAR(back.x, p.x, 1e-9);
  EXPECT_NEAR(back.y, p.y, 1e-9);
  EXPECT_NEAR(back.z, p.z, 1e-9);
}

TEST(Mat4, SingularAffineThrows) {
  const Mat4 m = Mat4::from_columns({1, 0, 0}, {2, 0, 0}, {0, 0, 1}, {0, 0, 0});
  EXPECT_THROW(m.inverse_affine(), std::domain_error);
}

TEST(Vec3, CrossFollowsRightHandRule) {
  EXPECT_EQ(cross(Vec3{1, 0, 0}, Vec3{0, 1, 0}), (Vec3{0, 0, 1}));
  EXPECT_DOUBLE_EQ(length(normalize(Vec3{3, 4, 12})), 1.0);
}

}  // namespace isocast
