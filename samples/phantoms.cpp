// The phantom library: closed-form (erf) PSF-blurred objects on voxel grids.
// Each phantom's shape, sizes and values are documented in phantoms.h.
#include "samples/phantoms.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <stdexcept>
#include <thread>

namespace isocast {
namespace phantom {

double normal_cdf(double t) { return 0.5 * std::erfc(-t / std::sqrt(2.0)); }

namespace {
double normal_pdf(double t) { return std::exp(-0.5 * t * t) / std::sqrt(2.0 * M_PI); }
}  // namespace

// P(|X| < R) for X ~ N(c, sigma^2 I) in 3D at |c| = r: the non-central chi
// distribution with three degrees of freedom, in closed form.
double blurred_ball(double r, double radius, double sigma) {
  if (r < 1e-9 * radius) {
    const double t = radius / sigma;
    return std::erf(t / std::sqrt(2.0)) - 2.0 * t * normal_pdf(t);
  }
  const double a = (radius - r) / sigma, b = (radius + r) / sigma;
  return normal_cdf(a) - normal_cdf(-b) - (sigma / r) * (normal_pdf(a) - normal_pdf(b));
}

Mat4 head_affine() {
  const auto& h = kHead;
  return Mat4::from_columns({h.spacing[0], 0, 0}, {0, h.spacing[1], 0}, {0, 0, h.spacing[2]},
                            {h.origin[0], h.origin[1], h.origin[2]});
}

Mat4 head_tilted_affine() {
  const auto& h = kHead;
  // Image rows turned about +Z (oblique); image columns tilted about the
  // rows (gantry tilt); the slice step stays along the table axis.
  const Vec3 x{kObliqueCos, kObliqueSin, 0};
  const Vec3 y0{0, kTiltCos, kTiltSin};
  const Vec3 y{kObliqueCos * y0.x - kObliqueSin * y0.y, kObliqueSin * y0.x + kObliqueCos * y0.y,
               y0.z};
  const Vec3 c0 = x * h.spacing[0], c1 = y * h.spacing[1], c2{0, 0, h.spacing[2]};
  // Voxel (127.5, 127.5, 56) at the world origin, as for the head.
  const Vec3 centre{(h.dims[0] - 1) / 2.0, (h.dims[1] - 1) / 2.0, (h.dims[2] - 1) / 2.0};
  const Vec3 origin = -(c0 * centre.x + c1 * centre.y + c2 * centre.z);
  return Mat4::from_columns(c0, c1, c2, origin);
}

Mat4 sphere_affine(int slices) {
  const auto& s = kSphere;
  const double half_ij = static_cast<double>(s.size_ij / 2) * s.spacing_ij;
  const double half_k = static_cast<double>(slices / 2) * s.spacing_k;
  return Mat4::from_columns({s.spacing_ij, 0, 0}, {0, s.spacing_ij, 0}, {0, 0, s.spacing_k},
                            {-half_ij, -half_ij, -half_k});
}

Mat4 colon_affine() {
  const auto& c = kColon;
  return Mat4::from_columns({1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {c.origin[0], c.origin[1], c.origin[2]});
}

double ColonSpec::length() const { return 2 * (bend_z - end_z) + M_PI * leg_x; }

double colon_radius(double s) {
  const auto& c = kColon;
  double dip = 0;
  for (double sk = c.fold_margin; sk <= c.length() - c.fold_margin + 1e-9; sk += c.fold_step) {
    const double t = (s - sk) / c.fold_sigma;
    dip += std::exp(-0.5 * t * t);
  }
  return c.radius - c.fold_depth * dip;
}

double colon_wall_distance(const Vec3& p) {
  const auto& c = kColon;
  const double leg = c.bend_z - c.end_z;
  // The legs: segments along z (clamped, so the blind ends are hemispheres).
  auto leg_distance = [&](double x0, bool down) {
    const double zc = std::clamp(p.z, c.end_z, c.bend_z);
    const double dist = length(Vec3{p.x - x0, p.y, p.z - zc});
    const double s = down ? leg + M_PI * c.leg_x + (c.bend_z - zc) : zc - c.end_z;
    return dist - colon_radius(s);
  };
  double d = std::min(leg_distance(-c.leg_x, false), leg_distance(c.leg_x, true));
  // The bend: a half circle of radius leg_x about (0, 0, bend_z), z >= bend_z.
  const double qx = p.x, qz = p.z - c.bend_z;
  if (qz > 0) {
    const double rho = std::hypot(qx, qz), theta = std::atan2(qz, qx);  // pi at leg A
    const double dist = std::hypot(rho - c.leg_x, p.y);
    d = std::min(d, dist - colon_radius(leg + c.leg_x * (M_PI - theta)));
  }
  return d;
}

}  // namespace phantom

namespace {

using namespace phantom;

// Runs body(k) for k in [0, n) on a few threads (slices are independent).
void parallel_slices(std::int64_t n, const std::function<void(std::int64_t)>& body) {
  const unsigned threads = std::max(1u, std::min(4u, std::thread::hardware_concurrency()));
  std::vector<std::thread> pool;
  for (unsigned t = 0; t < threads; ++t)
    pool.emplace_back([&, t] {
      for (std::int64_t k = t; k < n; k += threads) body(k);
    });
  for (auto& th : pool) th.join();
}

std::int16_t to_hu(double v) {
  return static_cast<std::int16_t>(std::clamp(std::nearbyint(v), -32768.0, 32767.0));
}

Volume make_voxel() {
  std::vector<std::int16_t> v(27, 0);
  v[13] = 1;  // (1, 1, 1)
  return Volume::from_int16({3, 3, 3}, std::move(v));
}

Volume make_cube() {
  return Volume::from_int16({2, 2, 2}, std::vector<std::int16_t>(kCubeValues.begin(),
                                                                 kCubeValues.end()));
}

// ---- cone ------------------------------------------------------------------

// Blur along k of the indicator of [a, b] at z (exact): Phi((b-z)/s) - Phi((a-z)/s).
double blurred_segment(double a, double b, double z, double sigma) {
  return normal_cdf((b - z) / sigma) - normal_cdf((a - z) / sigma);
}

// The cone blurred along k only, on the line at distance rho from the axis:
// the line meets the cone in [base, top(rho)] minus the slits.
double cone_line(double rho, double z) {
  const auto& c = kCone;
  if (rho >= c.base_radius) return 0;
  const double top = c.apex_k - (c.apex_k - c.base_k) * rho / c.base_radius;
  double g = blurred_segment(c.base_k, top, z, c.psf_sigma);
  for (int s = 0; s < 3; ++s) {
    const double a = std::max(c.slit_centre[s] - c.slit_width[s] / 2, c.base_k);
    const double b = std::min(c.slit_centre[s] + c.slit_width[s] / 2, top);
    if (a < b) g -= blurred_segment(a, b, z, c.psf_sigma);
  }
  return g;
}

Volume make_cone() {
  const auto& c = kCone;
  constexpr std::int64_t n = 32;
  constexpr int sub = 8;                  // fine samples per voxel across (i, j)
  const int pad = static_cast<int>(std::ceil(5 * c.psf_sigma));  // kernel reach, voxels
  const int taps = pad * sub;             // fine samples on each side of an output
  const std::int64_t fine = (n - 1 + 2 * pad) * sub;
  const double h = 1.0 / sub;
  // Fine grid positions x_m = -pad + (m + 0.5) h: symmetric about every voxel.
  std::vector<double> weight(2 * taps);
  double total = 0;
  for (int q = 0; q < 2 * taps; ++q) {
    const double d = (q - taps + 0.5) * h / c.psf_sigma;
    total += weight[q] = std::exp(-0.5 * d * d);
  }
  for (double& w : weight) w /= total;

  std::vector<float> out(n * n * n);
  parallel_slices(n, [&](std::int64_t k) {
    // 1. The k-blurred cone on the fine (i, j) grid.
    std::vector<double> g(fine * fine), rows(fine * n);
    for (std::int64_t my = 0; my < fine; ++my)
      for (std::int64_t mx = 0; mx < fine; ++mx) {
        const double x = -pad + (mx + 0.5) * h - c.axis_i, y = -pad + (my + 0.5) * h - c.axis_j;
        g[my * fine + mx] = cone_line(std::hypot(x, y), static_cast<double>(k));
      }
    // 2. Gaussian quadrature along i at each integer i.
    for (std::int64_t my = 0; my < fine; ++my)
      for (std::int64_t i = 0; i < n; ++i) {
        const double* src = &g[my * fine + (i + pad) * sub - taps];
        double s = 0;
        for (int q = 0; q < 2 * taps; ++q) s += weight[q] * src[q];
        rows[my * n + i] = s;
      }
    // 3. Then along j at each integer j.
    for (std::int64_t j = 0; j < n; ++j)
      for (std::int64_t i = 0; i < n; ++i) {
        double s = 0;
        for (int q = 0; q < 2 * taps; ++q) s += weight[q] * rows[((j + pad) * sub - taps + q) * n + i];
        out[i + n * (j + n * k)] = static_cast<float>(s);
      }
  });
  Volume v = Volume::from_float({n, n, n}, std::move(out));
  v.series_description = "isocast phantom cone";
  return v;
}

// ---- sphere ----------------------------------------------------------------

Volume make_sphere(int slices) {
  const auto& s = kSphere;
  if (slices == 0) slices = s.default_slices;
  if (slices < 1 || slices > 4096)
    throw std::invalid_argument("slices: the sphere needs 1 to 4096 slices, not " +
                                std::to_string(slices));
  const std::int64_t n = s.size_ij;
  const Mat4 m = sphere_affine(slices);
  const double inner = s.radius - 7 * s.psf_sigma, outer = s.radius + 7 * s.psf_sigma;
  const double ox = m(0, 3), dx = s.spacing_ij;
  const std::int16_t in_hu = to_hu(s.inside), out_hu = to_hu(s.outside);
  // The i range of a row where x^2 < limit2 (x = ox + i dx); empty when lo > hi.
  auto span = [&](double limit2) -> std::pair<std::int64_t, std::int64_t> {
    if (limit2 <= 0) return {1, 0};
    const double half = std::sqrt(limit2);
    return {std::max<std::int64_t>(0, static_cast<std::int64_t>(std::ceil((-half - ox) / dx))),
            std::min<std::int64_t>(n - 1, static_cast<std::int64_t>(std::floor((half - ox) / dx)))};
  };
  std::vector<std::int16_t> out(n * n * slices, out_hu);
  parallel_slices(slices, [&](std::int64_t k) {
    for (std::int64_t j = 0; j < n; ++j) {
      // Per row: constant outside the blurred band, closed form inside it
      // (Phi of a ball, Bosma 2000 ch. 7.1 Gaussian PSF), constant within.
      const Vec3 row0 = m.transform_point({0, double(j), double(k)});
      const double c2 = row0.y * row0.y + row0.z * row0.z;
      const auto [lo, hi] = span(outer * outer - c2);
      const auto [in_lo, in_hi] = span(inner * inner - c2);
      std::int16_t* row = &out[n * (j + n * k)];
      for (std::int64_t i = lo; i <= hi; ++i) {
        if (i >= in_lo && i <= in_hi) {
          row[i] = in_hu;
          continue;
        }
        const double x = ox + i * dx, r = std::sqrt(x * x + c2);
        row[i] = to_hu(s.outside + (s.inside - s.outside) * blurred_ball(r, s.radius, s.psf_sigma));
      }
    }
  });
  Volume v = Volume::from_int16({n, n, slices}, std::move(out), m);
  v.modality = "CT";
  v.series_description = "isocast phantom sphere";
  v.window = Window{500, 1200};
  return v;
}

// ---- head ------------------------------------------------------------------

// Coverage of an ellipsoid at world point p: Phi(-d / sigma), d the
// first-order signed distance to its surface, (q - 1) / |grad q| with
// q = |D^-1 (p - c)|.
double ellipsoid_coverage(const Ellipsoid& e, const Vec3& p, double sigma) {
  double q2 = 0, g2 = 0;
  for (int a = 0; a < 3; ++a) {
    const double w = (p[a] - e.centre[a]) / e.semi_axes[a];
    q2 += w * w;
    g2 += (w / e.semi_axes[a]) * (w / e.semi_axes[a]);
  }
  if (g2 <= 0) return 1;  // the centre
  const double q = std::sqrt(q2);
  const double d = (q - 1) * q / std::sqrt(g2);
  if (d >= 6 * sigma) return 0;
  if (d <= -6 * sigma) return 1;
  return normal_cdf(-d / sigma);
}

// The index range [lo, hi] of row (j, k) inside the ellipsoid scaled by
// `scale` about its centre (q < scale); empty when lo > hi.
std::pair<std::int64_t, std::int64_t> row_span(const Ellipsoid& e, double y, double z, double scale) {
  const auto& h = kHead;
  if (scale <= 0) return {1, 0};
  const double dy = (y - e.centre[1]) / (e.semi_axes[1] * scale);
  const double dz = (z - e.centre[2]) / (e.semi_axes[2] * scale);
  const double s2 = 1 - dy * dy - dz * dz;
  if (s2 <= 0) return {1, 0};
  const double half = e.semi_axes[0] * scale * std::sqrt(s2);
  const double lo = std::ceil((e.centre[0] - half - h.origin[0]) / h.spacing[0]);
  const double hi = std::floor((e.centre[0] + half - h.origin[0]) / h.spacing[0]);
  return {static_cast<std::int64_t>(std::max(lo, 0.0)),
          static_cast<std::int64_t>(std::min(hi, static_cast<double>(h.dims[0] - 1)))};
}

// Paints one ellipsoid into slice k of the working buffer, each sample
// moving towards the ellipsoid's value by its coverage. The first-order
// distance obeys |d| >= |q - 1| a_min, so per row: where q <= 1 - 6 sigma /
// a_min the coverage is 1 (the value is set), where q >= 1 + 6 sigma / a_min
// it is 0 (untouched), and only the band between is evaluated.
void paint_layer(const Ellipsoid& e, std::int64_t k, std::vector<float>& buf) {
  const auto& h = kHead;
  const double sigma = h.psf_sigma;
  const double a_min = std::min({e.semi_axes[0], e.semi_axes[1], e.semi_axes[2]});
  const double band = 6 * sigma / a_min;
  const double z = h.origin[2] + k * h.spacing[2];
  for (std::int64_t j = 0; j < h.dims[1]; ++j) {
    const double y = h.origin[1] + j * h.spacing[1];
    const auto [lo, hi] = row_span(e, y, z, 1 + band);
    if (lo > hi) continue;
    const auto [in_lo, in_hi] = row_span(e, y, z, 1 - band);
    float* row = &buf[h.dims[0] * (j + h.dims[1] * k)];
    for (std::int64_t i = lo; i <= hi; ++i) {
      if (i > in_lo && i < in_hi) {
        row[i] = static_cast<float>(e.value);
        continue;
      }
      const Vec3 p{h.origin[0] + i * h.spacing[0], y, z};
      const double c = ellipsoid_coverage(e, p, sigma);
      if (c > 0) row[i] = static_cast<float>(row[i] + (e.value - row[i]) * c);
    }
  }
}

// splitmix64 (Steele, Lea, Flood 2014): a counter-based generator, so the
// noise at a voxel depends on the seed and the voxel index only.
std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// Standard normal deviates for voxels 2m and 2m + 1: Box-Muller on two
// hashed uniforms, both outputs used.
std::pair<double, double> gaussian_pair(std::uint64_t seed_key, std::uint64_t m) {
  const std::uint64_t a = splitmix64(seed_key + m), b = splitmix64(a);
  const double u1 = static_cast<double>((a >> 11) + 1) * 0x1.0p-53;  // (0, 1]
  const double u2 = static_cast<double>(b >> 11) * 0x1.0p-53;        // [0, 1)
  const double r = std::sqrt(-2.0 * std::log(u1)), t = 2.0 * M_PI * u2;
  return {r * std::cos(t), r * std::sin(t)};
}

// Adds noise to samples [first, last) (first even) and rounds them to HU.
void add_noise(const std::vector<float>& buf, std::int64_t first, std::int64_t last, double sigma,
               std::uint64_t seed_key, std::vector<std::int16_t>& out) {
  for (std::int64_t n = first; n < last; n += 2) {
    const auto [g0, g1] = sigma > 0 ? gaussian_pair(seed_key, n / 2) : std::pair{0.0, 0.0};
    out[n] = to_hu(buf[n] + sigma * g0);
    if (n + 1 < last) out[n + 1] = to_hu(buf[n + 1] + sigma * g1);
  }
}

Volume make_head(const PhantomOptions& o, const Mat4& affine, const std::string& name) {
  const auto& h = kHead;
  if (!(o.noise_sigma >= 0 && o.noise_sigma <= 10000))
    throw std::invalid_argument("noise_sigma: must be in [0, 10000] HU");
  const std::int64_t plane = h.dims[0] * h.dims[1];
  std::vector<float> buf(plane * h.dims[2], static_cast<float>(h.air));
  std::vector<std::int16_t> out(buf.size());
  const std::uint64_t seed_key = splitmix64(o.seed);
  parallel_slices(h.dims[2], [&](std::int64_t k) {
    // Paint the layers in order, then add noise and round to HU.
    for (const Ellipsoid& e : h.layers) paint_layer(e, k, buf);
    add_noise(buf, k * plane, (k + 1) * plane, o.noise_sigma, seed_key, out);
  });
  Volume v = Volume::from_int16(h.dims, std::move(out), affine);
  v.modality = "CT";
  v.series_description = "isocast phantom " + name;
  v.window = Window{40, 400};
  return v;
}

// ---- colon -----------------------------------------------------------------

Volume make_colon() {
  const auto& c = kColon;
  const std::int64_t nx = c.dims[0], ny = c.dims[1], plane = nx * ny;
  std::vector<std::int16_t> out(plane * c.dims[2]);
  parallel_slices(c.dims[2], [&](std::int64_t k) {
    for (std::int64_t j = 0; j < ny; ++j)
      for (std::int64_t i = 0; i < nx; ++i) {
        const Vec3 p{c.origin[0] + i, c.origin[1] + j, c.origin[2] + k};
        // Air inside the wall, soft tissue outside, a Gaussian edge across it.
        const double d = colon_wall_distance(p);
        out[k * plane + j * nx + i] = to_hu(c.air + (c.soft - c.air) * normal_cdf(d / c.psf_sigma));
      }
  });
  Volume v = Volume::from_int16(c.dims, std::move(out), colon_affine());
  v.modality = "CT";
  v.series_description = "isocast phantom colon";
  v.window = Window{-300, 1400};
  return v;
}

struct Entry {
  const char* name;
  const char* description;
  std::function<Volume(const PhantomOptions&)> make;
};

const std::vector<Entry>& entries() {
  static const std::vector<Entry> e = {
      {"voxel", "3x3x3 int16, centre 1, rest 0", [](const auto&) { return make_voxel(); }},
      {"cube", "2x2x2 int16 two-iso cube of Bosma 2000, fig. 8.5",
       [](const auto&) { return make_cube(); }},
      {"cone", "32^3 float cone (0..1) with slits of 2, 1 and 0.5 voxels, Gaussian PSF sigma 1",
       [](const auto&) { return make_cone(); }},
      {"sphere", "512x512xN (default 64) int16 HU ball, radius 50 mm, 0.7x0.7x2.5 mm, PSF 1.5 mm",
       [](const auto& o) { return make_sphere(o.slices); }},
      {"head", "256x256x113 int16 HU CT head of ellipsoids, 0.9x0.9x2 mm, optional noise",
       [](const auto& o) { return make_head(o, head_affine(), "head"); }},
      {"head-tilted", "the head's samples with an oblique, gantry-tilted (sheared) affine",
       [](const auto& o) { return make_head(o, head_tilted_affine(), "head-tilted"); }},
      {"colon", "145x65x177 int16 HU air tube (U-shaped, blind ends, haustral folds) in soft tissue, 1 mm",
       [](const auto&) { return make_colon(); }},
  };
  return e;
}

}  // namespace

std::vector<PhantomInfo> phantom_list() {
  std::vector<PhantomInfo> list;
  for (const auto& e : entries()) list.push_back({e.name, e.description});
  return list;
}

// Options a phantom does not use are refused, not ignored.
static void check_options_apply(const std::string& name, const PhantomOptions& o) {
  if (o.slices != 0 && name != "sphere")
    throw std::invalid_argument("slices: only the sphere phantom has a slice count");
  if (o.noise_sigma != 0 && name != "head" && name != "head-tilted")
    throw std::invalid_argument("noise_sigma: only the head phantoms take noise");
}

Volume make_phantom(const std::string& name, const PhantomOptions& options) {
  for (const auto& e : entries())
    if (name == e.name) {
      check_options_apply(name, options);
      return e.make(options);
    }
  std::string known;
  for (const auto& e : entries()) known += std::string(known.empty() ? "" : ", ") + e.name;
  throw std::invalid_argument("unknown phantom '" + name + "' (known: " + known + ")");
}

}  // namespace isocast
