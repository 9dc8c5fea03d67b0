#include "render/coverage_raster.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#define ISOCAST_COVER_AVX2 1
#endif

namespace isocast::cover {
namespace {

constexpr double kMarginPx = 0.5;  // beyond the pixel centre, each side

// The float next below f toward -inf (std::nextafter(f, -inf) for a
// non-NaN f, without the library call).
float float_below(float f) {
  std::uint32_t bits = std::bit_cast<std::uint32_t>(f);
  if (bits == 0) bits = 0x80000001u;          // +0 -> -denormal
  else if (bits >> 31) ++bits;                // negative (or -0): away from 0
  else --bits;                                // positive (+inf -> max float)
  return std::bit_cast<float>(bits);
}

// The least depth a rectangle keeps: z less 1e-6 (1 + |z|), as a float at
// most that.
float depth_below(double z) {
  z -= 1e-6 * (1 + std::abs(z));
  const float zf = static_cast<float>(z);
  return zf > z ? float_below(zf) : zf;
}

// ceil and floor of a value within int range (the callers clamp first):
// truncation and one correction, exact, and without a libm call or
// SSE4.1's roundsd on baseline x86-64.
int ceil_int(double v) {
  int i = static_cast<int>(v);
  return i + (static_cast<double>(i) < v);
}
int floor_int(double v) {
  int i = static_cast<int>(v);
  return i - (static_cast<double>(i) > v);
}

// The pixel bounds of [lo, hi] on an axis of `size` pixels: the centres in
// [lo - margin, hi + margin], clamped into [-1, size + 1] before rounding
// (a rectangle far outside the image stays outside).
[[gnu::always_inline]] inline void pixel_span(double lo, double hi, int size, int* p0, int* p1) {
  const double top = size;
  *p0 = std::max(ceil_int(std::clamp(lo - kMarginPx - 0.5, -1.0, top + 1)), 0);
  *p1 = std::min(floor_int(std::clamp(hi + kMarginPx - 0.5, -2.0, top)), size - 1);
}

// Brick m's box on axis a.
void brick_box(const Bricks& b, const std::array<int, 3>& m, double lo[3], double hi[3]) {
  for (int a = 0; a < 3; ++a) {
    lo[a] = m[a] * b.edge - b.widen;
    hi[a] = std::min((m[a] + 1) * b.edge, b.cells[a]) + b.widen;
  }
}

[[gnu::always_inline]] inline void mark_rect(double x0, double x1, double y0, double y1, double z, int width,
                                             int height, Rect* out) {
  int px0, px1, py0, py1;
  pixel_span(x0, x1, width, &px0, &px1);
  pixel_span(y0, y1, height, &py0, &py1);
  if (px0 > px1 || py0 > py1) return;
  *out = {px0, px1, py0, py1, depth_below(z)};
}

void ortho_rects_sse2(const Ortho& view, const Bricks& bricks, const std::array<int, 3>* m, std::size_t n,
                      Rect* out) {
  for (std::size_t i = 0; i < n; ++i) {
    double lo[3], hi[3];
    brick_box(bricks, m[i], lo, hi);
    double x = view.origin[0], y = view.origin[1], z = view.origin[2], ex = 0, ey = 0, ez = 0;
    for (int a = 0; a < 3; ++a) {
      const double mid = 0.5 * (lo[a] + hi[a]), half = 0.5 * (hi[a] - lo[a]);
      const double* d = view.axis[a];
      x += d[0] * mid;
      y += d[1] * mid;
      z += d[2] * mid;
      ex += std::abs(d[0]) * half;
      ey += std::abs(d[1]) * half;
      ez += std::abs(d[2]) * half;
    }
    out[i] = Rect{};
    mark_rect(x - ex, x + ex, y - ey, y + ey, z - ez, view.width, view.height, &out[i]);
  }
}

// The eight corners one by one: Camera::image_point(Mat4::transform_point(p))
// written out on the view's numbers, in their order.
bool perspective_rect_sse2(const Perspective& v, const Bricks& bricks, const std::array<int, 3>& m, Rect* out) {
  *out = Rect{};
  double lo[3], hi[3];
  brick_box(bricks, m, lo, hi);
  constexpr double inf = std::numeric_limits<double>::infinity();
  double x0 = inf, x1 = -inf, y0 = inf, y1 = -inf, z0 = inf;
  int behind = 0;
  const double* t = v.to_world;
  for (int corner = 0; corner < 8; ++corner) {
    const double p[3] = {corner & 1 ? hi[0] : lo[0], corner & 2 ? hi[1] : lo[1], corner & 4 ? hi[2] : lo[2]};
    double q[3];
    for (int r = 0; r < 3; ++r) q[r] = (t[4 * r] * p[0] + t[4 * r + 1] * p[1] + t[4 * r + 2] * p[2] + t[4 * r + 3]) - v.position[r];
    auto dot = [&q](const double* a) { return q[0] * a[0] + q[1] * a[1] + q[2] * a[2]; };
    const double z = dot(v.forward);
    if (!(z > 0)) {
      ++behind;
      continue;
    }
    const double su = dot(v.right) / z, sv = dot(v.up) / z;
    const double x = (su / v.half_u + 0.5) * v.width, y = (0.5 - sv / v.half_v) * v.height;
    x0 = std::min(x0, x);
    x1 = std::max(x1, x);
    y0 = std::min(y0, y);
    y1 = std::max(y1, y);
    z0 = std::min(z0, z);
  }
  if (behind == 8) return true;  // wholly behind the camera: t < 0 there
  if (behind > 0 || !(std::isfinite(x0) && std::isfinite(x1) && std::isfinite(y0) && std::isfinite(y1))) return false;
  mark_rect(x0, x1, y0, y1, z0, v.width, v.height, out);
  return true;
}

// Four pixels a step (SSE2, baseline x86-64), the last partial step
// blended as fill_avx2 does; minps(z, pixel) is std::min(pixel, z).
void fill_sse2(float* image, int width, const Rect& q) {
  float* row = image + static_cast<std::size_t>(q.y0) * width;
#if defined(__SSE2__)
  const __m128 z = _mm_set1_ps(q.z);
  const __m128i lane = _mm_setr_epi32(0, 1, 2, 3);
  const int span = q.x1 + 1 - q.x0, whole = span & ~3, left = span - whole;
  const __m128 keep = _mm_castsi128_ps(_mm_cmpgt_epi32(_mm_set1_epi32(left), lane));
  const bool room = q.x0 + whole + 4 <= width;
  for (int y = q.y0; y <= q.y1; ++y, row += width) {
    float* p = row + q.x0;
    for (int x = 0; x < whole; x += 4) _mm_storeu_ps(p + x, _mm_min_ps(z, _mm_loadu_ps(p + x)));
    if (left == 0) continue;
    if (room) {
      const __m128 v = _mm_loadu_ps(p + whole);
      _mm_storeu_ps(p + whole, _mm_or_ps(_mm_and_ps(keep, _mm_min_ps(z, v)), _mm_andnot_ps(keep, v)));
    } else {
      for (int x = whole; x < span; ++x) p[x] = std::min(p[x], q.z);
    }
  }
#else
  for (int y = q.y0; y <= q.y1; ++y, row += width)
    for (int x = q.x0; x <= q.x1; ++x) row[x] = std::min(row[x], q.z);
#endif
}

#if defined(ISOCAST_COVER_AVX2)
// The same sums in the same order, the three image coordinates in the
// lanes of one vector (no FMA: the target enables AVX2 only, and ISO C++
// mode contracts nothing, so each lane rounds as the scalar code does);
// SSE4.1's roundpd for the ceil and floor.
// The pixel span of [c - e, c + e] per lane, as pixel_span: std::clamp(v,
// a, b) is min(max(v, a), b) with v kept on ties and NaN, and maxpd /
// minpd return their second operand then.
__attribute__((target("avx2"), always_inline)) inline void span_avx2(__m256d c, __m256d e, int size, __m128i* p0,
                                                                     __m128i* p1) {
  const __m256d margin = _mm256_set1_pd(kMarginPx), half = _mm256_set1_pd(0.5), top = _mm256_set1_pd(size);
  __m256d l = _mm256_sub_pd(_mm256_sub_pd(_mm256_sub_pd(c, e), margin), half);
  l = _mm256_min_pd(_mm256_add_pd(top, _mm256_set1_pd(1.0)), _mm256_max_pd(_mm256_set1_pd(-1.0), l));
  __m256d h = _mm256_sub_pd(_mm256_add_pd(_mm256_add_pd(c, e), margin), half);
  h = _mm256_min_pd(top, _mm256_max_pd(_mm256_set1_pd(-2.0), h));
  *p0 = _mm_max_epi32(_mm256_cvttpd_epi32(_mm256_round_pd(l, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC)),
                      _mm_setzero_si128());
  *p1 = _mm_min_epi32(_mm256_cvttpd_epi32(_mm256_round_pd(h, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC)),
                      _mm_set1_epi32(size - 1));
}

// Four bricks a step, one per lane: the same sums in the same order as
// ortho_rects_sse2 (no FMA: the target enables AVX2 only, and ISO C++
// mode contracts nothing, so each lane rounds as the scalar code does);
// SSE4.1's roundpd for the ceil and floor.
__attribute__((target("avx2"))) void ortho_rects_avx2(const Ortho& view, const Bricks& bricks,
                                                      const std::array<int, 3>* m, std::size_t n, Rect* out) {
  const __m256d sign = _mm256_set1_pd(-0.0), half_d = _mm256_set1_pd(0.5), widen = _mm256_set1_pd(bricks.widen);
  const __m128i edge = _mm_set1_epi32(bricks.edge);
  for (std::size_t i0 = 0; i0 < n; i0 += 4) {
    const std::size_t lanes = std::min<std::size_t>(4, n - i0);
    const std::array<int, 3>* q = m + i0;
    const std::size_t l1 = lanes > 1 ? 1 : 0, l2 = lanes > 2 ? 2 : 0, l3 = lanes > 3 ? 3 : 0;
    __m256d mid[3], half[3];
    for (int a = 0; a < 3; ++a) {
      const __m128i mi = _mm_setr_epi32(q[0][a], q[l1][a], q[l2][a], q[l3][a]);
      const __m256d lo = _mm256_sub_pd(_mm256_cvtepi32_pd(_mm_mullo_epi32(mi, edge)), widen);
      const __m128i top = _mm_min_epi32(_mm_mullo_epi32(_mm_add_epi32(mi, _mm_set1_epi32(1)), edge),
                                        _mm_set1_epi32(bricks.cells[a]));
      const __m256d hi = _mm256_add_pd(_mm256_cvtepi32_pd(top), widen);
      mid[a] = _mm256_mul_pd(half_d, _mm256_add_pd(lo, hi));
      half[a] = _mm256_mul_pd(half_d, _mm256_sub_pd(hi, lo));
    }
    __m256d p[3], e[3];
    for (int c = 0; c < 3; ++c) {
      p[c] = _mm256_set1_pd(view.origin[c]);
      e[c] = _mm256_setzero_pd();
      for (int a = 0; a < 3; ++a) {
        const __m256d d = _mm256_set1_pd(view.axis[a][c]);
        p[c] = _mm256_add_pd(p[c], _mm256_mul_pd(d, mid[a]));
        e[c] = _mm256_add_pd(e[c], _mm256_mul_pd(_mm256_andnot_pd(sign, d), half[a]));
      }
    }
    __m128i px0, px1, py0, py1;
    span_avx2(p[0], e[0], view.width, &px0, &px1);
    span_avx2(p[1], e[1], view.height, &py0, &py1);
    // depth_below: z - 1e-6 (1 + |z|), to float, one float lower where
    // that rounded up (float_below on the bits).
    __m256d z = _mm256_sub_pd(p[2], e[2]);
    z = _mm256_sub_pd(z, _mm256_mul_pd(_mm256_set1_pd(1e-6), _mm256_add_pd(_mm256_set1_pd(1.0), _mm256_andnot_pd(sign, z))));
    const __m128 zf = _mm256_cvtpd_ps(z);
    const __m256i up4 = _mm256_castpd_si256(_mm256_cmp_pd(_mm256_cvtps_pd(zf), z, _CMP_GT_OQ));
    const __m128i up = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(up4, _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6)));
    const __m128i bits = _mm_castps_si128(zf);
    const __m128i zero = _mm_cmpeq_epi32(bits, _mm_setzero_si128());
    // bits + 1 for a negative float (or -0), bits - 1 for a positive one
    // (step -1 and +1), 0x80000001 for +0.
    const __m128i step = _mm_or_si128(_mm_srai_epi32(bits, 31), _mm_set1_epi32(1));
    const __m128i moved = _mm_blendv_epi8(_mm_sub_epi32(bits, step), _mm_set1_epi32(static_cast<int>(0x80000001u)), zero);
    const __m128i below = _mm_blendv_epi8(bits, moved, up);
    alignas(16) std::int32_t x0[4], x1[4], y0[4], y1[4];
    alignas(16) float zs[4];
    _mm_store_si128(reinterpret_cast<__m128i*>(x0), px0);
    _mm_store_si128(reinterpret_cast<__m128i*>(x1), px1);
    _mm_store_si128(reinterpret_cast<__m128i*>(y0), py0);
    _mm_store_si128(reinterpret_cast<__m128i*>(y1), py1);
    _mm_store_ps(zs, _mm_castsi128_ps(below));
    for (std::size_t l = 0; l < lanes; ++l)
      out[i0 + l] = x0[l] > x1[l] || y0[l] > y1[l] ? Rect{} : Rect{x0[l], x1[l], y0[l], y1[l], zs[l]};
  }
}

// Four corners a vector, each lane the scalar code's sums in its order
// (Mat4::transform_point, then Camera::image_point); corners not in front
// of the camera are left out of the mins and maxes as the scalar loop
// skips them. The mins and maxes may meet +0 and -0 in another order than
// the scalar loop: mark() rounds both to the same pixel.
// q . a, the sums in Vec3 dot()'s order.
__attribute__((target("avx2"), always_inline)) inline __m256d dot_avx2(const __m256d q[3], const double a[3]) {
  return _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(q[0], _mm256_set1_pd(a[0])), _mm256_mul_pd(q[1], _mm256_set1_pd(a[1]))),
                       _mm256_mul_pd(q[2], _mm256_set1_pd(a[2])));
}

__attribute__((target("avx2"))) bool perspective_rect_avx2(const Perspective& v, const Bricks& bricks,
                                                           const std::array<int, 3>& m, Rect* out) {
  double lo[3], hi[3];
  brick_box(bricks, m, lo, hi);
  const __m256d px = _mm256_setr_pd(lo[0], hi[0], lo[0], hi[0]), py = _mm256_setr_pd(lo[1], lo[1], hi[1], hi[1]);
  const double* t = v.to_world;
  const __m256d inf = _mm256_set1_pd(std::numeric_limits<double>::infinity()), ninf = _mm256_sub_pd(_mm256_setzero_pd(), inf);
  __m256d x_lo = inf, x_hi = ninf, y_lo = inf, y_hi = ninf, z_lo = inf;
  int behind = 0;
  for (int half = 0; half < 2; ++half) {
    const __m256d pz = _mm256_set1_pd(half ? hi[2] : lo[2]);
    __m256d q[3];
    for (int r = 0; r < 3; ++r) {
      __m256d w = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(t[4 * r]), px), _mm256_mul_pd(_mm256_set1_pd(t[4 * r + 1]), py));
      w = _mm256_add_pd(_mm256_add_pd(w, _mm256_mul_pd(_mm256_set1_pd(t[4 * r + 2]), pz)), _mm256_set1_pd(t[4 * r + 3]));
      q[r] = _mm256_sub_pd(w, _mm256_set1_pd(v.position[r]));
    }
    const __m256d z = dot_avx2(q, v.forward);
    const __m256d su = _mm256_div_pd(dot_avx2(q, v.right), z), sv = _mm256_div_pd(dot_avx2(q, v.up), z);
    const __m256d x = _mm256_mul_pd(_mm256_add_pd(_mm256_div_pd(su, _mm256_set1_pd(v.half_u)), _mm256_set1_pd(0.5)),
                                    _mm256_set1_pd(v.width));
    const __m256d y = _mm256_mul_pd(_mm256_sub_pd(_mm256_set1_pd(0.5), _mm256_div_pd(sv, _mm256_set1_pd(v.half_v))),
                                    _mm256_set1_pd(v.height));
    // In front: z > 0 (false for NaN, as !(z > 0) in the scalar loop).
    const __m256d front = _mm256_cmp_pd(z, _mm256_setzero_pd(), _CMP_GT_OQ);
    behind += 4 - __builtin_popcount(static_cast<unsigned>(_mm256_movemask_pd(front)));
    // std::min(acc, x) keeps acc for a NaN x, as minpd(x, acc) does.
    x_lo = _mm256_min_pd(_mm256_blendv_pd(inf, x, front), x_lo);
    x_hi = _mm256_max_pd(_mm256_blendv_pd(ninf, x, front), x_hi);
    y_lo = _mm256_min_pd(_mm256_blendv_pd(inf, y, front), y_lo);
    y_hi = _mm256_max_pd(_mm256_blendv_pd(ninf, y, front), y_hi);
    z_lo = _mm256_min_pd(_mm256_blendv_pd(inf, z, front), z_lo);
  }
  *out = Rect{};
  if (behind == 8) return true;
  if (behind > 0) return false;
  alignas(32) double l[5][4];
  _mm256_store_pd(l[0], x_lo);
  _mm256_store_pd(l[1], x_hi);
  _mm256_store_pd(l[2], y_lo);
  _mm256_store_pd(l[3], y_hi);
  _mm256_store_pd(l[4], z_lo);
  auto least = [](const double* a) { return std::min(std::min(a[0], a[1]), std::min(a[2], a[3])); };
  auto most = [](const double* a) { return std::max(std::max(a[0], a[1]), std::max(a[2], a[3])); };
  const double x0 = least(l[0]), x1 = most(l[1]), y0 = least(l[2]), y1 = most(l[3]), z0 = least(l[4]);
  if (!(std::isfinite(x0) && std::isfinite(x1) && std::isfinite(y0) && std::isfinite(y1))) return false;
  mark_rect(x0, x1, y0, y1, z0, v.width, v.height, out);
  return true;
}

// Eight pixels a step; a row's last partial step blends the kept lanes
// into a full load and store when the row has room for it (the other lanes
// written back unchanged: one task owns the row), else one pixel a step.
// minps(z, pixel) is z < pixel ? z : pixel, std::min(pixel, z).
__attribute__((target("avx2"))) void fill_avx2(float* image, int width, const Rect& q) {
  const __m256 z = _mm256_set1_ps(q.z);
  const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  const int span = q.x1 + 1 - q.x0;
  float* row = image + static_cast<std::size_t>(q.y0) * width;
  if (span <= 8 && q.x0 + 8 <= width) {
    // The common rectangle: one masked step per row.
    const __m256 keep = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(span), lane));
    for (int y = q.y0; y <= q.y1; ++y, row += width) {
      const __m256 v = _mm256_loadu_ps(row + q.x0);
      _mm256_storeu_ps(row + q.x0, _mm256_blendv_ps(v, _mm256_min_ps(z, v), keep));
    }
    return;
  }
  for (int y = q.y0; y <= q.y1; ++y, row += width) {
    int x = q.x0;
    for (; x + 8 <= q.x1 + 1; x += 8) _mm256_storeu_ps(row + x, _mm256_min_ps(z, _mm256_loadu_ps(row + x)));
    const int left = q.x1 + 1 - x;
    if (left <= 0) continue;
    if (x + 8 <= width) {
      const __m256 keep = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(left), lane));
      const __m256 v = _mm256_loadu_ps(row + x);
      _mm256_storeu_ps(row + x, _mm256_blendv_ps(v, _mm256_min_ps(z, v), keep));
    } else {
      for (; x <= q.x1; ++x) row[x] = std::min(row[x], q.z);
    }
  }
}
#endif

}  // namespace

void mark(double x0, double x1, double y0, double y1, double z, int width, int height, Rect* out) {
  mark_rect(x0, x1, y0, y1, z, width, height, out);
}

Kernels kernels(simd::Level level) {
#if defined(ISOCAST_COVER_AVX2)
  if (level == simd::Level::Avx2) return {ortho_rects_avx2, perspective_rect_avx2, fill_avx2};
#endif
  (void)level;
  return {ortho_rects_sse2, perspective_rect_sse2, fill_sse2};
}

}  // namespace isocast::cover
