// A field linear in index space is reproduced exactly by trilinear
// interpolation, so every depth must equal the analytic plane intersection
// (within 1e-5 mm) for any camera and any affine (oblique, anisotropic,
// sheared as a gantry tilt), through the pipeline façade and a layer renderer on its own,
// and every normal the world gradient A^-T g computed here.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "render/layers.h"
#include "render/camera.h"
#include "render/traverse.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

using test::kInf;

// F = g . (i, j, k) + c with dyadic coefficients: every sample is exact in float.
const Vec3 kG{0.5, -0.25, 0.75};
constexpr double kC = 3.0;

Grid linear_grid(int nx, int ny, int nz, const Mat4& m) {
  return test::grid_of(nx, ny, nz, [](int i, int j, int k) { return kG.x * i + kG.y * j + kG.z * k + kC; }, m);
}

// Analytic first hit of {F = iso} along the ray, or +inf; nullopt when the
// ray is too close to a degenerate case (the root at a clip end) to judge.
std::optional<double> analytic(const Grid& g, const Ray& ray, double iso) {
  const test::IndexLine l = test::index_line(g, ray);
  const auto span = test::clip(g, l);
  if (!span) return kInf;
  const double slope = dot(kG, l.b);
  const double at0 = dot(kG, l.a) + kC - iso;
  const double f_lo = at0 + slope * span->first, f_hi = at0 + slope * span->second;
  if (std::abs(f_lo) < 1e-6 || std::abs(f_hi) < 1e-6) return std::nullopt;
  if ((f_lo < 0) == (f_hi < 0)) return kInf;
  return -at0 / slope;
}

// F at the grid's centre: a plane near it is seen from every side.
double f_centre(const Grid& g) { return kG.x * (g.nx - 1) / 2 + kG.y * (g.ny - 1) / 2 + kG.z * (g.nz - 1) / 2 + kC; }

// The world normal of {F = iso} for F = g . index + c, written out here:
// with world = A index + t, F(world) = g . A^-1 (world - t), so its world
// gradient is A^-T g. A^-1 by cofactors (adjugate over determinant), not
// through Mat4::inverse_affine or render/gradient; checked once per grid
// against the plane's normal from two of its world tangents (cross product
// of A t1 and A t2 for index tangents t1, t2 orthogonal to g), which needs
// no inverse at all. Unit, facing the viewer (dot with dir <= 0).
Vec3 plane_normal_by_inverse_transpose(const Mat4& to_world, const Vec3& g, const Vec3& dir) {
  double a[3][3];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) a[r][c] = to_world(r, c);
  // cof[r][c] = (-1)^(r+c) minor(r, c); A^-1 = cof^T / det, so A^-T = cof / det.
  double cof[3][3];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      const int r0 = (r + 1) % 3, r1 = (r + 2) % 3, c0 = (c + 1) % 3, c1 = (c + 2) % 3;
      cof[r][c] = a[r0][c0] * a[r1][c1] - a[r0][c1] * a[r1][c0];  // cyclic order carries the sign
    }
  const double det = a[0][0] * cof[0][0] + a[0][1] * cof[0][1] + a[0][2] * cof[0][2];
  const double gv[3] = {g.x, g.y, g.z};
  double n[3];
  for (int r = 0; r < 3; ++r) n[r] = (cof[r][0] * gv[0] + cof[r][1] * gv[1] + cof[r][2] * gv[2]) / det;
  Vec3 out = normalize(Vec3{n[0], n[1], n[2]});
  // The same direction from the forward map alone.
  const Vec3 t1 = cross(g, std::abs(g.x) < 0.9 * length(g) ? Vec3{1, 0, 0} : Vec3{0, 1, 0}), t2 = cross(g, t1);
  const Vec3 by_tangents = normalize(cross(to_world.transform_vector(t1), to_world.transform_vector(t2)));
  EXPECT_NEAR(std::abs(dot(out, by_tangents)), 1.0, 1e-12) << "inverse transpose vs tangents";
  if (dot(out, dir) > 0) out = -out;
  return out;
}

// Renders every pixel through the Traverser, the pipeline façade (the
// CLI's and the service's) and a LayerRenderer on its own and compares each with
// the analytic depth and normal; returns the number of hits checked.
int check_view(const Grid& g, const CameraSpec& cam, int w, int h, double iso) {
  Scene scene;
  scene.width = w;
  scene.height = h;
  scene.camera = cam;
  scene.tissues = {test::tissue(static_cast<float>(iso), "plane")};
  scene.traversal.accuracy.epsilon_mm = 1e-6;
  const Camera camera(scene.camera, scene.width, scene.height);
  const LayerFrame frame = test::first_hits(g, scene, 2);
  const LayerFrame layered = LayerRenderer(g, scene).render(2);
  const Traverser trav(g, scene.traversal);
  const double iso_f = static_cast<float>(iso);
  int hits = 0;
  for (int py = 0; py < h; ++py)
    for (int px = 0; px < w; ++px) {
      const Ray ray = camera.ray(px, py);
      const auto want = analytic(g, ray, iso_f);
      if (!want) continue;
      Hit hit;
      const bool got = trav.first_hit(ray, static_cast<float>(iso), nullptr, &hit, nullptr);
      const float depth = frame.tissues[0].depth[py * w + px];
      const std::size_t pixel = static_cast<std::size_t>(py) * w + px;
      const float layer_depth = layered.tissues[0].depth[pixel];
      if (*want == kInf) {
        EXPECT_FALSE(got) << px << "," << py << " t=" << hit.t;
        EXPECT_EQ(depth, std::numeric_limits<float>::infinity()) << px << "," << py;
        EXPECT_EQ(layered.tissues[0].count[pixel], 0) << px << "," << py;
        EXPECT_EQ(layer_depth, std::numeric_limits<float>::infinity()) << px << "," << py;
        continue;
      }
      ++hits;
      EXPECT_TRUE(got) << px << "," << py;
      EXPECT_NEAR(hit.t, *want, 1e-5) << px << "," << py;
      // The float buffer: the same within float rounding of the depth.
      EXPECT_NEAR(depth, *want, 1e-5 + 1e-7 * std::abs(*want)) << px << "," << py;
      // The layered renderer: one crossing of the plane, at the same depth.
      EXPECT_EQ(layered.tissues[0].count[pixel], 1) << px << "," << py;
      EXPECT_NEAR(layer_depth, *want, 1e-5 + 1e-7 * std::abs(*want)) << px << "," << py;
      // The normal: the world gradient direction M^-T g, facing the viewer
      // (central differences are exact for a line one sample from the edge).
      const Vec3 p = hit.index;
      if (p.x < 1 || p.y < 1 || p.z < 1 || p.x > g.nx - 2 || p.y > g.ny - 2 || p.z > g.nz - 2) continue;
      const Vec3 nw = plane_normal_by_inverse_transpose(g.to_world, kG, ray.dir);
      for (const float* n : {&frame.tissues[0].normal[3 * pixel], &layered.tissues[0].normal[3 * pixel]}) {
        EXPECT_NEAR(n[0], nw.x, 1e-4) << px << "," << py;
        EXPECT_NEAR(n[1], nw.y, 1e-4) << px << "," << py;
        EXPECT_NEAR(n[2], nw.z, 1e-4) << px << "," << py;
      }
    }
  return hits;
}

Mat4 rotation_xyz(double ax, double ay, double az) {
  const double cx = std::cos(ax), sx = std::sin(ax), cy = std::cos(ay), sy = std::sin(ay),
               cz = std::cos(az), sz = std::sin(az);
  Mat4 rx = Mat4::identity(), ry = Mat4::identity(), rz = Mat4::identity();
  rx(1, 1) = cx; rx(1, 2) = -sx; rx(2, 1) = sx; rx(2, 2) = cx;
  ry(0, 0) = cy; ry(0, 2) = sy; ry(2, 0) = -sy; ry(2, 2) = cy;
  rz(0, 0) = cz; rz(0, 1) = -sz; rz(1, 0) = sz; rz(1, 1) = cz;
  return rz * ry * rx;
}

Mat4 scale_translate(double sx, double sy, double sz, const Vec3& t) {
  Mat4 m = Mat4::identity();
  m(0, 0) = sx; m(1, 1) = sy; m(2, 2) = sz;
  m(0, 3) = t.x; m(1, 3) = t.y; m(2, 3) = t.z;
  return m;
}

// The world centre of the grid box.
Vec3 centre(const Grid& g) {
  return g.to_world.transform_point({(g.nx - 1) / 2.0, (g.ny - 1) / 2.0, (g.nz - 1) / 2.0});
}

CameraSpec ortho(const Vec3& look_at, const Vec3& from_dir, double dist, double height, const Vec3& up) {
  CameraSpec c;
  c.projection = Projection::Orthographic;
  c.look_at = look_at;
  c.position = look_at + normalize(from_dir) * dist;
  c.up = up;
  c.height_mm = height;
  return c;
}

CameraSpec persp(const Vec3& look_at, const Vec3& position, double fov, const Vec3& up) {
  CameraSpec c;
  c.projection = Projection::Perspective;
  c.look_at = look_at;
  c.position = position;
  c.up = up;
  c.fov_deg = fov;
  return c;
}

TEST(LinearField, OrthographicAxisAligned) {
  const Grid g = linear_grid(12, 10, 9, Mat4::identity());
  const Vec3 c = centre(g);
  int total = 0;
  total += check_view(g, ortho(c, {0, 0, -1}, 30, 16, {0, 1, 0}), 32, 32, 7.3);
  total += check_view(g, ortho(c, {1, 0, 0}, 30, 16, {0, 0, 1}), 32, 32, 6.1);
  // Enough hits that the comparison means something.
  EXPECT_GT(total, 400);
}

TEST(LinearField, ObliqueViews) {
  int total = 0;
  const Grid g = linear_grid(12, 10, 9, Mat4::identity());
  const Vec3 c = centre(g);
  for (const Vec3& from : {Vec3{1, 2, -3}, Vec3{-0.3, 0.9, 0.4}, Vec3{2, -1, 1}}) {
    total += check_view(g, ortho(c, from, 40, 20, {0.2, 1, 0.1}), 31, 27, f_centre(g) + 0.3);
    total += check_view(g, persp(c, c + from * 12, 60, {0.2, 1, 0.1}), 31, 27, f_centre(g) + 0.3);
  }
  // Enough hits that the comparison means something.
  EXPECT_GT(total, 400);
}

TEST(LinearField, AnisotropicSpacing) {
  const Grid g = linear_grid(10, 12, 7, scale_translate(0.7, 0.45, 2.5, {-3, 5, 11}));
  const Vec3 c = centre(g);
  int total = 0;
  total += check_view(g, ortho(c, {0.4, -1, 0.7}, 50, 20, {0, 0, 1}), 32, 32, f_centre(g) - 0.4);
  total += check_view(g, persp(c, c + Vec3{10, -14, 9}, 50, {0, 0, 1}), 32, 32, f_centre(g) - 0.4);
  // Enough hits that the comparison means something.
  EXPECT_GT(total, 400);
}

TEST(LinearField, RotatedAndShearedAffines) {
  int total = 0;
  Mat4 rot = rotation_xyz(0.3, -0.7, 1.1) * scale_translate(0.9, 1.3, 2.0, {0, 0, 0});
  rot(0, 3) = 20;
  rot(1, 3) = -7;
  rot(2, 3) = 3;
  // A gantry tilt: slices shifted along j as k grows.
  Mat4 shear = scale_translate(0.8, 0.8, 1.5, {1, 2, 3});
  shear(1, 2) = 0.6;
  shear(0, 2) = -0.25;
  for (const Mat4& m : {rot, shear}) {
    const Grid g = linear_grid(11, 9, 10, m);
    const Vec3 c = centre(g);
    total += check_view(g, ortho(c, {0.3, 0.5, -1}, 40, 25, {0, 1, 0}), 32, 32, f_centre(g) + 0.2);
    total += check_view(g, persp(c, c + Vec3{-9, 6, -14}, 70, {0, 1, 0}), 32, 32, f_centre(g) + 0.2);
  }
  // Enough hits that the comparison means something.
  EXPECT_GT(total, 400);
}

TEST(LinearField, CameraInsideTheVolume) {
  int total = 0;
  // Virtual endoscopy: rays start at t = 0 inside the box; entering is no hit.
  const Grid g = linear_grid(16, 16, 16, scale_translate(1.1, 0.9, 1.3, {0, 0, 0}));
  const Vec3 eye = g.to_world.transform_point({4.5, 7.2, 3.3});
  for (const Vec3& look : {Vec3{1, 0, 0}, Vec3{0.3, -0.4, 1}, Vec3{-1, -1, -1}}) {
    total += check_view(g, persp(eye + look, eye, 120, {0, 0.1, 1}), 33, 33, 7.0);
    total += check_view(g, persp(eye + look, eye, 120, {0, 0.1, 1}), 33, 33, 5.0);
  }
  // Enough hits that the comparison means something.
  EXPECT_GT(total, 100);
}

}  // namespace
}  // namespace isocast

namespace isocast {
namespace {

// The extremes of the camera and the grid, still against the analytic plane.

TEST(LinearFieldExtremes, OneVoxelOver500Pixels) {
  const Grid g = linear_grid(6, 6, 6, Mat4::identity());
  const Vec3 c{2.5, 2.5, 2.5};
  // height_mm 1 over 500 pixels: one voxel fills the view.
  const int hits = check_view(g, ortho(c, {0.3, -0.2, -1}, 20, 1.0, {0, 1, 0}), 500, 500, f_centre(g) + 0.05);
  EXPECT_GT(hits, 100000);
}

TEST(LinearFieldExtremes, Anisotropy02x02x10) {
  const Grid g = linear_grid(24, 24, 6, scale_translate(0.2, 0.2, 10, {0, 0, 0}));
  const Vec3 c = centre(g);
  int total = 0;
  total += check_view(g, ortho(c, {0.5, 0.2, 1}, 80, 60, {0, 1, 0}), 40, 40, f_centre(g) + 0.3);
  total += check_view(g, ortho(c, {1, 0.1, 0.05}, 80, 60, {0, 0, 1}), 40, 40, f_centre(g) - 0.2);
  total += check_view(g, persp(c, c + Vec3{3, -2, 70}, 40, {0, 1, 0}), 40, 40, f_centre(g) + 0.1);
  EXPECT_GT(total, 100);
}

TEST(LinearFieldExtremes, WorldCoordinatesNear1e5) {
  Mat4 m = rotation_xyz(0.2, 0.1, -0.3) * scale_translate(0.8, 0.8, 1.2, {0, 0, 0});
  m(0, 3) = 1e5;
  m(1, 3) = -1e5;
  m(2, 3) = 0.99e5;
  const Grid g = linear_grid(12, 12, 10, m);
  const Vec3 c = centre(g);
  int total = 0;
  total += check_view(g, ortho(c, {0.2, 0.3, -1}, 40, 16, {0, 1, 0}), 32, 32, f_centre(g) + 0.3);
  total += check_view(g, persp(c, c + Vec3{-12, 5, -20}, 45, {0, 1, 0}), 32, 32, f_centre(g) - 0.3);
  EXPECT_GT(total, 400);
}

TEST(LinearFieldExtremes, Perspective170Degrees) {
  const Grid g = linear_grid(16, 16, 16, Mat4::identity());
  const Vec3 eye{7.3, 8.1, 7.7};
  int total = 0;
  total += check_view(g, persp(eye + Vec3{0.2, 0.1, 1}, eye, 170, {0, 1, 0}), 48, 48, 11.0);
  total += check_view(g, persp(eye - Vec3{0.2, 0.1, 1}, eye, 170, {0, 1, 0}), 48, 48, 6.0);
  // From outside, very close to the box.
  total += check_view(g, persp({7.5, 7.5, 7.5}, {7.5, 7.5, -0.5}, 170, {0, 1, 0}), 48, 48, f_centre(g));
  EXPECT_GT(total, 1500);
}

TEST(LinearFieldExtremes, TwoByTwoByTwo) {
  const Grid g = linear_grid(2, 2, 2, scale_translate(3, 2, 4, {1, 1, 1}));
  const Vec3 c = centre(g);
  int total = 0;
  total += check_view(g, ortho(c, {0.3, 0.4, -1}, 20, 6, {0, 1, 0}), 32, 32, f_centre(g) + 0.1);
  total += check_view(g, persp(c, c + Vec3{-4, 5, 6}, 60, {0, 1, 0}), 32, 32, f_centre(g) - 0.1);
  EXPECT_GT(total, 100);
}

}  // namespace
}  // namespace isocast
