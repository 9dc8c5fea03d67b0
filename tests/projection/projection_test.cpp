// MPR, MIP/MinIP and CVP (render/projection.h) on closed-form volumes:
// exact values at predicted pixels, radiological orientation, windowing,
// skipping that changes nothing, and thread-count independence.
#include "render/projection.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <functional>

#include "render/field.h"
#include "samples/phantoms.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

using test::grid_of;

Mat4 diag_affine(Vec3 spacing, Vec3 origin) {
  return Mat4::from_columns({spacing.x, 0, 0}, {0, spacing.y, 0}, {0, 0, spacing.z}, origin);
}

float at(const ProjectionResult& r, int px, int py) { return r.values[static_cast<std::size_t>(py) * r.width + px]; }

// The pixel holding the largest finite value.
void argmax(const ProjectionResult& r, int* px, int* py) {
  float best = -std::numeric_limits<float>::infinity();
  for (int y = 0; y < r.height; ++y)
    for (int x = 0; x < r.width; ++x)
      if (at(r, x, y) > best) {
        best = at(r, x, y);
        *px = x;
        *py = y;
      }
}

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

ProjectionSpec mpr(PlaneOrientation o, Vec3 point, int w, int h, double pixel_mm) {
  ProjectionSpec s;
  s.mode = ProjectionMode::Mpr;
  s.width = w;
  s.height = h;
  s.plane.orientation = o;
  s.plane.point = point;
  s.plane.pixel_mm = pixel_mm;
  return s;
}

// ------------------------------------------------------------------------ MPR

// Trilinear reproduces a linear field exactly; so does every filter that
// reproduces lines away from the edge (clamp to edge breaks linearity
// within a filter radius of it).
TEST(Mpr, LinearRampIsReproducedAtPixelCentres) {
  const Mat4 m = Mat4::from_columns({0.7, 0.1, 0}, {0, 0.9, 0.2}, {0.05, 0, 1.5}, {-20, 13, 40});
  auto ramp = [](double i, double j, double k) { return 2 * i - 3 * j + 0.5 * k + 1; };
  const Grid g = grid_of(13, 11, 9, [&](int i, int j, int k) { return ramp(i, j, k); }, m);
  const Vec3 centre = m.transform_point({6, 5, 4});
  for (const std::string& name : filter_preset_names()) {
    if (!make_filter(name)->conditions().reproduces_lines) continue;
    const double margin = name == "trilinear" ? 0 : 1;  // index distance kept from the faces
    for (auto o : {PlaneOrientation::Axial, PlaneOrientation::Coronal, PlaneOrientation::Sagittal}) {
      ProjectionSpec s = mpr(o, centre, 24, 20, 0.43);
      s.filter.name = name;
      const ProjectionResult r = project(g, s, 2);
      int checked = 0, outside = 0;
      for (int py = 0; py < s.height; ++py)
        for (int px = 0; px < s.width; ++px) {
          // The pixel centre, recomputed from the documented axes.
          Vec3 right{1, 0, 0}, up{0, -1, 0};
          if (o == PlaneOrientation::Coronal) up = {0, 0, 1};
          if (o == PlaneOrientation::Sagittal) right = {0, 1, 0}, up = {0, 0, 1};
          const double u = px + 0.5 - 12, v = 10 - (py + 0.5);
          const Vec3 p = g.to_index.transform_point(centre + right * (u * 0.43) + up * (v * 0.43));
          const bool in = p.x >= 0 && p.x <= 12 && p.y >= 0 && p.y <= 10 && p.z >= 0 && p.z <= 8;
          if (!in) {
            EXPECT_TRUE(std::isnan(at(r, px, py))) << name << " " << px << "," << py;
            ++outside;
            continue;
          }
          if (p.x < margin || p.x > 12 - margin || p.y < margin || p.y > 10 - margin || p.z < margin ||
              p.z > 8 - margin)
            continue;
          EXPECT_FLOAT_EQ(at(r, px, py), static_cast<float>(ramp(p.x, p.y, p.z))) << name << " " << px << "," << py;
          ++checked;
        }
      EXPECT_GT(checked, 100) << name;
      EXPECT_GT(outside, 0) << name;  // the plane reaches past the box
      EXPECT_EQ(r.stats.samples, static_cast<std::int64_t>(s.width) * s.height - outside) << name;
    }
  }
}

// One marker voxel on the patient's left (+L), one anterior (-P), one
// superior (+S), placed by world position in a grid whose i axis runs to
// the patient's right (a flipped affine): the image axes follow LPS, not
// the index axes.
struct Markers {
  Grid grid;
  Vec3 centre{0, 0, 0};
  static constexpr double kMarker = 100;
};

Markers markers() {
  // i -> -L (patient's right), j -> +P, k -> +S; world centre at (0, 0, 0).
  const Mat4 m = Mat4::from_columns({-1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {10, -10, -10});
  std::vector<float> v(21 * 21 * 21, 0.f);
  const Mat4 inv = m.inverse_affine();
  for (const Vec3 w : {Vec3{8, 0, 0}, Vec3{0, -8, 0}, Vec3{0, 0, 8}}) {
    const Vec3 p = inv.transform_point(w);
    v[std::lround(p.x) + 21 * (std::lround(p.y) + 21 * std::lround(p.z))] = Markers::kMarker;
  }
  return Markers{Grid::make(21, 21, 21, std::move(v), m)};
}

// With 21x21 pixels of 1 mm centred on the origin, pixel (px, py) has
// image coordinates u = px - 10 (right), v = 10 - py (up).
std::vector<std::pair<int, int>> marker_pixels(const ProjectionResult& r) {
  std::vector<std::pair<int, int>> found;
  for (int py = 0; py < r.height; ++py)
    for (int px = 0; px < r.width; ++px)
      if (at(r, px, py) == Markers::kMarker) found.emplace_back(px, py);
  return found;
}

TEST(Mpr, AxialIsSeenFromTheFeet) {
  const Markers mk = markers();
  const ProjectionResult r = project(mk.grid, mpr(PlaneOrientation::Axial, mk.centre, 21, 21, 1.0));
  // Patient's left on the image right (u = +8), anterior at the top (v = +8).
  const std::vector<std::pair<int, int>> expected = {{10, 2}, {18, 10}};
  EXPECT_EQ(marker_pixels(r), expected);
}

TEST(Mpr, CoronalIsSeenFromTheFront) {
  const Markers mk = markers();
  const ProjectionResult r = project(mk.grid, mpr(PlaneOrientation::Coronal, mk.centre, 21, 21, 1.0));
  // Superior at the top (v = +8), patient's left on the image right (u = +8).
  const std::vector<std::pair<int, int>> expected = {{10, 2}, {18, 10}};
  EXPECT_EQ(marker_pixels(r), expected);
}

TEST(Mpr, SagittalIsSeenFromThePatientsLeft) {
  const Markers mk = markers();
  const ProjectionResult r = project(mk.grid, mpr(PlaneOrientation::Sagittal, mk.centre, 21, 21, 1.0));
  // Superior at the top (v = +8), anterior on the image left (u = -8).
  const std::vector<std::pair<int, int>> expected = {{10, 2}, {2, 10}};
  EXPECT_EQ(marker_pixels(r), expected);
}

TEST(Mpr, ObliqueWithTheAxialAxesEqualsAxial) {
  const Markers mk = markers();
  ProjectionSpec axial = mpr(PlaneOrientation::Axial, mk.centre, 21, 21, 1.0);
  ProjectionSpec oblique = mpr(PlaneOrientation::Oblique, mk.centre, 21, 21, 1.0);
  oblique.plane.normal = {0, 0, 3};  // not normalised on purpose
  oblique.plane.up = {0, -2, 0.5};   // not orthogonal: orthogonalised like the camera's up
  EXPECT_TRUE(same_bits(project(mk.grid, axial).values, project(mk.grid, oblique).values));
}

TEST(Mpr, DegeneratePlanesNameTheField) {
  const Markers mk = markers();
  ProjectionSpec s = mpr(PlaneOrientation::Oblique, mk.centre, 8, 8, 1.0);
  s.plane.normal = {0, 0, 1};
  s.plane.up = {0, 0, -2};
  try {
    project(mk.grid, s);
    FAIL() << "parallel up accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_EQ(std::string(e.what()).rfind("plane.up:", 0), 0u) << e.what();
  }
  s.plane.normal = {0, 0, 0};
  EXPECT_THROW(project(mk.grid, s), std::invalid_argument);
  s = mpr(PlaneOrientation::Axial, mk.centre, 0, 8, 1.0);
  EXPECT_THROW(project(mk.grid, s), std::invalid_argument);
}

// --------------------------------------------------------------------- window

TEST(Window, MapsLinearlyWithRoundingAndClamps) {
  const Window w{100, 200};  // [0, 200]
  EXPECT_EQ(window_grey(0.f, w), 0);
  EXPECT_EQ(window_grey(200.f, w), 255);
  EXPECT_EQ(window_grey(100.f, w), 128);  // 127.5 rounds up
  EXPECT_EQ(window_grey(40.f, w), 51);    // 255 * 0.2
  EXPECT_EQ(window_grey(-1e6f, w), 0);
  EXPECT_EQ(window_grey(1e6f, w), 255);
  EXPECT_EQ(window_grey(std::nanf(""), w), 0);
  ProjectionResult r;
  r.width = 3;
  r.height = 1;
  r.values = {0.f, 100.f, std::nanf("")};
  const Image8 img = to_grey(r, w);
  EXPECT_EQ(img.channels, 1);
  EXPECT_EQ(img.width, 3);
  EXPECT_EQ(img.pixels, (std::vector<std::uint8_t>{0, 128, 0}));
  EXPECT_THROW(to_grey(r, Window{0, 0}), std::invalid_argument);
}

TEST(Window, DefaultIsTheVolumesElseTheDataRange) {
  const Grid g = grid_of(3, 2, 2, [](int i, int j, int k) { return -50 + 10 * i + j + 100 * k; });
  const Window own = default_window(g, Window{40, 400});
  EXPECT_EQ(own.center, 40);
  EXPECT_EQ(own.width, 400);
  const Window range = default_window(g, std::nullopt);  // data in [-50, 71]
  EXPECT_EQ(range.center, 10.5);
  EXPECT_EQ(range.width, 121);
  const Grid flat = grid_of(2, 2, 2, [](int, int, int) { return 7; });
  EXPECT_EQ(default_window(flat, std::nullopt).width, 1);
}

// ------------------------------------------------------------------- MIP/MinIP

// A camera looking along +S (from the feet), up anterior: right = +L.
CameraSpec axial_camera(Vec3 look_at, double height_mm) {
  CameraSpec c;
  c.projection = Projection::Orthographic;
  c.position = look_at - Vec3{0, 0, 500};
  c.look_at = look_at;
  c.up = {0, -1, 0};
  c.height_mm = height_mm;
  return c;
}

ProjectionSpec ray_spec(ProjectionMode mode, const CameraSpec& cam, int w, int h) {
  ProjectionSpec s;
  s.mode = mode;
  s.camera = cam;
  s.width = w;
  s.height = h;
  return s;
}

// Power-of-two spacings and integer origin: every index along the rays is
// exact, so the face crossings hit the voxel exactly.
TEST(Mip, FindsOneBrightVoxelAtItsPixel) {
  const Mat4 m = diag_affine({0.5, 0.5, 2}, {-4, 3, 10});
  const Grid g = grid_of(16, 16, 16, [](int i, int j, int k) { return i == 5 && j == 9 && k == 11 ? 1000 : 0; }, m);
  // 16 x 16 pixels of 0.5 mm centred on the grid's centre (index 7.5, 7.5):
  // pixel (px, py) sees index (px, py) (right = +i, down = +j).
  const CameraSpec cam = axial_camera(m.transform_point({7.5, 7.5, 7.5}), 8.0);
  const ProjectionResult r = project(g, ray_spec(ProjectionMode::Mip, cam, 16, 16), 2);
  for (int py = 0; py < 16; ++py)
    for (int px = 0; px < 16; ++px) EXPECT_EQ(at(r, px, py), (px == 5 && py == 9) ? 1000.f : 0.f) << px << "," << py;
  EXPECT_EQ(r.stats.rays, 256);
  // A bigger view: rays past the box are NaN.
  const ProjectionResult wide = project(g, ray_spec(ProjectionMode::Mip, axial_camera(cam.look_at, 16.0), 32, 32));
  EXPECT_TRUE(std::isnan(at(wide, 0, 0)));
  EXPECT_EQ(at(wide, 8 + 5, 8 + 9), 1000.f);
}

// A perspective camera placed so that the ray through pixel (40, 10)
// passes through the voxel (CONVENTIONS.md's pinhole model, solved for
// the camera position).
TEST(Mip, PerspectiveFindsTheVoxelAtItsPixel) {
  const Grid g = grid_of(24, 24, 24, [](int i, int j, int k) { return i == 15 && j == 7 && k == 12 ? 500 : 0; });
  const Vec3 voxel{15, 7, 12};
  const int w = 64, h = 48, px = 40, py = 10;
  const double fov = 40, t = std::tan(fov * M_PI / 360);
  const double u = (px + 0.5) / w - 0.5, v = 0.5 - (py + 0.5) / h;
  // forward +z, up -y: right +x, up' -y.
  const Vec3 d = normalize(Vec3{0, 0, 1} + Vec3{1, 0, 0} * (2 * u * t * w / h) + Vec3{0, -1, 0} * (2 * v * t));
  CameraSpec cam;
  cam.projection = Projection::Perspective;
  cam.position = voxel - d * (42 / d.z);
  cam.look_at = cam.position + Vec3{0, 0, 50};
  cam.up = {0, -1, 0};
  cam.fov_deg = fov;
  const ProjectionResult r = project(g, ray_spec(ProjectionMode::Mip, cam, w, h));
  int mx = -1, my = -1;
  argmax(r, &mx, &my);
  EXPECT_EQ(mx, px);
  EXPECT_EQ(my, py);
  EXPECT_NEAR(at(r, px, py), 500.f, 1e-3);
  // Its neighbours see the voxel's tent only partly.
  EXPECT_LT(at(r, px + 1, py), 450.f);
  EXPECT_LT(at(r, px, py - 1), 450.f);
}

TEST(MinIp, FindsOneDarkVoxel) {
  const Grid g = grid_of(16, 16, 16, [](int i, int j, int k) { return i == 3 && j == 12 && k == 6 ? -40 : 100; });
  const CameraSpec cam = axial_camera({7.5, 7.5, 7.5}, 16.0);
  const ProjectionResult r = project(g, ray_spec(ProjectionMode::MinIp, cam, 16, 16));
  for (int py = 0; py < 16; ++py)
    for (int px = 0; px < 16; ++px) EXPECT_EQ(at(r, px, py), (px == 3 && py == 12) ? -40.f : 100.f);
}

TEST(Mip, SlabExcludesAVoxelOutsideIt) {
  const Grid g = grid_of(16, 16, 16, [](int i, int j, int k) { return i == 5 && j == 9 && k == 11 ? 1000 : 0; });
  // The camera sits at z = 7.5 - 500: the voxel is 503.5 mm along the ray,
  // the box spans [492.5, 507.5].
  ProjectionSpec s = ray_spec(ProjectionMode::Mip, axial_camera({7.5, 7.5, 7.5}, 16.0), 16, 16);
  // F is 0 at k <= 10 and k >= 12 on this ray, rising linearly to the voxel.
  s.slab = SlabSpec{495, 502.5};  // k in [2.5, 10]
  EXPECT_EQ(at(project(g, s), 5, 9), 0.f);
  s.slab = SlabSpec{495, 503};  // k up to 10.5: half way up the voxel's tent
  EXPECT_EQ(at(project(g, s), 5, 9), 500.f);
  s.slab = SlabSpec{503, 504};  // k in [10.5, 11.5]
  EXPECT_EQ(at(project(g, s), 5, 9), 1000.f);
  s.slab = SlabSpec{504.5, 1000};  // k from 12
  EXPECT_EQ(at(project(g, s), 5, 9), 0.f);
  s.slab = SlabSpec{0, 490};  // ends before the box
  EXPECT_TRUE(std::isnan(at(project(g, s), 5, 9)));
  s.slab = SlabSpec{10, 5};
  EXPECT_THROW(project(g, s), std::invalid_argument);
}

// F = 2 s (1 - s) along the cell's diagonal at every z: 0 on the faces,
// 0.5 in the middle of the cell.
TEST(Mip, ExactFindsTheMaximumInsideACell) {
  const Grid g = grid_of(2, 2, 2, [](int i, int j, int) { return i != j ? 1 : 0; });
  CameraSpec cam;
  cam.look_at = {0.5, 0.5, 0.5};
  cam.position = cam.look_at - normalize(Vec3{1, 1, 0}) * 10;
  cam.up = {0, 0, 1};
  cam.height_mm = 0.01;
  ProjectionSpec s = ray_spec(ProjectionMode::Mip, cam, 1, 1);
  EXPECT_EQ(project(g, s).values[0], 0.f);
  s.exact = true;
  EXPECT_NEAR(project(g, s).values[0], 0.5f, 1e-6);
  s.filter.name = "catmull-rom";
  EXPECT_THROW(project(g, s), std::invalid_argument);
}

// ---------------------------------------------------------------------- CVP

// Two tubes along x, both on the rays through j = 6: a near dim one (peak
// 80 at k = 7) and a far bright one (peak 200 at k = 17). The rays run +k.
Grid two_vessels() {
  return grid_of(12, 12, 24, [](int, int j, int k) {
    if (j < 5 || j > 7) return 0.0;
    const double w = j == 6 ? 1.0 : 0.5;
    if (k >= 6 && k <= 8) return w * (k == 7 ? 80 : 60);
    if (k >= 16 && k <= 18) return w * (k == 17 ? 200 : 150);
    return 0.0;
  });
}

TEST(Cvp, ShowsTheNearVesselsMaximumWhereMipShowsTheFarOne) {
  const Grid g = two_vessels();
  const CameraSpec cam = axial_camera({5.5, 5.5, 11.5}, 12.0);
  ProjectionSpec s = ray_spec(ProjectionMode::Cvp, cam, 12, 12);
  s.threshold = 50;
  const ProjectionResult cvp = project(g, s);
  s.mode = ProjectionMode::Mip;
  const ProjectionResult mip = project(g, s);
  for (int px = 0; px < 12; ++px) {
    EXPECT_EQ(at(cvp, px, 6), 80.f);  // the near vessel's maximum
    EXPECT_EQ(at(mip, px, 6), 200.f);
    // j = 5: near vessel at half strength (30, 40) stays under the
    // threshold, so the far one (75, 100) is the first vessel.
    EXPECT_EQ(at(cvp, px, 5), 100.f);
    EXPECT_TRUE(std::isnan(at(cvp, px, 2)));  // no vessel: background
    EXPECT_EQ(at(mip, px, 2), 0.f);
  }
  // A threshold above the near vessel: the far one is the first vessel.
  s.mode = ProjectionMode::Cvp;
  s.threshold = 90;
  EXPECT_EQ(at(project(g, s), 4, 6), 200.f);
  // The walk stops in the near vessel: fewer samples than the MIP.
  s.threshold = 50;
  EXPECT_LT(project(g, s).stats.samples, mip.stats.samples);
}

// ------------------------------------------------------------ skip == no skip

void expect_skip_changes_nothing(const Grid& g, ProjectionSpec s, const std::string& what) {
  s.skip = false;
  const ProjectionResult plain = project(g, s, 2);
  s.skip = true;
  const ProjectionResult skipped = project(g, s, 2);
  EXPECT_TRUE(same_bits(plain.values, skipped.values)) << what;
  EXPECT_EQ(plain.stats.cells_skipped, 0) << what;
  EXPECT_LT(skipped.stats.cells_visited, plain.stats.cells_visited) << what;
  EXPECT_LT(skipped.stats.samples, plain.stats.samples) << what;
  // Every cell a ray crosses is either visited or skipped.
  EXPECT_EQ(skipped.stats.cells_visited + skipped.stats.cells_skipped, plain.stats.cells_visited) << what;
  // Thread count does not matter.
  const ProjectionResult one = project(g, s, 1);
  EXPECT_TRUE(same_bits(one.values, skipped.values)) << what;
  EXPECT_EQ(one.stats.cells_visited, skipped.stats.cells_visited) << what;
}

Grid head() { return Grid::from_volume(make_phantom("head")); }

CameraSpec oblique_camera(const Grid& g, double height_mm) {
  const Vec3 centre = g.to_world.transform_point({(g.nx - 1) * 0.5, (g.ny - 1) * 0.5, (g.nz - 1) * 0.5});
  CameraSpec c;
  c.look_at = centre;
  c.position = centre + normalize(Vec3{0.3, -1, 0.2}) * 400;
  c.up = {0, 0, 1};
  c.height_mm = height_mm;
  return c;
}

TEST(Skip, MipMinIpCvpOnTheHeadPhantomAreUnchanged) {
  const Grid g = head();
  const CameraSpec cam = oblique_camera(g, 300);
  for (ProjectionMode mode : {ProjectionMode::Mip, ProjectionMode::MinIp, ProjectionMode::Cvp}) {
    ProjectionSpec s = ray_spec(mode, cam, 96, 80);
    s.threshold = 300;  // CVP: bone
    expect_skip_changes_nothing(g, s, "mode " + std::to_string(static_cast<int>(mode)));
  }
}

TEST(Skip, ExactAndOtherFiltersAndSlabsAreUnchanged) {
  const Grid g = head();
  ProjectionSpec s = ray_spec(ProjectionMode::Mip, oblique_camera(g, 300), 64, 48);
  s.exact = true;
  expect_skip_changes_nothing(g, s, "exact");
  s.exact = false;
  s.filter.name = "catmull-rom";  // negative lobes: Lebesgue-widened bounds
  expect_skip_changes_nothing(g, s, "catmull-rom");
  s.filter.name = "trilinear";
  s.slab = SlabSpec{380, 420};
  expect_skip_changes_nothing(g, s, "slab");
}

// Each pixel's ray (tests/render/helpers.h: CONVENTIONS.md written out),
// row by row.
std::vector<Ray> pixel_rays(const CameraSpec& c, int w, int h) {
  std::vector<Ray> rays;
  for (int py = 0; py < h; ++py)
    for (int px = 0; px < w; ++px) rays.push_back(test::conventions_ray(c, px, py, w, h));
  return rays;
}

// Whether the ray crosses the box of g with a positive length.
bool crosses_box(const Grid& g, const Ray& r) {
  const auto in = test::clip(g, test::index_line(g, r));
  return in && in->second > in->first;
}

// Whether the line meets the ellipsoid's inside (scaled to a unit sphere).
bool crosses_ellipsoid(const Ray& r, const phantom::Ellipsoid& e) {
  const auto& c = e.centre;
  const auto& s = e.semi_axes;
  const Vec3 o{(r.origin.x - c[0]) / s[0], (r.origin.y - c[1]) / s[1], (r.origin.z - c[2]) / s[2]};
  const Vec3 d{r.dir.x / s[0], r.dir.y / s[1], r.dir.z / s[2]};
  // |o + t d|^2 = 1 has two distinct roots.
  const double b = dot(o, d), disc = b * b - dot(d, d) * (dot(o, o) - 1);
  return disc > 0;
}

TEST(Skip, ExactNeverFindsLessThanFaceSampling) {
  const Grid g = head();
  const int w = 48, h = 40;
  ProjectionSpec s = ray_spec(ProjectionMode::Mip, oblique_camera(g, 300), w, h);
  const ProjectionResult faces = project(g, s);
  s.exact = true;
  const ProjectionResult exact = project(g, s);
  // Not a pass on an empty image: every ray that crosses the box has a
  // value, and the head fills most of the view. A ray through the brain
  // (semi-axes 62 x 82 x 73) crosses the 7 mm skull twice, whose middle,
  // 3.5 PSF sigma from either edge, is above 1000 HU.
  int crossing = 0, through_brain = 0;
  for (const Ray& r : pixel_rays(s.camera, w, h)) {
    crossing += crosses_box(g, r);
    through_brain += crosses_ellipsoid(r, phantom::kHead.layers[2]);
  }
  EXPECT_GT(crossing, w * h / 2);
  EXPECT_GT(through_brain, crossing / 8);
  int compared = 0, bone = 0;
  float brightest = -std::numeric_limits<float>::infinity();
  for (std::size_t p = 0; p < faces.values.size(); ++p) {
    if (std::isnan(faces.values[p])) {
      EXPECT_TRUE(std::isnan(exact.values[p]));
      continue;
    }
    EXPECT_GE(exact.values[p], faces.values[p]);
    // Trilinear F lies within its samples' range: [-1000, 1500] HU.
    EXPECT_LE(exact.values[p], phantom::kHead.layers[7].value);
    EXPECT_GE(exact.values[p], phantom::kHead.air);
    ++compared;
    bone += exact.values[p] >= 1000;
    brightest = std::max(brightest, exact.values[p]);
  }
  EXPECT_EQ(compared, crossing);
  // The jaw's 1500 HU ring (6 mm, blurred at both edges) is brighter than
  // the skull anywhere.
  EXPECT_GE(bone, through_brain);
  EXPECT_GT(brightest, phantom::kHead.layers[1].value + 300);
}

// MIP and MinIP are the maximum and minimum of trilinear F over the ray's
// entry, its exit and every cell face it crosses (projection.h), here from
// the test's own rays, face crossings and trilinear sum: with and without
// skipping, the walk's corner reuse and skip test change no value beyond
// rounding (1e-9 of the data range).
TEST(Mip, IsTheExtremeOverTheFaceCrossings) {
  // Hashed noise on a slope: extremes everywhere, no two cells alike.
  const Grid g = grid_of(21, 17, 13, [](int i, int j, int k) {
    const unsigned h = (i * 73856093u) ^ (j * 19349663u) ^ (k * 83492791u);
    return static_cast<double>(h % 1000) + 40.0 * i - 25.0 * j + 10.0 * k;
  });
  CameraSpec cam;
  cam.look_at = {10, 8, 6};
  cam.position = cam.look_at + normalize(Vec3{0.35, -1, 0.27}) * 60;
  cam.up = {0, 0, 1};
  cam.height_mm = 18;
  const int w = 40, h = 36;
  std::int64_t compared = 0;
  for (ProjectionMode mode : {ProjectionMode::Mip, ProjectionMode::MinIp})
    for (bool skip : {false, true}) {
      ProjectionSpec s = ray_spec(mode, cam, w, h);
      s.skip = skip;
      const ProjectionResult r = project(g, s, 2);
      // The rays run down the slope: the MIP passes bricks below its max.
      if (mode == ProjectionMode::Mip) {
        EXPECT_EQ(r.stats.cells_skipped > 0, skip);
      }
      if (!skip) {
        EXPECT_EQ(r.stats.cells_skipped, 0);
      }
      const std::vector<Ray> rays = pixel_rays(cam, w, h);
      for (std::size_t p = 0; p < rays.size(); ++p) {
        const test::IndexLine l = test::index_line(g, rays[p]);
        const auto in = test::clip(g, l);
        if (!in || !(in->second > in->first)) {
          EXPECT_TRUE(std::isnan(r.values[p])) << p;
          continue;
        }
        double want = mode == ProjectionMode::Mip ? -test::kInf : test::kInf;
        for (double t : test::cell_breaks(l, in->first, in->second)) {
          const double v = test::trilinear(g, {l.a[0] + t * l.b[0], l.a[1] + t * l.b[1], l.a[2] + t * l.b[2]});
          want = mode == ProjectionMode::Mip ? std::max(want, v) : std::min(want, v);
        }
        EXPECT_NEAR(r.values[p], want, 1e-9 * 2000 + std::abs(want) * 1e-7) << p << (skip ? " skip" : "");
        ++compared;
      }
    }
  EXPECT_GT(compared, 4 * w * h / 2);
}

TEST(Skip, CallersTreeMustFit) {
  const Grid g = head();
  const auto linear = make_filter(FilterSpec{});
  const RangeTree tree = RangeTree::build(g, *linear);
  ProjectionSpec s = ray_spec(ProjectionMode::Mip, oblique_camera(g, 300), 32, 32);
  // The caller's tree (as a volume's pipeline keeps it) gives the same
  // image and the same work as one built for the call.
  const ProjectionResult given = project(g, s, 0, &tree), own = project(g, s);
  EXPECT_TRUE(same_bits(given.values, own.values));
  EXPECT_EQ(given.stats.cells_visited, own.stats.cells_visited);
  EXPECT_GT(given.stats.cells_skipped, 0);
  // A tree of another filter or grid is refused, not used.
  s.filter.name = "cubic-bspline";
  EXPECT_THROW(project(g, s, 0, &tree), std::invalid_argument);
  s.filter.name = "trilinear";
  const Grid other = grid_of(9, 8, 7, [](int i, int j, int k) { return static_cast<double>(i + j + k); });
  EXPECT_THROW(project(other, s, 0, &tree), std::invalid_argument);
  // No skipping: the tree is not needed and not checked.
  s.skip = false;
  EXPECT_NO_THROW(project(other, s, 0, &tree));
}

}  // namespace
}  // namespace isocast
