// Virtual endoscopy (Bosma 2000, ch. 9.2): a perspective camera inside the
// colon phantom's lumen, fov up to 179 degrees, lit by a point light at the
// eye, through the deferred pipeline (LayerRenderer + Compositor). Depths
// against the phantom's closed-form wall, brightness against the point
// light's Phong closed form, and the camera's rays at the extreme fov.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <memory>
#include <numbers>

#include "render/composite.h"
#include "render/layers.h"
#include "samples/phantoms.h"

namespace isocast {
namespace {

using phantom::kColon;

constexpr int kPx = 65;       // odd: the central pixel's ray is the view axis
constexpr double kEps = 1e-3;  // mm, the bisection bound (eq. 7.5)
constexpr double kInfinity = std::numeric_limits<double>::infinity();
// On leg A's axis, 30 mm above its blind end, looking down the leg: the
// folds start 36 mm from the end, so the view ahead is a plain cylinder
// closed by a hemisphere.
const Vec3 kEye{-kColon.leg_x, 0, kColon.end_z + 30};

const Grid& colon() {
  static const Grid g = Grid::from_volume(make_phantom("colon"));
  return g;
}

Scene endoscope(double fov_deg, const Vec3& eye = kEye, const Vec3& look = {-kColon.leg_x, 0, kColon.end_z}) {
  Scene s;
  s.width = s.height = kPx;
  s.camera.projection = Projection::Perspective;
  s.camera.position = eye;
  s.camera.look_at = look;
  s.camera.up = {1, 0, 0};
  s.camera.fov_deg = fov_deg;
  Tissue wall;
  wall.iso = static_cast<float>(kColon.iso());
  wall.color = {1, 1, 1};
  wall.shading = {0.1, 0.8, 0, 1};  // I = A + D (N.L): no highlight
  s.tissues = {wall};
  s.traversal.accuracy.epsilon_mm = kEps;
  s.light.type = LightType::PointAtEye;
  return s;
}

// The first t where the closed-form wall distance changes sign along the
// ray (sphere tracing, then bisection to 1e-9 mm): the wall as defined,
// before sampling. d is at most 1.5-Lipschitz (|r'(s)| <= 0.5, s stretched
// by at most 1.7 inside the bend). *graze: the smallest local minimum of
// -d on the way, how close the ray passes the wall before it hits, or (if
// smaller) the largest d in the 3 mm after the hit, how deep a ray that
// clips a fold's tip goes into it.
double wall_depth(const Ray& r, double* graze = nullptr) {
  double t = 0, prev = kInfinity, prev2 = kInfinity, closest = kInfinity;
  for (double gap; (gap = -phantom::colon_wall_distance(r.origin + t * r.dir)) > 0 && t < 1000;) {
    if (prev < prev2 && prev < gap) closest = std::min(closest, prev);
    prev2 = prev;
    prev = gap;
    t += std::max(gap / 1.5, 1e-3);
  }
  double lo = std::max(0.0, t - 1e-3), hi = t;
  while (hi - lo > 1e-9) {
    const double mid = 0.5 * (lo + hi);
    (phantom::colon_wall_distance(r.origin + mid * r.dir) < 0 ? lo : hi) = mid;
  }
  if (graze) {
    double inside = 0;
    for (double u = hi; u < hi + 3; u += 0.05)
      inside = std::max(inside, phantom::colon_wall_distance(r.origin + u * r.dir));
    *graze = std::min(closest, inside);
  }
  return 0.5 * (lo + hi);
}

// The gradient of the wall distance, unit (central differences of the closed
// form): it points out of the lumen, so the viewer-facing normal is minus it
// and the cosine of incidence is dot(it, ray direction).
Vec3 wall_normal(const Vec3& p) {
  const double h = 1e-5;
  Vec3 g;
  for (int a = 0; a < 3; ++a) {
    Vec3 e;
    e[a] = h;
    g[a] = (phantom::colon_wall_distance(p + e) - phantom::colon_wall_distance(p - e)) / (2 * h);
  }
  return normalize(g);
}

// How far the sampled iso-surface may lie from the wall, along its normal:
// trilinear interpolation errs by at most h^2/8 per axis times the second
// derivative of f = dHU Phi(d / sigma) (|Phi''| <= phi(1) / sigma^2 across
// the wall, plus phi(0) / sigma times the wall's curvature along it),
// divided by the slope dHU phi(0) / sigma at the wall; plus rounding to
// whole HU (0.5 HU over that slope).
double surface_bound_mm(double curvature) {
  const double s = kColon.psf_sigma, h = 1, dhu = kColon.soft - kColon.air;
  const double phi0 = 1 / std::sqrt(2 * std::numbers::pi), phi1 = phi0 * std::exp(-0.5);
  const double f2 = dhu * (phi1 / (s * s) + phi0 / s * curvature);
  const double slope = dhu * phi0 / s;
  return 3 * h * h / 8 * f2 / slope + 0.5 / slope;
}
// The plain tube's curvature (the cylinder; the hemisphere is 1 / r) and,
// where folds are seen, a fold crest's: r''(s) = fold_depth / fold_sigma^2.
double tube_curvature() { return 1 / (kColon.radius - std::sqrt(3.0)); }
double fold_curvature() { return kColon.fold_depth / (kColon.fold_sigma * kColon.fold_sigma); }

struct View {
  std::unique_ptr<LayerRenderer> renderer;
  LayerFrame frame;
  Image8 image;
};

View render(const Scene& s) {
  View v{std::make_unique<LayerRenderer>(colon(), s), {}, {}};
  v.frame = v.renderer->render();
  v.image = Compositor().composite(v.frame, s);
  return v;
}

TEST(ColonPhantom, WallIsTheMidLevelAndTheBlindEndIsSymmetric) {
  const Grid& g = colon();
  const Vec3 o{kColon.origin[0], kColon.origin[1], kColon.origin[2]};
  auto sample = [&](const Vec3& p) { return g.at(int(p.x - o.x), int(p.y - o.y), int(p.z - o.z)); };
  // Lumen centre air, far tissue soft.
  EXPECT_EQ(sample(kEye), kColon.air);
  EXPECT_EQ(sample({0, 0, -80}), kColon.soft);
  // The wall below leg A's end at z = end - r = -76.5: the two samples
  // either side sit at d = -0.5 and +0.5 and are symmetric about the iso.
  const double below = kColon.end_z - kColon.radius;
  const float in = sample({-kColon.leg_x, 0, below + 0.5}), out = sample({-kColon.leg_x, 0, below - 0.5});
  EXPECT_EQ(in, std::nearbyint(kColon.air + (kColon.soft - kColon.air) * phantom::normal_cdf(-0.5 / kColon.psf_sigma)));
  EXPECT_EQ(0.5 * (in + out), kColon.iso());
  // A fold: the radius dips by fold_depth at its crest (neighbours 18 mm
  // = 7.2 sigma away add < 1e-10), not at all next to a blind end.
  EXPECT_NEAR(phantom::colon_radius(kColon.fold_margin), kColon.radius - kColon.fold_depth, 1e-9);
  EXPECT_EQ(phantom::colon_radius(0), kColon.radius);
  EXPECT_NEAR(phantom::colon_wall_distance({-kColon.leg_x + kColon.radius, 0, -50}), 0, 1e-12);
  // The bend's top, s = 80 + 40 pi / 2: between folds at 36 + 18 k.
  const double top_s = kColon.bend_z - kColon.end_z + kColon.leg_x * std::numbers::pi / 2;
  EXPECT_NEAR(phantom::colon_wall_distance({0, 0, kColon.bend_z + kColon.leg_x + phantom::colon_radius(top_s)}), 0,
              1e-12);
}

// fov 170: every pixel sees the wall (a closed tube), the central pixel at
// the blind end's exact depth, every pixel at the closed-form wall's depth.
TEST(Endoscopy, EveryPixelHitsTheWallAtTheClosedFormDepth) {
  const Scene s = endoscope(170);
  const View v = render(s);
  const LayerBuffers& b = v.frame.tissues[0];
  const Camera& cam = v.renderer->camera();
  const double surface = surface_bound_mm(tube_curvature());
  EXPECT_LT(surface, 0.25);  // the bound is meaningful: a quarter voxel
  double worst = 0;
  for (int y = 0; y < kPx; ++y)
    for (int x = 0; x < kPx; ++x) {
      const std::size_t p = static_cast<std::size_t>(y) * kPx + x;
      ASSERT_EQ(b.count[p], 1) << x << " " << y;
      ASSERT_EQ(v.image.pixels[4 * p + 3], 255) << x << " " << y;  // opaque: no background
      const Ray r = cam.ray(x, y);
      const double expect = wall_depth(r);
      // Along the ray the normal offset grows by 1 / cos(incidence).
      const double incidence = dot(wall_normal(r.origin + expect * r.dir), r.dir);
      ASSERT_GT(incidence, 0.3) << x << " " << y;
      const double err = std::abs(b.depth[p] - expect);
      worst = std::max(worst, err * incidence);
      ASSERT_LE(err, kEps + surface / incidence) << x << " " << y;
    }
  // The central ray runs along a grid line (x = -40, y = 0 are samples)
  // where trilinear is linear between samples symmetric about the iso: the
  // wall at z = -76.5 is found to within epsilon (plus float rounding).
  const double centre = b.depth[(kPx / 2) * kPx + kPx / 2];
  EXPECT_NEAR(centre, kEye.z - (kColon.end_z - kColon.radius), kEps + 1e-5);
  EXPECT_GT(worst, 0);  // sampled, not exact, off the axis
}

// A point light at the eye: L = O = -ray, so I = A + D (N.L) with N.L the
// cosine of incidence. On the plain cylinder ahead, N.L = r / depth (the
// ray meets the wall at depth r / sin(alpha)): brightness falls with depth.
TEST(Endoscopy, PointLightBrightnessFollowsIncidence) {
  const Scene s = endoscope(170);
  const View v = render(s);
  const Camera& cam = v.renderer->camera();
  const Shading& sh = s.tissues[0].shading;
  // The normal from the central-difference gradient turns by at most
  // ~0.03 rad from the wall's on this Gaussian edge (sigma = 1.5 h), plus
  // the shading table and 8-bit rounding.
  const double tol = 255 * sh.diffuse * 0.03 + 1;
  double near_grey = 0, far_grey = 256, near_depth = kInfinity, far_depth = 0;
  int on_cylinder = 0;
  for (int y = 0; y < kPx; ++y)
    for (int x = 0; x < kPx; ++x) {
      const std::size_t p = static_cast<std::size_t>(y) * kPx + x;
      const Ray r = cam.ray(x, y);
      const double depth = v.frame.tissues[0].depth[p];
      const Vec3 hit = r.origin + depth * r.dir;
      const double grey = v.image.pixels[4 * p];
      const double ndotl = dot(wall_normal(hit), r.dir);
      ASSERT_NEAR(grey, 255 * (sh.ambient + sh.diffuse * ndotl), tol) << x << " " << y;
      // The plain cylinder: past the blind end's hemisphere, short of the
      // first fold's tail (at 22 mm from the end, 14 mm = 5.6 sigma before
      // its crest, the dip is below 1e-6 mm).
      if (hit.z < kColon.end_z + 1 || hit.z > kColon.end_z + 22) continue;
      ++on_cylinder;
      ASSERT_NEAR(ndotl, kColon.radius / depth, 0.01) << x << " " << y;
      if (depth < near_depth) near_depth = depth, near_grey = grey;
      if (depth > far_depth) far_depth = depth, far_grey = grey;
    }
  EXPECT_GE(on_cylinder, 40);
  // Farther is darker, by what the closed form predicts: D r (1/near - 1/far).
  EXPECT_NEAR(near_grey - far_grey, 255 * sh.diffuse * kColon.radius * (1 / near_depth - 1 / far_depth), 2 * tol);
  EXPECT_GT(near_grey - far_grey, 2 * tol);
}

// Numerical stability at the extreme: rays stay finite, unit and forward
// up to 179 degrees; the edge rays make exactly half the fov with the axis,
// and inside the tube every pixel still hits the wall.
TEST(Endoscopy, WideFieldOfViewStaysFinite) {
  for (double fov : {170.0, 175.0, 179.0}) {
    const Camera cam(endoscope(fov).camera, kPx, kPx);
    for (int y = 0; y <= kPx; y += 8)
      for (int x = 0; x <= kPx; x += 8) {
        const Ray r = cam.ray_at(x, y);
        ASSERT_TRUE(std::isfinite(r.dir.x) && std::isfinite(r.dir.y) && std::isfinite(r.dir.z)) << fov;
        ASSERT_NEAR(length(r.dir), 1, 1e-12);
        ASSERT_GT(dot(r.dir, cam.forward()), 0) << fov;
      }
    const double edge = std::acos(dot(cam.ray_at(kPx / 2.0, 0).dir, cam.forward()));
    EXPECT_NEAR(edge * 360 / std::numbers::pi, fov, 1e-9) << fov;
  }
  const View v = render(endoscope(179));
  for (std::size_t p = 0; p < v.frame.pixels(); ++p) ASSERT_EQ(v.frame.tissues[0].count[p], 1) << p;
}

// In the bend, looking both ways along the lumen (fig. 9.6): the folds are
// seen, every pixel hits, and the depth matches the closed form.
TEST(Endoscopy, BendViewSeesFoldsAtTheClosedFormDepth) {
  const double top = kColon.bend_z + kColon.leg_x;
  Scene s = endoscope(120, {0, 0, top}, {-kColon.leg_x, 0, kColon.bend_z});
  s.camera.up = {0, 1, 0};
  const View v = render(s);
  const Camera& cam = v.renderer->camera();
  const double surface = surface_bound_mm(std::max(tube_curvature(), fold_curvature()));
  int on_fold = 0;
  for (int y = 0; y < kPx; y += 4)
    for (int x = 0; x < kPx; x += 4) {
      const std::size_t p = static_cast<std::size_t>(y) * kPx + x;
      ASSERT_EQ(v.frame.tissues[0].count[p], 1);
      const Ray r = cam.ray(x, y);
      double graze;
      const double expect = wall_depth(r, &graze);
      const double incidence = dot(wall_normal(r.origin + expect * r.dir), r.dir);
      // Grazing: the bound grows without limit; a ray passing a fold closer
      // than the bound may hit it in the sampled field.
      if (incidence < 0.3 || graze < surface) continue;
      EXPECT_LE(std::abs(v.frame.tissues[0].depth[p] - expect), kEps + surface / incidence)
          << x << " " << y << " depth " << v.frame.tissues[0].depth[p] << " expected " << expect << " graze " << graze;
      const Vec3 hit = r.origin + expect * r.dir;
      on_fold += hit.z > kColon.bend_z && std::hypot(std::hypot(hit.x, hit.z - kColon.bend_z) - kColon.leg_x, hit.y) <
                                               kColon.radius - 1;
    }
  EXPECT_GT(on_fold, 0);  // some rays end on a fold, inside the plain radius
}

}  // namespace
}  // namespace isocast
