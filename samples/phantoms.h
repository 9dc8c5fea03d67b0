// Synthetic phantoms: the built-in default datasets of the CLI and server,
// and the closed-form inputs of the accuracy tests.
//
// Every phantom is deterministic (noise included: it is a function of the
// seed and the voxel index only). Blurred phantoms are computed from closed
// forms (erf) rather than by filtering a sampled object (only the cone's
// blur across its axis is a fine quadrature), so they are fast and their
// edges sit exactly where the numbers below say. "PSF sigma" is
// the standard deviation of an isotropic Gaussian point-spread function.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/volume.h"

namespace isocast {

struct PhantomOptions {
  int slices = 0;           // "sphere": slices in the 512x512xN grid (0: default 64)
  double noise_sigma = 0;   // "head", "head-tilted": Gaussian noise (HU) added, 0 for none
  std::uint32_t seed = 1;   // noise seed (deterministic)
};

struct PhantomInfo {
  std::string name;
  std::string description;
};

// Every phantom make_phantom() knows, in a fixed order.
std::vector<PhantomInfo> phantom_list();

// Throws std::invalid_argument for an unknown name, a bad option, or an
// option the phantom does not use (slices other than for "sphere", noise
// other than for the heads).
//   "voxel"        3x3x3, centre 1, rest 0
//   "cube"         2x2x2 two-iso cube of Bosma 2000, fig. 8.5
//   "cone"         32^3 cone with slits of 0.5, 1 and 2 voxels, Gaussian PSF
//   "sphere"       PSF-blurred sphere, 512x512xN, 0.7x0.7x2.5 mm
//   "head"         256x256x113 CT-head-sized ellipsoids (HU)
//   "head-tilted"  the head with an oblique, gantry-tilted (sheared) affine
//   "colon"        145x65x177 int16 HU air tube with haustral folds in soft tissue
Volume make_phantom(const std::string& name, const PhantomOptions& options = {});

// ---------------------------------------------------------------------------
// The defining numbers of each phantom (tests and renderer benchmarks use
// them to derive expected hits).
namespace phantom {

// "voxel": int16, dims 3x3x3, identity affine, sample (1,1,1) = 1, all others 0.
// "cube": int16, dims 2x2x2, identity affine; values at (i,j,k) are
//   3 (0,0,0), 6 (0,0,1), 4 (0,1,0), 10 (0,1,1),
//   5 (1,0,0), 7 (1,0,1), 7 (1,1,0), 2 (1,1,1)   (Bosma 2000, fig. 8.5).
inline constexpr std::array<std::int16_t, 8> kCubeValues = {3, 5, 4, 7, 6, 7, 10, 2};  // i fastest

// "cone": float32, dims 32^3, identity affine (1 mm isotropic, world = index).
// A solid right circular cone, axis along k through (i, j) = (16, 16), base
// disc of radius 12 at k = 2, apex at k = 30, value 1 inside and 0 outside,
// cut by three slabs perpendicular to the axis (the slits, value 0) of width
// 2, 1 and 0.5 voxels centred at k = 7, 13 and 19; then blurred by a Gaussian
// PSF of sigma 1 voxel (FWHM 2.35: sampled near the Nyquist limit, Bosma
// 2000 ch. 7.1). The blur along k is exact (erf); across (i, j) it is a
// midpoint quadrature on an 8x finer grid (error below 1e-4 on the axis).
// On the axis the slits dip to 0.317, 0.617 and 0.803 (k = 7, 13, 19): at
// iso 0.5 only the 2-voxel slit opens. The grid's faces i, j = 0 are 4
// sigma from the cone, faces i, j = 31 are 3 sigma from it.
struct ConeSpec {
  double axis_i = 16, axis_j = 16;
  double base_k = 2, apex_k = 30;
  double base_radius = 12;
  double psf_sigma = 1;  // voxels
  std::array<double, 3> slit_centre = {7, 13, 19};
  std::array<double, 3> slit_width = {2, 1, 0.5};
};
inline constexpr ConeSpec kCone{};

// "sphere": int16 HU, dims 512x512xN (N = PhantomOptions::slices, default 64),
// spacing 0.7 x 0.7 x 2.5 mm, axial LPS affine (columns +X, +Y, +Z) with the
// origin chosen so that voxel (256, 256, N/2) (integer division) is at world
// (0, 0, 0). A ball of radius 50 mm centred there, 1000 HU inside, 0 HU
// outside, blurred by an isotropic Gaussian PSF of sigma 1.5 mm in closed
// form, rounded to integer HU. Its 50 % level (500 HU) lies sigma^2/R
// (0.045 mm) inside the radius (curvature). With N >= 52 the blurred ball
// (radius + 7 sigma) lies inside the grid; with N < 42 the ball itself is
// cut by the end slices.
struct SphereSpec {
  std::int64_t size_ij = 512;
  int default_slices = 64;
  double spacing_ij = 0.7, spacing_k = 2.5;  // mm
  double radius = 50;                        // mm
  double psf_sigma = 1.5;                    // mm
  double inside = 1000, outside = 0;         // HU
};
inline constexpr SphereSpec kSphere{};

// "head": int16 HU, CT, dims 256x256x113, spacing 0.9 x 0.9 x 2 mm, axial LPS
// affine (i -> +X patient left, j -> +Y posterior, k -> +Z superior), origin
// (-114.75, -114.75, -112) so voxel (127.5, 127.5, 56) is world (0, 0, 0).
// Nested axis-aligned ellipsoids (world mm), painted in this order, each
// replacing what lies under it, with edges blurred by a Gaussian PSF of
// sigma 1 mm (Phi of the first-order distance d = (q - 1) q / |grad q| to
// the ellipsoid surface, q = |D^-1 (p - c)|; taken as 0 / 1 beyond 6 sigma):
//   air           -1000 HU  everywhere outside the skin
//   skin / soft      40 HU  centre (0, 0, 0),        semi-axes 75 x 95 x 100
//   skull bone     1100 HU  centre (0, 0, 15),       semi-axes 69 x 89 x 80
//   brain            30 HU  centre (0, 0, 15),       semi-axes 62 x 82 x 73 (skull 7 mm)
//   ventricles        5 HU  centres (+-9, 5, 25),    semi-axes 6 x 22 x 12
//   eyes             10 HU  centres (+-32, -68, -25), radius 11 (cut into the orbits)
//   jaw / teeth    1500 HU  centre (0, -20, -72),    semi-axes 36 x 36 x 8
//   inside the jaw   40 HU  centre (0, -20, -72),    semi-axes 30 x 30 x 8 (a ring of bone)
// Iso-surfaces: skin at about -500 HU, bone at 300 to 500 HU. Optional
// Gaussian noise (PhantomOptions::noise_sigma HU) is a pure function of the
// seed and the voxel index; samples are then rounded and clamped to int16.
struct Ellipsoid {
  std::array<double, 3> centre;
  std::array<double, 3> semi_axes;
  double value;  // HU
};
struct HeadSpec {
  std::array<std::int64_t, 3> dims = {256, 256, 113};
  std::array<double, 3> spacing = {0.9, 0.9, 2.0};  // mm
  std::array<double, 3> origin = {-114.75, -114.75, -112};
  double psf_sigma = 1.0;  // mm
  double air = -1000;
  std::array<Ellipsoid, 9> layers = {{
      {{0, 0, 0}, {75, 95, 100}, 40},
      {{0, 0, 15}, {69, 89, 80}, 1100},
      {{0, 0, 15}, {62, 82, 73}, 30},
      {{9, 5, 25}, {6, 22, 12}, 5},
      {{-9, 5, 25}, {6, 22, 12}, 5},
      {{32, -68, -25}, {11, 11, 11}, 10},
      {{-32, -68, -25}, {11, 11, 11}, 10},
      {{0, -20, -72}, {36, 36, 8}, 1500},
      {{0, -20, -72}, {30, 30, 8}, 40},
  }};
};
inline constexpr HeadSpec kHead{};

// "head-tilted": the head's samples unchanged, affine
//   column 0 = 0.9 * X, column 1 = 0.9 * Y, column 2 = (0, 0, 2),
// with X = (0.936, 0.352, 0) (image rows turned 20.6 degrees about +Z:
// oblique) and Y = Rz * (0, 0.96, 0.28) = (-0.33792, 0.89856, 0.28) (image
// plane tilted 16.26 degrees about the rows: gantry tilt; cos = 0.96). The
// slice step stays along the table (+Z), so the affine is sheared: the
// angle between column 2 and the slice normal X x Y is the gantry tilt. The
// origin puts voxel (127.5, 127.5, 56) at world (0, 0, 0).
inline constexpr double kTiltCos = 0.96, kTiltSin = 0.28;
inline constexpr double kObliqueCos = 0.936, kObliqueSin = 0.352;

// "colon" (virtual endoscopy, Bosma 2000 ch. 9.2): int16 HU, CT, dims
// 145x65x177, spacing 1 mm, axial LPS affine with origin (-72, -32, -88), so
// voxel (i, j, k) is world (i - 72, j - 32, k - 88) and integer world points
// are samples. An air lumen (-1000 HU) in soft tissue (40 HU) around a
// centreline in the plane y = 0 shaped as an inverted U: leg A at x = -40
// from its blind end z = -60 up to z = 20, a half circle of radius 40 about
// (0, 0, 20) over the top, leg B at x = +40 from z = 20 down to its blind
// end z = -60 (arc length s from A's end: 160 + 40 pi). The lumen is the set
// dist(p, centreline) < r(s): radius 16.5 mm, minus haustral folds (rings
// where the radius dips by 5 mm, Gaussian in s with sigma 2.5 mm, every
// 18 mm from s = 36 to s = L - 36), so each blind end is a hemisphere of
// radius 16.5 and the 30 mm of tube next to it a plain cylinder. With
// d = dist - r(s) (s of the nearest centreline point), a sample is
// air + (soft - air) Phi(d / 1.5 mm), rounded to HU: the -480 HU level (the
// midpoint) lies on the wall d = 0, and a ray along a leg's axis crosses
// two samples symmetric about -480 at the blind end (the wall at z = -76.5
// sits half-way between samples), so there linear interpolation finds it
// exactly.
struct ColonSpec {
  std::array<std::int64_t, 3> dims = {145, 65, 177};
  std::array<double, 3> origin = {-72, -32, -88};  // spacing 1 mm
  double leg_x = 40;                   // legs at x = -40 (A) and +40 (B), y = 0
  double end_z = -60, bend_z = 20;     // blind ends, start of the bend
  double radius = 16.5;                // lumen radius, mm
  double fold_depth = 5, fold_sigma = 2.5, fold_step = 18, fold_margin = 36;  // mm
  double psf_sigma = 1.5;              // mm
  double air = -1000, soft = 40;       // HU
  double iso() const { return 0.5 * (air + soft); }
  double length() const;               // centreline arc length
};
inline constexpr ColonSpec kColon{};
// The lumen radius r(s) at arc length s (folds included).
double colon_radius(double s);
// d(p) = dist(p, centreline) - r(s) at world p: < 0 inside the lumen.
double colon_wall_distance(const Vec3& p);

// The affines above, for tests and callers that want the geometry alone.
Mat4 head_affine();
Mat4 head_tilted_affine();
Mat4 sphere_affine(int slices);
Mat4 colon_affine();

// Closed forms used to build the phantoms (exposed for the tests).
// Standard normal CDF.
double normal_cdf(double t);
// A ball of radius R (value 1 inside) blurred by an isotropic 3D Gaussian of
// sigma s, evaluated at distance r from its centre.
double blurred_ball(double r, double radius, double sigma);

}  // namespace phantom
}  // namespace isocast
