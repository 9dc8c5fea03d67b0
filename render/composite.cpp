#include "render/composite.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "render/camera.h"
#include "render/colour.h"
#include "render/shading_tables.h"

namespace isocast {
namespace {

// One surface seen along a pixel's ray: a kept layer or a cut face.
struct Fragment {
  float depth;
  float rgb[3];
  float alpha;
};

// Everything per scene the pixels share: the tables of ch. 8.4, 8.5.
struct Tables {
  Camera camera;
  bool point_light = false;
  ShadingTable shading;
  std::vector<PhongTable> phong;
  std::vector<ColourTable> colour;
  std::vector<ColourTable> plane_colour;
  std::vector<double> window_lo, window_hi;
};

Vec3 to_light(const Scene& scene, const Camera& camera) {
  if (scene.light.type == LightType::Directional) return -normalize(scene.light.direction);
  return -camera.forward();  // head light: along the view from the eye
}

Tables make_tables(const Scene& scene, double data_lo, double data_hi) {
  const Camera camera(scene.camera, scene.width, scene.height);
  // The observer in view coordinates is (0, 0, -1) (ch. 8.4): O = -forward.
  Tables t{camera, scene.light.type == LightType::PointAtEye,
           ShadingTable(to_light(scene, camera), -camera.forward()), {}, {}, {}, {}, {}};
  for (const Tissue& ts : scene.tissues) {
    t.phong.emplace_back(ts.shading);
    t.colour.push_back(ColourTable::for_tissue(ts));
  }
  for (const CutPlane& p : scene.cut_planes) {
    t.plane_colour.push_back(ColourTable::for_plane(p));
    t.window_lo.push_back(p.has_window ? p.window_lo : data_lo);
    t.window_hi.push_back(p.has_window ? p.window_hi : data_hi);
  }
  return t;
}

bool inside_tissue(const Tissue& t, double f) { return f >= t.iso && (!t.has_iso_high || f <= t.iso_high); }

class PixelCompositor {
 public:
  PixelCompositor(const LayerFrame& frame, const Scene& scene, const Tables& tables, const Field* field)
      : frame_(frame), scene_(scene), tables_(tables), field_(field) {
    fragments_.reserve(scene.tissues.size() * (frame.layers + 1));
  }

  void run(std::size_t pix, std::uint8_t* out);

 private:
  NormalShade shade(const Vec3& n, const Ray& ray) const {
    if (!tables_.point_light) return tables_.shading.lookup(n);
    // A point light at the eye (endoscopy): L = O = -ray direction, so
    // R.O = 2 (N.L)^2 - 1.
    const double ndotl = -dot(n, ray.dir);
    return {static_cast<float>(ndotl), static_cast<float>(std::acos(std::clamp(2 * ndotl * ndotl - 1, -1.0, 1.0)))};
  }
  void add_layers(std::size_t pix, const Ray& ray, double t0, double t1);
  void add_cut_faces(const Ray& ray, double t0, int plane);

  const LayerFrame& frame_;
  const Scene& scene_;
  const Tables& tables_;
  const Field* field_;
  std::vector<Fragment> fragments_;
};

// Every kept layer of every visible tissue inside [t0, t1], shaded (eq. 4.1
// by tables) and coloured.
void PixelCompositor::add_layers(std::size_t pix, const Ray& ray, double t0, double t1) {
  const std::size_t pixels = frame_.pixels();
  for (std::size_t t = 0; t < frame_.tissues.size(); ++t) {
    const Tissue& ts = scene_.tissues[t];
    if (!ts.visible || ts.opacity <= 0) continue;
    const LayerBuffers& b = frame_.tissues[t];
    for (int l = 0; l < b.count[pix]; ++l) {
      const std::size_t at = l * pixels + pix;
      const double d = b.depth[at];
      if (d < t0 || d > t1) continue;  // removed by a cut plane
      const float* nf = &b.normal[3 * at];
      const float g = tables_.phong[t].intensity(shade({nf[0], nf[1], nf[2]}, ray));
      Fragment f{static_cast<float>(d), {}, static_cast<float>(ts.opacity)};
      tables_.colour[t].lookup(g, f.rgb);
      fragments_.push_back(f);
    }
  }
}

// Where the kept region starts on a plane inside a tissue (F in the
// tissue's range there), the cut face: the field on the plane through the
// plane's window and colour (MPR), or the plane flat-shaded (ch. 8.7).
void PixelCompositor::add_cut_faces(const Ray& ray, double t0, int plane) {
  const CutPlane& cp = scene_.cut_planes[plane];
  if (cp.face == CutFace::None) return;
  const Grid& grid = field_->grid();
  const Vec3 p = grid.to_index.transform_point(ray.origin + t0 * ray.dir);
  constexpr double kTol = 1e-9;
  if (p.x < -kTol || p.y < -kTol || p.z < -kTol || p.x > grid.nx - 1 + kTol || p.y > grid.ny - 1 + kTol ||
      p.z > grid.nz - 1 + kTol)
    return;  // outside the data
  const double value = field_->value(p);
  Vec3 n = cp.normal;
  if (dot(n, ray.dir) > 0) n = -n;
  for (std::size_t t = 0; t < scene_.tissues.size(); ++t) {
    const Tissue& ts = scene_.tissues[t];
    if (!ts.visible || ts.opacity <= 0 || !inside_tissue(ts, value)) continue;
    Fragment f{static_cast<float>(t0), {}, static_cast<float>(ts.opacity)};
    if (cp.face == CutFace::Mpr) {
      const double g = (value - tables_.window_lo[plane]) / (tables_.window_hi[plane] - tables_.window_lo[plane]);
      tables_.plane_colour[plane].lookup(static_cast<float>(g), f.rgb);
    } else {
      tables_.colour[t].lookup(tables_.phong[t].intensity(shade(n, ray)), f.rgb);
    }
    fragments_.push_back(f);
  }
}

// Fragments sorted by depth (stable: tissue order breaks ties), blended
// front to back: C += (1 - A) a c, A += (1 - A) a (fig. 9.3).
void PixelCompositor::run(std::size_t pix, std::uint8_t* out) {
  fragments_.clear();
  const Ray ray = tables_.camera.ray(static_cast<int>(pix % frame_.width), static_cast<int>(pix / frame_.width));
  double t0, t1;
  int plane = -1;
  if (kept_interval(ray, scene_.cut_planes, &t0, &t1, &plane)) {
    add_layers(pix, ray, t0, t1);
    if (plane >= 0) add_cut_faces(ray, t0, plane);
  }
  // Insertion sort: a handful of fragments, already in order per tissue.
  for (std::size_t i = 1; i < fragments_.size(); ++i)
    for (std::size_t j = i; j > 0 && fragments_[j].depth < fragments_[j - 1].depth; --j)
      std::swap(fragments_[j], fragments_[j - 1]);
  float c[3] = {0, 0, 0}, alpha = 0;
  for (const Fragment& f : fragments_) {
    const float w = (1 - alpha) * f.alpha;
    for (int k = 0; k < 3; ++k) c[k] += w * f.rgb[k];
    alpha += w;
    if (alpha >= 1 - 1e-6f) break;
  }
  for (int k = 0; k < 3; ++k) out[k] = static_cast<std::uint8_t>(std::lround(255 * std::clamp(c[k], 0.f, 1.f)));
  out[3] = static_cast<std::uint8_t>(std::lround(255 * std::clamp(alpha, 0.f, 1.f)));
}

bool needs_field(const Scene& scene) {
  for (const CutPlane& p : scene.cut_planes)
    if (p.face != CutFace::None) return true;
  return false;
}

}  // namespace

Compositor::Compositor(const Field* field) : field_(field) {
  if (field_) {
    data_lo_ = field_->grid().min_value();
    data_hi_ = field_->grid().max_value();
    if (!(data_hi_ > data_lo_)) data_hi_ = data_lo_ + 1;
  }
}

Image8 Compositor::composite(const LayerFrame& frame, const Scene& scene, CompositeStats* stats) const {
  const auto start = std::chrono::steady_clock::now();
  if (frame.width != scene.width || frame.height != scene.height || frame.tissues.size() != scene.tissues.size())
    throw std::invalid_argument("composite: the scene does not match the stored layers");
  if (!field_ && needs_field(scene))
    throw std::invalid_argument("cut_planes: drawing a cut face needs the volume");
  const Tables tables = make_tables(scene, data_lo_, data_hi_);
  Image8 img;
  img.width = frame.width;
  img.height = frame.height;
  img.channels = 4;
  img.pixels.assign(frame.pixels() * 4, 0);
  tbb::parallel_for(tbb::blocked_range<int>(0, frame.height, 8), [&](const tbb::blocked_range<int>& rows) {
    PixelCompositor px(frame, scene, tables, field_);
    for (int y = rows.begin(); y < rows.end(); ++y)
      for (int x = 0; x < frame.width; ++x) {
        const std::size_t pix = static_cast<std::size_t>(y) * frame.width + x;
        px.run(pix, &img.pixels[4 * pix]);
      }
  });
  if (stats)
    stats->composite_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  return img;
}

}  // namespace isocast
