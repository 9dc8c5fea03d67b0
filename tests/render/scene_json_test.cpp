// Scene JSON: defaults, every field, round trip, strict errors naming the
// field path; the default scene for a volume.
#include <gtest/gtest.h>

#include "render/scene_json.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

std::string error_of(const std::string& json) {
  try {
    parse_scene(json);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(SceneJson, DefaultsForEverythingButTissues) {
  const Scene s = parse_scene(R"({"tissues": [{"iso": 300}]})");
  EXPECT_EQ(s.width, 512);
  EXPECT_EQ(s.height, 512);
  ASSERT_EQ(s.tissues.size(), 1u);
  EXPECT_EQ(s.tissues[0].iso, 300.f);
  EXPECT_EQ(s.filter.name, "trilinear");
  EXPECT_EQ(s.gradient, "central");
  EXPECT_EQ(s.traversal.method, Method::Iso);
  EXPECT_FALSE(s.traversal.exact);
  EXPECT_LT(s.traversal.accuracy.bisections, 0);
  EXPECT_GT(s.traversal.accuracy.epsilon_mm, 0);
}

TEST(SceneJson, EveryFieldAndRoundTrip) {
  const Scene s = parse_scene(R"({
    "width": 320, "height": 200,
    "camera": {"projection": "perspective", "position": [1, 2, 3], "look_at": [4, 5, 6],
               "up": [0, 0, 1], "fov_deg": 170},
    "tissues": [{"iso": -500.5, "name": "skin", "color": [1, 0.8, 0.6]}, {"iso": 400}],
    "filter": {"name": "cubic", "B": 0.3333333333333333, "C": 0.3333333333333333},
    "gradient": "intermediate",
    "accuracy": {"bisections": 3},
    "method": "fixed-step", "step_voxels": 0.25,
    "exact": false})");
  EXPECT_EQ(s.width, 320);
  EXPECT_EQ(s.height, 200);
  EXPECT_EQ(s.camera.projection, Projection::Perspective);
  EXPECT_EQ(s.camera.position, (Vec3{1, 2, 3}));
  EXPECT_EQ(s.camera.look_at, (Vec3{4, 5, 6}));
  EXPECT_EQ(s.camera.up, (Vec3{0, 0, 1}));
  EXPECT_EQ(s.camera.fov_deg, 170);
  ASSERT_EQ(s.tissues.size(), 2u);
  EXPECT_EQ(s.tissues[0].name, "skin");
  EXPECT_EQ(s.tissues[0].iso, -500.5f);
  EXPECT_EQ(s.tissues[0].color[1], 0.8);
  EXPECT_EQ(s.filter.name, "cubic");
  EXPECT_EQ(s.filter.B, 1.0 / 3);
  EXPECT_EQ(s.gradient, "intermediate");
  EXPECT_EQ(s.traversal.accuracy.bisections, 3);
  EXPECT_EQ(s.traversal.method, Method::FixedStep);
  EXPECT_EQ(s.traversal.step_voxels, 0.25);
  // Serialise and parse again: the same dump.
  const std::string once = scene_to_json(s);
  EXPECT_EQ(scene_to_json(parse_scene(once)), once);
  const Scene o = parse_scene(R"({"tissues": [{"iso": 1}], "filter": {"name": "quartic", "a": -0.5},
                                  "accuracy": {"epsilon_mm": 0.01}, "exact": true, "filter": "trilinear"})");
  EXPECT_EQ(scene_to_json(parse_scene(scene_to_json(o))), scene_to_json(o));
  EXPECT_TRUE(o.traversal.exact);
  EXPECT_EQ(o.traversal.accuracy.epsilon_mm, 0.01);
}

TEST(SceneJson, StrictErrorsNameTheField) {
  const std::pair<const char*, const char*> cases[] = {
      {R"({"tissues": [{"iso": 1}], "colour": 1})", "colour: unknown key"},
      {R"({"tissues": [{"iso": 1}], "camera": {"fov": 3}})", "camera.fov: unknown key"},
      {R"({"tissues": [{"iso": 1}], "camera": {"projection": "perspective", "fov_deg": 180}})",
       "camera.fov_deg: must be in (0, 180)"},
      {R"({"tissues": [{"iso": 1}], "camera": {"projection": "perspective", "fov_deg": "wide"}})",
       "camera.fov_deg: must be a number"},
      {R"({"tissues": [{"iso": 1}], "camera": {"height_mm": -2}})", "camera.height_mm: must be positive"},
      {R"({"tissues": [{"iso": 1}], "camera": {"projection": "fisheye"}})", "camera.projection"},
      {R"({"tissues": [{"iso": 1}], "camera": {"position": [1, 2]}})", "camera.position: must be an array of 3"},
      {R"({"tissues": [{"iso": 1}], "camera": {"up": [0, 0, 0]}})", "camera.up"},
      {R"({"tissues": [{"iso": 1}], "camera": {"look_at": [0, 0, -100]}})", "camera.look_at"},
      {R"({"tissues": []})", "tissues: at least one"},
      {R"({})", "tissues"},
      {R"({"tissues": [{"iso": "bone"}]})", "tissues[0].iso: must be a number"},
      {R"({"tissues": [{"iso": 1}, {"name": "x"}]})", "tissues[1].iso: required"},
      {R"({"tissues": [{"iso": 1, "color": [1, 2, 0]}]})", "tissues[0].color"},
      {R"({"tissues": [{"iso": 1, "density": 1}]})", "tissues[0].density: unknown key"},
      {R"({"tissues": [{"iso": 1}], "width": 0})", "width: must be in [1, 16384]"},
      {R"({"tissues": [{"iso": 1}], "width": 10.5})", "width: must be an integer"},
      {R"({"tissues": [{"iso": 1}], "filter": "sinc"})", "filter:"},
      {R"({"tissues": [{"iso": 1}], "filter": {"name": "cubic", "a": 1}})", "filter.a: unknown key"},
      {R"({"tissues": [{"iso": 1}], "gradient": "sobel"})", "gradient:"},
      {R"({"tissues": [{"iso": 1}], "accuracy": {"epsilon_mm": 0}})", "accuracy.epsilon_mm: must be positive"},
      {R"({"tissues": [{"iso": 1}], "accuracy": {"epsilon_mm": 1, "bisections": 2}})", "accuracy: give exactly one"},
      {R"({"tissues": [{"iso": 1}], "accuracy": {"bisections": -1}})", "accuracy.bisections"},
      {R"({"tissues": [{"iso": 1}], "method": "raymarch"})", "method:"},
      {R"({"tissues": [{"iso": 1}], "step_voxels": 0})", "step_voxels:"},
      {R"({"tissues": [{"iso": 1}], "exact": 1})", "exact: must be true or false"},
      {R"({"tissues": [{"iso": 1}], "exact": true, "filter": "catmull-rom"})", "exact:"},
      {R"([1, 2])", "scene: must be an object"},
      {R"({"tissues": )", "scene: not valid JSON"},
  };
  for (const auto& [json, want] : cases) {
    const std::string got = error_of(json);
    EXPECT_EQ(got.rfind(want, 0), 0u) << json << " -> \"" << got << "\"";
  }
}

// A cut plane's "invert": kept unset when absent (so resolve_grey can give
// it the volume's), written back only when set; resolve_grey fills in the
// unset ones and leaves a chosen value alone.
TEST(SceneJson, CutPlaneInvertRoundTripsAndResolves) {
  Scene s = parse_scene(R"({"tissues": [{"iso": 1}], "cut_planes": [
      {"point": [0, 0, 0], "normal": [0, 0, 1]},
      {"point": [0, 0, 1], "normal": [0, 0, 1], "invert": false},
      {"point": [0, 0, 2], "normal": [0, 0, 1], "invert": true}]})");
  ASSERT_EQ(s.cut_planes.size(), 3u);
  EXPECT_FALSE(s.cut_planes[0].invert.has_value());
  EXPECT_EQ(s.cut_planes[1].invert, std::optional<bool>(false));
  EXPECT_EQ(s.cut_planes[2].invert, std::optional<bool>(true));
  const std::string text = scene_to_json(s);
  const Scene back = parse_scene(text);
  for (std::size_t i = 0; i < 3; ++i) EXPECT_EQ(back.cut_planes[i].invert, s.cut_planes[i].invert) << i;
  EXPECT_EQ(scene_to_json(back), text);
  Scene mono1 = s, mono2 = s;
  resolve_grey(&mono1, true);
  resolve_grey(&mono2, false);
  EXPECT_EQ(mono1.cut_planes[0].invert, std::optional<bool>(true));
  EXPECT_EQ(mono2.cut_planes[0].invert, std::optional<bool>(false));
  for (const Scene* r : {&mono1, &mono2}) {
    EXPECT_EQ(r->cut_planes[1].invert, std::optional<bool>(false));
    EXPECT_EQ(r->cut_planes[2].invert, std::optional<bool>(true));
  }
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1}], "cut_planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "invert": 1}]})"),
            "cut_planes[0].invert: must be true or false");
}

TEST(SceneJson, DefaultSceneFitsTheVolume) {
  // An anisotropic, translated grid: the anterior view sees all of it.
  Mat4 m = Mat4::identity();
  m(0, 0) = 0.9;
  m(1, 1) = 0.9;
  m(2, 2) = 2.0;
  m(0, 3) = -100;
  m(1, 3) = 40;
  m(2, 3) = 7;
  const Grid g = test::grid_of(20, 30, 12, [](int i, int, int) { return i; }, m);
  const Scene s = default_scene(g, 5);
  EXPECT_EQ(s.width, 512);
  EXPECT_EQ(s.height, 512);
  EXPECT_EQ(s.camera.projection, Projection::Orthographic);
  const Camera cam(s.camera, s.width, s.height);
  // Looking along +P (LPS y) with superior up, patient's left on the right.
  EXPECT_EQ(cam.forward(), (Vec3{0, 1, 0}));
  EXPECT_EQ(cam.up(), (Vec3{0, 0, 1}));
  EXPECT_EQ(cam.right(), (Vec3{1, 0, 0}));
  // Every corner of the box projects inside the image and in front of it.
  for (int c = 0; c < 8; ++c) {
    const Vec3 p = g.to_world.transform_point({c & 1 ? 19.0 : 0, c & 2 ? 29.0 : 0, c & 4 ? 11.0 : 0});
    const Vec3 d = p - s.camera.position;
    EXPECT_GT(dot(d, cam.forward()), 0);
    EXPECT_LT(std::abs(dot(d, cam.right())), s.camera.height_mm / 2);
    EXPECT_LT(std::abs(dot(d, cam.up())), s.camera.height_mm / 2);
  }
  EXPECT_EQ(default_iso(g), 9.5f);  // no 400 in range: the middle
}

TEST(Camera, RaysFollowTheConventions) {
  CameraSpec o;
  o.position = {0, 0, 0};
  o.look_at = {0, 0, 10};
  o.up = {0, -1, 0};
  o.height_mm = 20;
  const Camera ortho(o, 40, 20);
  // forward +z, right = forward x up = (0,0,1) x (0,-1,0) = (1, 0, 0).
  EXPECT_EQ(ortho.right(), (Vec3{1, 0, 0}));
  EXPECT_EQ(ortho.up(), (Vec3{0, -1, 0}));
  const Ray r = ortho.ray(0, 0);  // top-left pixel centre: u = -0.4875, v = 0.475
  EXPECT_NEAR(r.origin.x, -0.4875 * 40, 1e-12);
  EXPECT_NEAR(r.origin.y, -0.475 * 20, 1e-12);
  EXPECT_EQ(r.dir, (Vec3{0, 0, 1}));
  CameraSpec p = o;
  p.projection = Projection::Perspective;
  p.fov_deg = 90;
  const Camera persp(p, 2, 2);
  const Ray q = persp.ray(1, 1);  // u = 0.25, v = -0.25; tan 45 = 1
  const Vec3 want = normalize(Vec3{0, 0, 1} + 2 * 0.25 * Vec3{1, 0, 0} + 2 * -0.25 * Vec3{0, -1, 0});
  EXPECT_NEAR(q.dir.x, want.x, 1e-15);
  EXPECT_NEAR(q.dir.y, want.y, 1e-15);
  EXPECT_NEAR(q.dir.z, want.z, 1e-15);
  EXPECT_EQ(q.origin, p.position);
  p.fov_deg = 180;
  EXPECT_THROW(Camera(p, 2, 2), std::invalid_argument);
  EXPECT_THROW(Camera(o, 0, 2), std::invalid_argument);
}

}  // namespace
}  // namespace isocast
