#include "render/coverage_raster.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>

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
__attribute__((target("avx2"))) void ortho_rects_avx2(const Ortho& view, const Bricks& bricks,
                                                      const std::array<int, 3>* m, std::size_t n, Rect* out) {
  const __m256d sign = _mm256_set1_pd(-0.0);
  __m256d axis[3], axis_abs[3];
  for (int a = 0; a < 3; ++a) {
    axis[a] = _mm256_setr_pd(view.axis[a][0], view.axis[a][1], view.axis[a][2], 0);
    axis_abs[a] = _mm256_andnot_pd(sign, axis[a]);
  }
  const __m256d origin = _mm256_setr_pd(view.origin[0], view.origin[1], view.origin[2], 0);
  // x and y: std::clamp(v, a, b) is min(max(v, a), b) with v kept on ties
  // and NaN; maxpd / minpd return their second operand then.
  const __m128d half_px = _mm_set1_pd(0.5), margin = _mm_set1_pd(kMarginPx);
  const __m128d size = _mm_setr_pd(view.width, view.height);
  const __m128d lo_min = _mm_set1_pd(-1.0), lo_max = _mm_add_pd(size, _mm_set1_pd(1.0)), hi_min = _mm_set1_pd(-2.0);
  for (std::size_t i = 0; i < n; ++i) {
    double lo[3], hi[3];
    brick_box(bricks, m[i], lo, hi);
    __m256d p = origin, e = _mm256_setzero_pd();
    for (int a = 0; a < 3; ++a) {
      p = _mm256_add_pd(p, _mm256_mul_pd(axis[a], _mm256_set1_pd(0.5 * (lo[a] + hi[a]))));
      e = _mm256_add_pd(e, _mm256_mul_pd(axis_abs[a], _mm256_set1_pd(0.5 * (hi[a] - lo[a]))));
    }
    const __m256d near = _mm256_sub_pd(p, e), far = _mm256_add_pd(p, e);
    __m128d l = _mm_sub_pd(_mm_sub_pd(_mm256_castpd256_pd128(near), margin), half_px);
    l = _mm_min_pd(lo_max, _mm_max_pd(lo_min, l));
    __m128d h = _mm_sub_pd(_mm_add_pd(_mm256_castpd256_pd128(far), margin), half_px);
    h = _mm_min_pd(size, _mm_max_pd(hi_min, h));
    const __m128i li = _mm_cvttpd_epi32(_mm_round_pd(l, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC));
    const __m128i hi_ = _mm_cvttpd_epi32(_mm_round_pd(h, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
    const int px0 = std::max(_mm_cvtsi128_si32(li), 0), py0 = std::max(_mm_extract_epi32(li, 1), 0);
    const int px1 = std::min(_mm_cvtsi128_si32(hi_), view.width - 1);
    const int py1 = std::min(_mm_extract_epi32(hi_, 1), view.height - 1);
    out[i] = Rect{};
    if (px0 > px1 || py0 > py1) continue;
    out[i] = {px0, px1, py0, py1, depth_below(_mm_cvtsd_f64(_mm256_extractf128_pd(near, 1)))};
  }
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
  if (level == simd::Level::Avx2) return {ortho_rects_avx2, fill_avx2};
#endif
  (void)level;
  return {ortho_rects_sse2, fill_sse2};
}

}  // namespace isocast::cover
