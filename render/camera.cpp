#include "render/camera.h"

#include <cmath>
#include <numbers>
#include <stdexcept>

namespace isocast {
namespace {

bool finite(const Vec3& v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

}  // namespace

Camera::Camera(const CameraSpec& spec, int width, int height)
    : spec_(spec), width_(width), height_(height) {
  if (width <= 0) throw std::invalid_argument("width: must be positive");
  if (height <= 0) throw std::invalid_argument("height: must be positive");
  if (!finite(spec.position)) throw std::invalid_argument("camera.position: must be finite");
  if (!finite(spec.look_at)) throw std::invalid_argument("camera.look_at: must be finite");
  if (!finite(spec.up)) throw std::invalid_argument("camera.up: must be finite");
  const Vec3 view = spec.look_at - spec.position;
  if (!(length(view) > 0))
    throw std::invalid_argument("camera.look_at: must differ from camera.position");
  // Camera frame (CONVENTIONS.md): forward, right = forward x up, up' = right x forward.
  forward_ = normalize(view);
  const Vec3 r = cross(forward_, spec.up);
  if (!(length(r) > 1e-12 * length(spec.up)) || !(length(spec.up) > 0))
    throw std::invalid_argument("camera.up: must not be zero or parallel to the view direction");
  right_ = normalize(r);
  up_ = cross(right_, forward_);
  const double aspect = static_cast<double>(width) / height;
  if (spec.projection == Projection::Orthographic) {
    if (!(spec.height_mm > 0) || !std::isfinite(spec.height_mm))
      throw std::invalid_argument("camera.height_mm: must be positive");
    half_extent_v_ = spec.height_mm;  // origin offset = v * height_mm
    half_extent_u_ = spec.height_mm * aspect;
  } else {
    if (!(spec.fov_deg > 0 && spec.fov_deg < 180))
      throw std::invalid_argument("camera.fov_deg: must be in (0, 180)");
    const double tan_half = std::tan(spec.fov_deg * std::numbers::pi / 360.0);
    half_extent_v_ = 2 * tan_half;  // direction offset = 2 v tan(fov/2)
    half_extent_u_ = 2 * tan_half * aspect;
  }
}

Ray Camera::ray_at(double x, double y) const {
  // Pixel centre to (u, v) in [-0.5, 0.5], v up (CONVENTIONS.md).
  const double u = x / width_ - 0.5;
  const double v = 0.5 - y / height_;
  if (spec_.projection == Projection::Orthographic)
    return {spec_.position + (u * half_extent_u_) * right_ + (v * half_extent_v_) * up_, forward_};
  return {spec_.position,
          normalize(forward_ + (u * half_extent_u_) * right_ + (v * half_extent_v_) * up_)};
}

double Camera::image_point(const Vec3& p, double* x, double* y) const {
  // ray_at solved for (u, v): orthographic, p - position = u hu right + v hv up
  // + t forward; perspective, the same over the depth (right, up, forward
  // orthonormal).
  const Vec3 q = p - spec_.position;
  const double z = dot(q, forward_);
  double su = dot(q, right_), sv = dot(q, up_);
  if (spec_.projection == Projection::Perspective) {
    su /= z;
    sv /= z;
  }
  *x = (su / half_extent_u_ + 0.5) * width_;
  *y = (0.5 - sv / half_extent_v_) * height_;
  return z;
}

}  // namespace isocast
