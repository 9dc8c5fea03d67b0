// The frame coverage's two kernels (LayerRenderer's cast_coverage): a
// box's conservative rectangle of pixels and least depth, and the min of a
// depth into a rectangle of a least-depth image. Each has a baseline
// (SSE2) version and an AVX2 one chosen at run time (core/simd.h); both
// give the same bits.
#pragma once

#include <array>
#include <cstddef>

#include "core/simd.h"

namespace isocast::cover {

// The pixels whose centre (px + 0.5, py + 0.5) lies in an image rectangle
// widened by half a pixel, and the least depth z (rounded down to a float,
// less a margin for the rounding of z itself). None: x0 > x1.
struct Rect {
  int x0 = 1, x1 = 0, y0 = 1, y1 = 0;
  float z = 0;
};

// The rectangle of [x0, x1] x [y0, y1] (image pixels) at depth z in an image
// of width x height pixels; *out unchanged when no pixel is in it.
void mark(double x0, double x1, double y0, double y1, double z, int width, int height, Rect* out);

// An orthographic view: image x, y and depth z are affine in index space,
// (x, y, z) = origin + sum over axes a of axis[a] * p_a.
struct Ortho {
  double origin[3];
  double axis[3][3];
  int width, height;
};

// A perspective view of an index-space grid: to_world's rows (3 x 4) and
// the camera's position, frame and scales (Camera::image_point).
struct Perspective {
  double to_world[12];
  double position[3], forward[3], right[3], up[3];
  double half_u, half_v;
  int width, height;
};

// Bricks of `edge` cells: brick m's box is [m edge - widen, min((m + 1)
// edge, cells) + widen] on each axis (index space).
struct Bricks {
  int edge;
  int cells[3];
  double widen;
};

// The two kernels at one SIMD level (resolve once per frame).
struct Kernels {
  // The rectangles of n bricks' boxes, out[i] for brick m[i]: the box's
  // centre's image +- the absolute column sums, at the depth of its nearest
  // corner.
  void (*ortho_rects)(const Ortho& view, const Bricks& bricks, const std::array<int, 3>* m, std::size_t n,
                      Rect* out);
  // The rectangle of one brick's box in a perspective view, its eight
  // corners projected as Camera::image_point(Mat4::transform_point(p))
  // does; false when a corner is not in front of the camera while another
  // is (then every pixel is walked from its start); none when all are
  // behind it.
  bool (*perspective_rect)(const Perspective& view, const Bricks& bricks, const std::array<int, 3>& m, Rect* out);
  // image[y * width + x] = min(image[...], q.z) over the rectangle's pixels
  // (as std::min(pixel, q.z)).
  void (*fill)(float* image, int width, const Rect& q);
};
Kernels kernels(simd::Level level = simd::active());

}  // namespace isocast::cover
