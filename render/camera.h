// Pinhole and parallel cameras exactly as CONVENTIONS.md ("Camera and
// pixels"): world space is LPS mm, rays go through pixel centres.
#pragma once

#include "core/geometry.h"

namespace isocast {

enum class Projection { Orthographic, Perspective };

struct CameraSpec {
  Projection projection = Projection::Orthographic;
  Vec3 position{0, 0, -100};
  Vec3 look_at{0, 0, 0};
  Vec3 up{0, -1, 0};
  double height_mm = 100;  // orthographic: the view's height
  double fov_deg = 45;     // perspective: vertical field of view, (0, 180)
};

// A world ray: origin + t * dir, |dir| = 1, t in mm.
struct Ray {
  Vec3 origin;
  Vec3 dir;
};

class Camera {
 public:
  // Throws std::invalid_argument naming the field ("camera.up", ...) when
  // the spec is degenerate or the image size is not positive.
  Camera(const CameraSpec& spec, int width, int height);

  Ray ray(int px, int py) const { return ray_at(px + 0.5, py + 0.5); }
  // A ray through any image point (x, y in pixels, (0, 0) the top-left corner).
  Ray ray_at(double x, double y) const;
  // The inverse: the image point (x, y as ray_at takes them) whose ray
  // passes through world point p; returns p's depth along forward() from
  // the camera position (perspective: x and y are valid only for depth > 0).
  double image_point(const Vec3& p, double* x, double* y) const;

  const CameraSpec& spec() const { return spec_; }
  int width() const { return width_; }
  int height() const { return height_; }
  const Vec3& forward() const { return forward_; }
  const Vec3& right() const { return right_; }
  const Vec3& up() const { return up_; }
  // image_point's scales: x = (su / half_extent_u() + 0.5) width, y = (0.5 -
  // sv / half_extent_v()) height, su and sv over the depth (perspective).
  double half_extent_u() const { return half_extent_u_; }
  double half_extent_v() const { return half_extent_v_; }

 private:
  CameraSpec spec_;
  int width_, height_;
  Vec3 forward_, right_, up_;
  double half_extent_u_ = 0, half_extent_v_ = 0;  // 2x: full width/height factors
};

}  // namespace isocast
