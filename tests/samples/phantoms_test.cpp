// The phantom library: each phantom's defining values, checked against
// closed forms and integrals computed here independently.
#include "samples/phantoms.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numeric>
#include <stdexcept>

namespace isocast {
namespace {

constexpr double kPi = 3.14159265358979323846;

double phi(double t) { return std::exp(-0.5 * t * t) / std::sqrt(2 * kPi); }
double upper_tail(double t) { return 0.5 * std::erfc(t / std::sqrt(2.0)); }  // Q(t)
// Mass of a unit step's Gaussian tail beyond distance d: sigma * (phi(t) - t Q(t)).
double tail_mass(double d, double sigma) {
  const double t = d / sigma;
  return sigma * (phi(t) - t * upper_tail(t));
}

TEST(Phantoms, ListHasEveryDocumentedNameInOrder) {
  const std::vector<std::string> expected = {"voxel", "cube", "cone", "sphere", "head",
                                             "head-tilted", "colon"};
  std::vector<std::string> names;
  for (const auto& p : phantom_list()) {
    names.push_back(p.name);
    EXPECT_FALSE(p.description.empty()) << p.name;
  }
  EXPECT_EQ(names, expected);
}

TEST(Phantoms, UnknownNameIsRejectedByName) {
  try {
    make_phantom("skull");
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'skull'"), std::string::npos) << e.what();
  }
}

TEST(Phantoms, OptionsThatDoNotApplyAreRefused) {
  PhantomOptions slices;
  slices.slices = 10;
  EXPECT_THROW(make_phantom("head", slices), std::invalid_argument);
  PhantomOptions noise;
  noise.noise_sigma = 5;
  EXPECT_THROW(make_phantom("sphere", noise), std::invalid_argument);
  EXPECT_THROW(make_phantom("cone", noise), std::invalid_argument);
}

TEST(Phantoms, Voxel) {
  const Volume v = make_phantom("voxel");
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{3, 3, 3}));
  EXPECT_EQ(v.type(), SampleType::Int16);
  EXPECT_EQ(v.affine, Mat4::identity());
  for (int k = 0; k < 3; ++k)
    for (int j = 0; j < 3; ++j)
      for (int i = 0; i < 3; ++i)
        EXPECT_EQ(v.value(i, j, k), (i == 1 && j == 1 && k == 1) ? 1.f : 0.f) << i << j << k;
}

TEST(Phantoms, CubeIsBosmaFigure85) {
  const Volume v = make_phantom("cube");
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{2, 2, 2}));
  EXPECT_EQ(v.type(), SampleType::Int16);
  EXPECT_EQ(v.affine, Mat4::identity());
  // (i, j, k) -> value, as listed in the thesis.
  EXPECT_EQ(v.value(0, 0, 0), 3);
  EXPECT_EQ(v.value(0, 0, 1), 6);
  EXPECT_EQ(v.value(0, 1, 0), 4);
  EXPECT_EQ(v.value(0, 1, 1), 10);
  EXPECT_EQ(v.value(1, 0, 0), 5);
  EXPECT_EQ(v.value(1, 0, 1), 7);
  EXPECT_EQ(v.value(1, 1, 0), 7);
  EXPECT_EQ(v.value(1, 1, 1), 2);
}

// ---- cone ------------------------------------------------------------------

bool in_cone_object_on_axis(double z) {
  const auto& c = phantom::kCone;
  if (z < c.base_k || z > c.apex_k) return false;
  for (int s = 0; s < 3; ++s)
    if (std::abs(z - c.slit_centre[s]) < c.slit_width[s] / 2) return false;
  return true;
}

// The blurred cone on its axis, by direct integration: the (i, j) blur of a
// disc of radius R at its centre is 1 - exp(-R^2 / 2 s^2) (Rayleigh), the
// k blur a midpoint quadrature of the axis indicator.
double cone_axis_reference(double z) {
  const auto& c = phantom::kCone;
  const double s = c.psf_sigma, h = 2e-4;
  double total = 0;
  for (double zp = z - 9 * s + h / 2; zp < z + 9 * s; zp += h) {
    if (!in_cone_object_on_axis(zp)) continue;
    const double r = c.base_radius * (c.apex_k - zp) / (c.apex_k - c.base_k);
    total += phi((z - zp) / s) / s * (1 - std::exp(-r * r / (2 * s * s))) * h;
  }
  return total;
}

// Upper bound of the axis profile's loss to the cone's thinning at z: the
// k blur of exp(-R(z')^2 / 2 s^2) over the cone's extent.
double cone_thinning(double z) {
  const auto& c = phantom::kCone;
  const double s = c.psf_sigma, h = 1e-3;
  double total = 0;
  for (double zp = c.base_k + h / 2; zp < c.apex_k; zp += h) {
    const double r = c.base_radius * (c.apex_k - zp) / (c.apex_k - c.base_k);
    total += phi((z - zp) / s) / s * std::exp(-r * r / (2 * s * s)) * h;
  }
  return total;
}

class Cone : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { cone_ = new Volume(make_phantom("cone")); }
  static void TearDownTestSuite() { delete cone_; }
  static const Volume& cone() { return *cone_; }
  static inline Volume* cone_ = nullptr;
};

TEST_F(Cone, GridAndRange) {
  EXPECT_EQ(cone().dims, (std::array<std::int64_t, 3>{32, 32, 32}));
  EXPECT_EQ(cone().type(), SampleType::Float32);
  EXPECT_EQ(cone().affine, Mat4::identity());
  const auto [lo, hi] = cone().range();
  EXPECT_GE(lo, 0.f);
  EXPECT_LE(hi, 1.f);
  // On the axis between slits 1 (13.5 - 12.5) and 2 (18.75 - 19.25) the
  // value is 1 less the two slits' blurred masses.
  const double dips = upper_tail(2.5) - upper_tail(3.5) + upper_tail(2.75) - upper_tail(3.25);
  EXPECT_NEAR(cone().value(16, 16, 16), 1.0 - dips, 1e-4);
  // The cone (i, j within 16 +- 12) is 4 sigma from faces 0 and 3 sigma
  // from faces 31: at most a plane edge's tail there.
  for (int k = 0; k < 32; ++k)
    for (int t = 0; t < 32; ++t) {
      EXPECT_LT(cone().value(0, t, k), upper_tail(4)) << t << " " << k;
      EXPECT_LT(cone().value(31, t, k), upper_tail(3)) << t << " " << k;
      EXPECT_LT(cone().value(t, 0, k), upper_tail(4)) << t << " " << k;
      EXPECT_LT(cone().value(t, 31, k), upper_tail(3)) << t << " " << k;
    }
}

TEST_F(Cone, AxisProfileMatchesTheBlurredObject) {
  // Quadrature of the reference: h^2-accurate, well below 1e-5.
  for (int k = 0; k < 32; ++k)
    EXPECT_NEAR(cone().value(16, 16, k), cone_axis_reference(k), 1e-4) << "k " << k;
}

TEST_F(Cone, IsSymmetricAboutItsAxis) {
  for (int k = 0; k < 32; k += 3)
    for (int a = 0; a < 14; ++a)
      for (int b = 0; b < 14; ++b) {
        const float v = cone().value(16 + a, 16 + b, k);
        EXPECT_NEAR(cone().value(16 - a, 16 + b, k), v, 1e-6);
        EXPECT_NEAR(cone().value(16 + a, 16 - b, k), v, 1e-6);
        EXPECT_NEAR(cone().value(16 + b, 16 + a, k), v, 1e-6);
      }
}

TEST_F(Cone, SlitWidthsFromTheDipArea) {
  // A slit of width w removes w of mass from the axis profile (a blur keeps
  // mass): sum over the samples of a window of (1 - F) is w, up to the tail
  // masses of the edges crossing the window's ends and the thinning of the
  // cone (1 - exp(-R^2/2s^2) < 1) inside the window.
  const auto& c = phantom::kCone;
  const double s = c.psf_sigma;
  std::vector<double> edges = {c.base_k};
  for (int i = 0; i < 3; ++i) {
    edges.push_back(c.slit_centre[i] - c.slit_width[i] / 2);
    edges.push_back(c.slit_centre[i] + c.slit_width[i] / 2);
  }
  const int windows[3][2] = {{4, 10}, {11, 15}, {17, 21}};  // sample ranges, inclusive
  for (int i = 0; i < 3; ++i) {
    const double lo = windows[i][0] - 0.5, hi = windows[i][1] + 0.5;
    double measured = 0, bound = 0;
    for (int k = windows[i][0]; k <= windows[i][1]; ++k) {
      measured += 1.0 - cone().value(16, 16, k);
      bound += cone_thinning(k) + 1e-4;  // thinning, quadrature of the phantom
    }
    for (double e : edges) bound += tail_mass(std::min(std::abs(e - lo), std::abs(e - hi)), s);
    EXPECT_NEAR(measured, c.slit_width[i], bound) << "slit " << i;
    EXPECT_LT(bound, 0.25 * c.slit_width[i]) << "the test's bound is too loose";
  }
}

// ---- sphere ----------------------------------------------------------------

TEST(BlurredBall, ClosedFormMatchesRadialIntegral) {
  const double R = 50, s = 1.5;
  for (double r : {40.0, 46.0, 48.5, 49.5, 50.0, 50.5, 52.0, 55.0}) {
    // Integrate the whole density (0 .. R) for the reference.
    const int n = 200000;
    double total = 0;
    for (int i = 0; i < n; ++i) {
      const double p = (i + 0.5) * R / n;
      total += (p / r) / s * (phi((p - r) / s) - phi((p + r) / s)) * R / n;
    }
    EXPECT_NEAR(phantom::blurred_ball(r, R, s), total, 1e-7) << r;
  }
  EXPECT_NEAR(phantom::blurred_ball(0, R, s), 1.0, 1e-12);
  EXPECT_NEAR(phantom::blurred_ball(1e-12, 1, 1), phantom::blurred_ball(1e-3, 1, 1), 1e-6);
}

class Sphere : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { sphere_ = new Volume(make_phantom("sphere")); }
  static void TearDownTestSuite() { delete sphere_; }
  static const Volume& sphere() { return *sphere_; }
  static inline Volume* sphere_ = nullptr;
};

TEST_F(Sphere, GridAffineAndValues) {
  const Volume& v = sphere();
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{512, 512, 64}));
  EXPECT_EQ(v.type(), SampleType::Int16);
  EXPECT_EQ(v.modality, "CT");
  const Mat4 m = Mat4::from_columns({0.7, 0, 0}, {0, 0.7, 0}, {0, 0, 2.5}, {-179.2, -179.2, -80});
  EXPECT_EQ(v.affine.max_abs_diff(m), 0.0) << v.affine.to_string();
  EXPECT_EQ(v.affine.transform_point({256, 256, 32}), (Vec3{0, 0, 0}));
  // Every sample of a few rows against the closed form, rounded.
  const auto& s = phantom::kSphere;
  for (int k : {0, 20, 32, 45, 63})
    for (int j : {256, 300, 330})
      for (int i = 0; i < 512; ++i) {
        const double r = length(v.affine.transform_point({double(i), double(j), double(k)}));
        const double f = phantom::blurred_ball(r, s.radius, s.psf_sigma);
        ASSERT_NEAR(v.value(i, j, k), 1000 * f, 0.5 + 1e-6) << i << " " << j << " " << k;
      }
  EXPECT_EQ(v.range(), (std::pair<float, float>{0, 1000}));
}

// The position along a row of samples (spacing h, first at 0) where the
// values first fall through `level`, by linear interpolation.
double falling_crossing(const std::vector<double>& f, double h, double level) {
  for (std::size_t n = 1; n < f.size(); ++n)
    if (f[n - 1] >= level && f[n] < level) return h * ((n - 1) + (f[n - 1] - level) / (f[n - 1] - f[n]));
  return -1;
}

// Error bound of a linearly interpolated crossing of a step of height
// `jump` blurred by sigma, sampled at h, samples rounded to +-q, the level
// at t0 sigma from the edge: the value error h^2/8 max|F''| (max|F''| =
// jump phi(1)/sigma^2) plus q, over the smallest slope within h of the
// crossing, jump phi(|t0| + h/sigma)/sigma.
double crossing_bound(double h, double sigma, double jump, double q, double t0 = 0) {
  return (h * h / 8 * jump * phi(1) / (sigma * sigma) + q) /
         (jump * phi(std::abs(t0) + h / sigma) / sigma);
}

TEST_F(Sphere, RadiusAtTheFiftyPercentLevel) {
  const Volume& v = sphere();
  const auto& s = phantom::kSphere;
  // Curvature moves the 50 % level sigma^2 / R inside the radius.
  const double expected = s.radius - s.psf_sigma * s.psf_sigma / s.radius;
  // Along +i, -i, +j, -j (0.7 mm) and +k, -k (2.5 mm) from the centre voxel.
  const int dirs[6][3] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  for (const auto& d : dirs) {
    std::vector<double> f;
    for (int n = 0;; ++n) {
      const std::int64_t i = 256 + d[0] * n, j = 256 + d[1] * n, k = 32 + d[2] * n;
      if (i < 0 || j < 0 || k < 0 || i >= 512 || j >= 512 || k >= 64) break;
      f.push_back(v.value(i, j, k));
    }
    const double h = d[2] ? s.spacing_k : s.spacing_ij;
    const double r50 = falling_crossing(f, h, 500);
    // Plus the second-order curvature term, (sigma^2/R)^2 / R-scale, tiny.
    const double bound = crossing_bound(h, s.psf_sigma, 1000, 0.5) + 1e-3;
    EXPECT_NEAR(r50, expected, bound) << d[0] << d[1] << d[2];
    EXPECT_LT(std::abs(r50 - s.radius), s.psf_sigma * s.psf_sigma / s.radius + bound);
  }
}

TEST(SphereSlices, ChosenSliceCountAndBadCount) {
  PhantomOptions o;
  o.slices = 9;
  const Volume v = make_phantom("sphere", o);
  EXPECT_EQ(v.dims[2], 9);
  EXPECT_EQ(v.affine.transform_point({256, 256, 4}), (Vec3{0, 0, 0}));
  EXPECT_EQ(v.value(256, 256, 4), 1000);
  o.slices = -3;
  EXPECT_THROW(make_phantom("sphere", o), std::invalid_argument);
}

// ---- head ------------------------------------------------------------------

class Head : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { head_ = new Volume(make_phantom("head")); }
  static void TearDownTestSuite() { delete head_; }
  static const Volume& head() { return *head_; }
  // The sample nearest to a world point (the head's affine is axis-aligned).
  static float at(double x, double y, double z) {
    const Vec3 p = head().affine.inverse_affine().transform_point({x, y, z});
    return head().value(std::lround(p.x), std::lround(p.y), std::lround(p.z));
  }
  static inline Volume* head_ = nullptr;
};

TEST_F(Head, GridAndAffine) {
  const Volume& v = head();
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{256, 256, 113}));
  EXPECT_EQ(v.type(), SampleType::Int16);
  EXPECT_EQ(v.modality, "CT");
  const Mat4 m =
      Mat4::from_columns({0.9, 0, 0}, {0, 0.9, 0}, {0, 0, 2}, {-114.75, -114.75, -112});
  EXPECT_EQ(v.affine.max_abs_diff(m), 0.0) << v.affine.to_string();
  EXPECT_LT(length(v.affine.transform_point({127.5, 127.5, 56})), 1e-12);
  EXPECT_EQ(phantom::head_affine(), v.affine);
}

TEST_F(Head, TissueValues) {
  EXPECT_EQ(head().value(0, 0, 0), -1000);     // air, corner
  EXPECT_EQ(head().value(255, 255, 112), -1000);
  EXPECT_EQ(at(0, 0, -90), 40);                // soft tissue under the skull
  EXPECT_EQ(at(0, -40, 15), 30);               // brain
  EXPECT_EQ(at(9, 5, 25), 5);                  // ventricle centres
  EXPECT_EQ(at(-9, 5, 25), 5);
  EXPECT_EQ(at(32, -68, -25), 10);             // eyes
  EXPECT_EQ(at(-32, -68, -25), 10);
  // Mid-skull at the side: the bone edges 3.25 and 3.75 mm (sigma 1) away.
  const double skull = 1100 - 1070 * (upper_tail(3.25) + upper_tail(3.75)) - 0.5;
  EXPECT_GE(at(65.5, 0, 14), skull);
  EXPECT_LE(at(65.5, 0, 14), 1100);
  // The jaw ring between its inner (30 mm) and outer (36 mm) edges.
  EXPECT_GE(at(33, -20, -72), 1500 - 1460 * 2 * upper_tail(2.85) - 0.5);
  EXPECT_EQ(at(0, -20, -72), 40);              // inside the ring
  const auto [lo, hi] = head().range();
  EXPECT_EQ(lo, -1000);
  EXPECT_LE(hi, 1500);
  EXPECT_GE(hi, 1490);
}

TEST_F(Head, SkinAndBoneSurfacesAlongTheLeftAxis) {
  // Along +X from the centre (row j = 127, k = 56: y = -0.45, z = 0): skin
  // (75 mm) at -500 HU and the skull's outer edge (69 mm) at 400 HU.
  std::vector<double> f;
  for (int i = 128; i < 256; ++i) f.push_back(head().value(i, 127, 56));
  const double x0 = -114.75 + 128 * 0.9;
  const double sigma = phantom::kHead.psf_sigma;
  // Edge level of a blurred step from `in` to `out` at `level`: the edge
  // lies at distance sigma * Phi^-1((level - out)/(in - out)) outside.
  auto step_offset = [&](double in, double out, double level) {
    double lo = -6, hi = 6;  // bisection on Phi(t) = fraction
    const double frac = (level - out) / (in - out);
    for (int n = 0; n < 60; ++n) {
      const double mid = (lo + hi) / 2;
      (upper_tail(-mid) < frac ? lo : hi) = mid;
    }
    return -sigma * (lo + hi) / 2;  // positive: the level lies outside the edge
  };
  // Reverse the falling profile to find rising crossings from the outside.
  std::vector<double> rev(f.rbegin(), f.rend());
  auto rising_from_outside = [&](double level) {
    for (std::size_t n = 1; n < rev.size(); ++n)
      if (rev[n - 1] < level && rev[n] >= level)
        return x0 + 0.9 * (rev.size() - 1 - (n - 1 + (level - rev[n - 1]) / (rev[n] - rev[n - 1])));
    return -1.0;
  };
  const double y = -0.45;
  const double skin = 75 * std::sqrt(1 - (y / 95) * (y / 95));
  const double skin_at = rising_from_outside(-500);
  // Curvature sigma^2 / (semi-axis scale 75) plus interpolation.
  const double bound_skin =
      crossing_bound(0.9, sigma, 1040, 0.5, step_offset(40, -1000, -500) / sigma) +
      sigma * sigma / 75;
  EXPECT_NEAR(skin_at, skin + step_offset(40, -1000, -500), bound_skin);
  // The outer edge of the skull (x = 69 at y, z ~ 0), seen from the soft tissue.
  std::vector<double> inner(f.begin(), f.begin() + static_cast<long>((72 - x0) / 0.9));
  double bone_at = -1;
  for (std::size_t n = inner.size() - 1; n > 0; --n)
    if (inner[n] < 400 && inner[n - 1] >= 400) {
      bone_at = x0 + 0.9 * (n - 1 + (inner[n - 1] - 400) / (inner[n - 1] - inner[n]));
      break;
    }
  const double skull = 69 * std::sqrt(1 - std::pow(y / 89, 2) - std::pow(15.0 / 80, 2));
  // The surface normal there leans from +X (z is 15 mm below the skull's
  // centre): the blurred edge is stretched by 1 / cos along the row.
  const Vec3 normal = normalize(Vec3{skull / (69 * 69), y / (89 * 89), -15.0 / (80 * 80)});
  const double offset = step_offset(1100, 40, 400);
  const double bound_bone =
      crossing_bound(0.9, sigma, 1060, 0.5, offset / sigma) + sigma * sigma / 69 + 1e-3;
  EXPECT_NEAR(bone_at, skull + offset / normal.x, bound_bone);
}

TEST(HeadNoise, DeterministicWithTheSeed) {
  PhantomOptions o;
  o.noise_sigma = 20;
  o.seed = 7;
  const Volume a = make_phantom("head", o), b = make_phantom("head", o);
  EXPECT_EQ(std::get<std::vector<std::int16_t>>(a.samples),
            std::get<std::vector<std::int16_t>>(b.samples));
  o.seed = 8;
  const Volume c = make_phantom("head", o);
  EXPECT_NE(std::get<std::vector<std::int16_t>>(a.samples),
            std::get<std::vector<std::int16_t>>(c.samples));
  // Statistics in a uniform brain block (20 x 20 x 5 = 2000 samples): mean
  // 30 within 4 standard errors, standard deviation 20 within 4 of its
  // standard errors (sigma / sqrt(2 n)), plus rounding (1/12 HU^2).
  double sum = 0, sum2 = 0;
  int n = 0;
  for (int k = 60; k < 65; ++k)
    for (int j = 70; j < 90; ++j)
      for (int i = 118; i < 138; ++i) {
        const double x = a.value(i, j, k);
        sum += x;
        sum2 += x * x;
        ++n;
      }
  const double mean = sum / n, sd = std::sqrt(sum2 / n - mean * mean);
  EXPECT_NEAR(mean, 30, 4 * 20 / std::sqrt(n));
  EXPECT_NEAR(sd, 20, 4 * 20 / std::sqrt(2.0 * n) + 0.01);
  o.noise_sigma = -1;
  EXPECT_THROW(make_phantom("head", o), std::invalid_argument);
}

TEST(HeadTilted, SameSamplesShearedRotatedAffine) {
  const Volume head = make_phantom("head"), tilted = make_phantom("head-tilted");
  EXPECT_EQ(tilted.dims, head.dims);
  EXPECT_EQ(std::get<std::vector<std::int16_t>>(tilted.samples),
            std::get<std::vector<std::int16_t>>(head.samples));
  const Mat4& m = tilted.affine;
  EXPECT_EQ(m, phantom::head_tilted_affine());
  const Vec3 c0 = m.column(0), c1 = m.column(1), c2 = m.column(2);
  // Rows turned about +Z by atan(0.352 / 0.936); columns tilted 0.28 up.
  EXPECT_LT(length(c0 - Vec3{0.9 * 0.936, 0.9 * 0.352, 0}), 1e-15);
  EXPECT_LT(length(c1 - Vec3{-0.9 * 0.352 * 0.96, 0.9 * 0.936 * 0.96, 0.9 * 0.28}), 1e-15);
  EXPECT_EQ(c2, (Vec3{0, 0, 2}));
  EXPECT_NEAR(dot(c0, c1), 0, 1e-15);
  EXPECT_NEAR(length(c0), 0.9, 1e-15);
  EXPECT_NEAR(length(c1), 0.9, 1e-15);
  // Sheared: the slice step leans from the plane normal by the gantry tilt.
  const Vec3 normal = normalize(cross(c0, c1));
  const double tilt = std::acos(dot(normal, normalize(c2))) * 180 / kPi;
  EXPECT_NEAR(tilt, std::acos(0.96) * 180 / kPi, 1e-9);
  EXPECT_NEAR(tilt, 16.260204708311957, 1e-9);
  EXPECT_NEAR(m.determinant3(), 0.9 * 0.9 * 2 * 0.96, 1e-12);
  EXPECT_LT(length(m.transform_point({127.5, 127.5, 56})), 1e-12);
}

}  // namespace
}  // namespace isocast
