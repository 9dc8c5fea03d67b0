#include "render/scene.h"

#include <algorithm>
#include <limits>

namespace isocast {

float default_iso(const Grid& grid) {
  const float lo = grid.min_value(), hi = grid.max_value();
  if (lo < 400.f && hi > 400.f) return 400.f;
  return 0.5f * (lo + hi);
}

bool same_view(const CameraSpec& a, const CameraSpec& b) {
  return a.projection == b.projection && a.position == b.position && a.look_at == b.look_at &&
         a.up == b.up && a.height_mm == b.height_mm && a.fov_deg == b.fov_deg;
}

bool same_cuts(const std::vector<CutPlane>& a, const std::vector<CutPlane>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (a[i].point != b[i].point || a[i].normal != b[i].normal) return false;
  return true;
}

void resolve_grey(Scene* scene, bool monochrome1) {
  for (CutPlane& p : scene->cut_planes)
    if (!p.invert) p.invert = monochrome1;
}

Scene default_scene(const Grid& grid, float iso) {
  // The grid box's world bounding box (any affine: all eight corners).
  constexpr double kInf = std::numeric_limits<double>::infinity();
  Vec3 lo{kInf, kInf, kInf}, hi{-kInf, -kInf, -kInf};
  for (int corner = 0; corner < 8; ++corner) {
    const Vec3 p = grid.to_world.transform_point(
        {(corner & 1) ? grid.nx - 1.0 : 0.0, (corner & 2) ? grid.ny - 1.0 : 0.0,
         (corner & 4) ? grid.nz - 1.0 : 0.0});
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[a]);
      hi[a] = std::max(hi[a], p[a]);
    }
  }
  const Vec3 centre = (lo + hi) * 0.5;
  const Vec3 size = hi - lo;
  Scene s;
  Tissue surface;
  surface.iso = iso;
  surface.name = "surface";
  s.tissues.push_back(surface);
  // Anterior view: forward +P (LPS y), up +S (LPS z), right = +L.
  CameraSpec& cam = s.camera;
  cam.projection = Projection::Orthographic;
  cam.look_at = centre;
  cam.position = centre - Vec3{0, 1, 0} * (size.y + std::max(size.x, size.z) + 10);
  cam.up = {0, 0, 1};
  const double aspect = static_cast<double>(s.width) / s.height;
  cam.height_mm = 1.05 * std::max({size.z, size.x / aspect, 1.0});
  return s;
}

}  // namespace isocast
