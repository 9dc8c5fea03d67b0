// Strict JSON of projections (render/projection_json.h): defaults resolved
// from the grid, a round trip, and errors that name the field.
#include "render/projection_json.h"

#include <gtest/gtest.h>

#include <cmath>

namespace isocast {
namespace {

Grid small_grid() {
  // 0.8 x 0.6 x 2.5 mm, origin (-10, 5, 30): centre at index (4.5, 3.5, 2).
  const Mat4 m = Mat4::from_columns({0.8, 0, 0}, {0, 0.6, 0}, {0, 0, 2.5}, {-10, 5, 30});
  return Grid::make(10, 8, 5, std::vector<float>(400, 1.f), m);
}

// The error message of parsing `text`, or "" when it parses.
std::string error_of(const std::string& text) {
  try {
    parse_projection(text, small_grid());
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

// The message starts with the field path.
void expect_names(const std::string& text, const std::string& field) {
  const std::string e = error_of(text);
  EXPECT_EQ(e.rfind(field + ":", 0), 0u) << text << " -> " << e;
}

TEST(ProjectionJson, MprDefaultsComeFromTheGrid) {
  const ProjectionSpec s = parse_projection(R"({"mode": "mpr"})", small_grid());
  EXPECT_EQ(s.mode, ProjectionMode::Mpr);
  EXPECT_EQ(s.plane.orientation, PlaneOrientation::Axial);
  ASSERT_TRUE(s.plane.point.has_value());
  EXPECT_EQ(*s.plane.point, (Vec3{-10 + 0.8 * 4.5, 5 + 0.6 * 3.5, 30 + 2.5 * 2}));
  EXPECT_DOUBLE_EQ(s.plane.pixel_mm, 0.6);  // the finest spacing
  EXPECT_EQ(s.width, 512);
  EXPECT_FALSE(s.window.has_value());
  EXPECT_EQ(s.filter.name, "trilinear");
}

TEST(ProjectionJson, ParsesEveryField) {
  const ProjectionSpec m = parse_projection(
      R"({"mode": "mpr", "width": 64, "height": 32, "filter": "catmull-rom",
          "window": {"lo": -100, "hi": 300},
          "plane": {"orientation": "oblique", "point": [1, 2, 3], "normal": [0, 1, 1], "up": [0, 0, 1],
                    "pixel_mm": 0.25}})",
      small_grid());
  EXPECT_EQ(m.width, 64);
  EXPECT_EQ(m.height, 32);
  EXPECT_EQ(m.filter.name, "catmull-rom");
  EXPECT_EQ(m.window->center, 100);
  EXPECT_EQ(m.window->width, 400);
  EXPECT_EQ(m.plane.orientation, PlaneOrientation::Oblique);
  EXPECT_EQ(*m.plane.point, (Vec3{1, 2, 3}));
  EXPECT_EQ(m.plane.normal, (Vec3{0, 1, 1}));
  EXPECT_EQ(m.plane.pixel_mm, 0.25);
  const ProjectionSpec c = parse_projection(
      R"({"mode": "cvp", "threshold": 150.5, "window": {"center": 40, "width": 400},
          "camera": {"projection": "perspective", "position": [0, -300, 0], "look_at": [0, 0, 0],
                     "up": [0, 0, 1], "fov_deg": 30},
          "slab": {"near": 10, "far": 250}, "exact": true, "skip": false})",
      small_grid());
  EXPECT_EQ(c.mode, ProjectionMode::Cvp);
  EXPECT_EQ(c.threshold, 150.5);
  EXPECT_EQ(c.camera.projection, Projection::Perspective);
  EXPECT_EQ(c.camera.fov_deg, 30);
  EXPECT_EQ(c.camera.position, (Vec3{0, -300, 0}));
  EXPECT_EQ(c.slab->near_mm, 10);
  EXPECT_EQ(c.slab->far_mm, 250);
  EXPECT_TRUE(c.exact);
  EXPECT_FALSE(c.skip);
  EXPECT_EQ(parse_projection(R"({"mode": "minip"})", small_grid()).mode, ProjectionMode::MinIp);
}

TEST(ProjectionJson, RoundTripsThroughItsOwnOutput) {
  const Grid g = small_grid();
  for (const char* text :
       {R"({"mode": "mpr", "plane": {"orientation": "sagittal", "pixel_mm": 0.5}, "window": {"center": 1, "width": 2}})",
        R"({"mode": "mip", "width": 100, "height": 50, "filter": {"name": "cubic", "B": 0.5, "C": 0.25},
            "slab": {"near": 5}})",
        R"({"mode": "cvp", "threshold": 3, "camera": {"projection": "perspective", "fov_deg": 60}})"}) {
    const std::string once = projection_to_json(parse_projection(text, g));
    EXPECT_EQ(projection_to_json(parse_projection(once, g)), once) << text;
  }
}

TEST(ProjectionJson, ErrorsNameTheField) {
  expect_names("[1, 2]", "projection");
  expect_names("{", "projection");
  expect_names(R"({})", "mode");
  expect_names(R"({"mode": "xray"})", "mode");
  expect_names(R"({"mode": "mip", "colour": 1})", "colour");
  expect_names(R"({"mode": "mip", "width": 0})", "width");
  expect_names(R"({"mode": "mip", "height": 2.5})", "height");
  expect_names(R"({"mode": "mip", "filter": "gauss"})", "filter");
  expect_names(R"({"mode": "mip", "window": {"center": 1}})", "window.width");
  expect_names(R"({"mode": "mip", "window": {"center": 1, "width": 0}})", "window.width");
  expect_names(R"({"mode": "mip", "window": {"lo": 3, "hi": 1}})", "window.hi");
  expect_names(R"({"mode": "mip", "window": {"lo": 3, "width": 1}})", "window");
  expect_names(R"({"mode": "mip", "plane": {}})", "plane");
  expect_names(R"({"mode": "mip", "threshold": 5})", "threshold");
  expect_names(R"({"mode": "cvp"})", "threshold");
  expect_names(R"({"mode": "cvp", "threshold": "high"})", "threshold");
  expect_names(R"({"mode": "mip", "camera": {"fov_deg": 30}})", "camera.fov_deg");
  expect_names(R"({"mode": "mip", "camera": {"zoom": 2}})", "camera.zoom");
  expect_names(R"({"mode": "mip", "camera": {"up": [0, 1, 0], "position": [0, -10, 0], "look_at": [0, 0, 0]}})",
               "camera.up");
  expect_names(R"({"mode": "mip", "slab": {"near": -1}})", "slab.near");
  expect_names(R"({"mode": "mip", "slab": {"near": 5, "far": 5}})", "slab.far");
  expect_names(R"({"mode": "mip", "slab": {"depth": 5}})", "slab.depth");
  expect_names(R"({"mode": "mip", "exact": 1})", "exact");
  expect_names(R"({"mode": "mip", "exact": true, "filter": "catmull-rom"})", "exact");
  expect_names(R"({"mode": "mip", "skip": "no"})", "skip");
  expect_names(R"({"mode": "mpr", "camera": {}})", "camera");
  expect_names(R"({"mode": "mpr", "slab": {"near": 1}})", "slab");
  expect_names(R"({"mode": "mpr", "plane": {"orientation": "diagonal"}})", "plane.orientation");
  expect_names(R"({"mode": "mpr", "plane": {"normal": [0, 0, 1]}})", "plane.normal");
  expect_names(R"({"mode": "mpr", "plane": {"orientation": "oblique", "up": [0, 0, 1]}})", "plane.normal");
  expect_names(R"({"mode": "mpr", "plane": {"orientation": "oblique", "normal": [0, 0, 0], "up": [0, 0, 1]}})",
               "plane.normal");
  expect_names(R"({"mode": "mpr", "plane": {"orientation": "oblique", "normal": [0, 0, 1], "up": [0, 0, -3]}})",
               "plane.up");
  expect_names(R"({"mode": "mpr", "plane": {"point": [0, 0]}})", "plane.point");
  expect_names(R"({"mode": "mpr", "plane": {"pixel_mm": 0}})", "plane.pixel_mm");
  expect_names(R"({"mode": "mpr", "plane": {"thickness": 1}})", "plane.thickness");
}

}  // namespace
}  // namespace isocast
