// Measurement through the service: a blurred ball of known radius written
// as an oblique, anisotropic DICOM series into a temporary data folder,
// loaded over HTTP, rendered, and its depth EXR and hover point (GET
// .../depth?x=&y=) compared with the closed-form surface.
//
// The bound, derived from the geometry:
// - The field is f(p) = A g(|p - c|), g = phantom::blurred_ball (closed
//   form), sampled exactly and rounded to int16 (error <= 0.5 HU).
// - Trilinear interpolation of a C2 function errs by at most
//   sum_a |c_a|^2 / 8 * max |d2f / du_a^2| over the cell (|c_a| the
//   affine's column lengths, u_a their directions); for a radial field
//   the second derivative along any unit direction is at most
//   A max(|g''(r)|, |g'(r)| / r). So |F - f| <= delta near the surface.
// - Where F = iso, f lies in [iso - delta, iso + delta]: the hit lies in
//   the shell r_lo <= |p - c| <= r_hi with A g(r_lo) = iso + delta and
//   A g(r_hi) = iso - delta (g decreases there), and as the first hit
//   between the ray's entries into the spheres r_hi and r_lo.
// - The renderer then places it within the scene's epsilon_mm of that
//   crossing (Bosma 2000 eq. 7.5: bisection to a bracket of epsilon), and
//   the depth is stored as float32.
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>

#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"
#include "tests/render/helpers.h"
#include "tests/safety/service.h"

namespace isocast::safety {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

constexpr double kA = 1000, kIsoHu = 500, kRadius = 12, kSigma = 1.5;  // HU, mm
const Vec3 kCentre{3.2, -5.1, 7.3};
constexpr double kEpsilonMm = 0.01;

double g(double r) { return phantom::blurred_ball(r, kRadius, kSigma); }

// r in [lo, hi] with A g(r) = level (g decreasing on [lo, hi]).
double radius_at(double level, double lo, double hi) {
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    (kA * g(mid) > level ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

// The first t >= 0 where the ray enters the sphere of radius r about the
// ball's centre; nullopt when it misses (or only grazes) it.
std::optional<double> enter_sphere(const Ray& ray, double r) {
  const Vec3 o = ray.origin - kCentre;
  const double b = dot(o, ray.dir), disc = b * b - (dot(o, o) - r * r);
  if (!(disc > 0)) return std::nullopt;
  return -b - std::sqrt(disc);
}

Mat4 oblique_grid(std::array<std::int64_t, 3> dims) {
  // Columns 0.8, 0.8, 1.5 mm turned 20 degrees about (1, 1, 0) (rows and
  // columns stay orthogonal, as DICOM needs); the grid's centre sits 0.3 mm
  // off the ball's, so no symmetry hides an axis error.
  const Vec3 a = normalize(Vec3{1, 1, 0});
  const double t = 20 * M_PI / 180;
  auto rot = [&](const Vec3& v) {
    return v * std::cos(t) + cross(a, v) * std::sin(t) + a * (dot(a, v) * (1 - std::cos(t)));
  };
  const Vec3 c0 = rot({0.8, 0, 0}), c1 = rot({0, 0.8, 0}), c2 = rot({0, 0, 1.5});
  const Vec3 mid = c0 * ((dims[0] - 1) / 2.0) + c1 * ((dims[1] - 1) / 2.0) + c2 * ((dims[2] - 1) / 2.0);
  return Mat4::from_columns(c0, c1, c2, kCentre + Vec3{0.3, -0.2, 0.1} - mid);
}

Volume ball_volume(std::array<std::int64_t, 3> dims, const Mat4& m) {
  std::vector<std::int16_t> s(static_cast<std::size_t>(dims[0] * dims[1] * dims[2]));
  for (std::int64_t k = 0; k < dims[2]; ++k)
    for (std::int64_t j = 0; j < dims[1]; ++j)
      for (std::int64_t i = 0; i < dims[0]; ++i) {
        const double r = length(m.transform_point({double(i), double(j), double(k)}) - kCentre);
        s[i + dims[0] * (j + dims[1] * k)] = static_cast<std::int16_t>(std::lround(kA * g(r)));
      }
  Volume v = Volume::from_int16(dims, std::move(s), m);
  v.modality = "CT";
  return v;
}

// delta: the bound on |F - f| over the cells near the surface (see top).
double reconstruction_bound(const Mat4& m, double r_lo, double r_hi) {
  double sum_h2 = 0;
  for (int c = 0; c < 3; ++c) sum_h2 += dot(m.column(c), m.column(c));
  const double reach = std::sqrt(sum_h2);  // a cell's diagonal: its corners lie this close
  double curvature = 0;
  const double step = 1e-3;
  for (double r = r_lo - reach; r <= r_hi + reach; r += 0.01) {
    const double d1 = (g(r + step) - g(r - step)) / (2 * step);
    const double d2 = (g(r + step) - 2 * g(r) + g(r - step)) / (step * step);
    curvature = std::max({curvature, std::abs(d2), std::abs(d1) / r});
  }
  return sum_h2 / 8 * kA * curvature + 0.5;  // + int16 rounding
}

TEST(Measurement, DepthAndHoverPointOfADicomBallOverHttpWithinTheBound) {
  const fs::path data = testing::scratch_dir("data");
  const std::array<std::int64_t, 3> dims{46, 46, 26};
  const Mat4 m = oblique_grid(dims);
  write_dicom_series(ball_volume(dims, m), data / "ball");

  // The bound: delta from the cells around the iso level's radius, then
  // the shell it allows (the shell lies well inside the band delta used).
  const double r_iso = radius_at(kIsoHu, kRadius - 3 * kSigma, kRadius + 3 * kSigma);
  const double delta = reconstruction_bound(m, r_iso - 1, r_iso + 1);
  const double r_lo = radius_at(kIsoHu + delta, kRadius - 3 * kSigma, kRadius + 3 * kSigma);
  const double r_hi = radius_at(kIsoHu - delta, kRadius - 3 * kSigma, kRadius + 3 * kSigma);
  ASSERT_GT(r_lo, r_iso - 1);
  ASSERT_LT(r_hi, r_iso + 1);
  // A bound that says something: the shell is well under a voxel thick.
  EXPECT_LT(r_hi - r_lo, 0.5);

  TestService service(data);
  const std::string id = service.load("ball");
  ASSERT_FALSE(id.empty());
  const int w = 48, h = 40;
  CameraSpec cam;
  cam.projection = Projection::Orthographic;
  cam.look_at = kCentre;
  cam.position = kCentre + normalize(Vec3{0.4, -1, 0.3}) * 120;
  cam.up = {0, 0, 1};
  cam.height_mm = 32;
  const json scene = {{"volume", id},
                      {"width", w},
                      {"height", h},
                      {"camera",
                       {{"projection", "orthographic"},
                        {"position", {cam.position.x, cam.position.y, cam.position.z}},
                        {"look_at", {cam.look_at.x, cam.look_at.y, cam.look_at.z}},
                        {"up", {cam.up.x, cam.up.y, cam.up.z}},
                        {"height_mm", cam.height_mm}}},
                      {"filter", "trilinear"},
                      {"accuracy", {{"epsilon_mm", kEpsilonMm}}},
                      {"tissues", {{{"iso", kIsoHu}}}}};
  const auto r = service.post("/v1/renders", scene);
  ASSERT_TRUE(r && r->status == 200) << (r ? r->body : "no answer");
  const std::string render = r->get_header_value("X-Render-Id");
  int ew = 0, eh = 0;
  const std::vector<float> depth = service.exr(service.get("/v1/renders/" + render + "/depth.exr"), &ew, &eh);
  ASSERT_EQ(ew, w);
  ASSERT_EQ(eh, h);

  int checked = 0, hover_checked = 0;
  double worst = 0;
  for (int py = 0; py < h; ++py)
    for (int px = 0; px < w; ++px) {
      const Ray ray = test::conventions_ray(cam, px, py, w, h);
      const float d = depth[static_cast<std::size_t>(py) * w + px];
      const auto outer = enter_sphere(ray, r_hi), inner = enter_sphere(ray, r_lo);
      if (!outer) {  // misses even the outer sphere: no hit
        EXPECT_EQ(d, std::numeric_limits<float>::infinity()) << px << "," << py;
        continue;
      }
      if (!inner) continue;  // grazes the shell: either answer is allowed
      const double slack = kEpsilonMm + 1e-6 * *inner;  // epsilon + float32 depth
      EXPECT_GE(d, *outer - slack) << px << "," << py;
      EXPECT_LE(d, *inner + slack) << px << "," << py;
      const double r_ideal = *enter_sphere(ray, r_iso);
      worst = std::max(worst, std::abs(d - r_ideal));
      ++checked;
      // The hover point of every 7th pixel: the same depth, and a point in
      // the shell.
      if ((px + py * w) % 7 != 0) continue;
      const json p = service.get_json("/v1/renders/" + render + "/depth?x=" + std::to_string(px) +
                                      "&y=" + std::to_string(py));
      ASSERT_TRUE(p["depth_mm"].is_number()) << p.dump();
      EXPECT_EQ(static_cast<float>(p["depth_mm"].get<double>()), d) << px << "," << py;
      const Vec3 q{p["point"][0].get<double>(), p["point"][1].get<double>(), p["point"][2].get<double>()};
      const double rq = length(q - kCentre);
      EXPECT_GE(rq, r_lo - slack) << px << "," << py;
      EXPECT_LE(rq, r_hi + slack) << px << "," << py;
      ++hover_checked;
    }
  // The ball (radius 12 mm, 0.8 mm pixels) covers some 700 pixels.
  EXPECT_GT(checked, 600);
  EXPECT_GT(hover_checked, 80);
  RecordProperty("worst_depth_error_vs_iso_radius_mm", std::to_string(worst));
  RecordProperty("bound_shell_mm", std::to_string(r_hi - r_lo));
}

}  // namespace
}  // namespace isocast::safety
