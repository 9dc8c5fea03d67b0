#include "render/composite.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <vector>

#include "render/camera.h"
#include "render/colour.h"
#include "render/shading_tables.h"

namespace isocast {

// The shading table depends only on the light and the observer (ch. 8.4):
// kept from the last re-composite, so a change of colour, opacity or cut
// planes does not rebuild its (kCells + 1)^2 nodes.
struct Compositor::Cache {
  std::mutex mutex;
  Vec3 to_light, to_observer;
  std::shared_ptr<const ShadingTable> table;

  std::shared_ptr<const ShadingTable> get(const Vec3& l, const Vec3& o) {
    const std::lock_guard<std::mutex> lock(mutex);
    const auto same = [](const Vec3& a, const Vec3& b) { return a.x == b.x && a.y == b.y && a.z == b.z; };
    if (!table || !same(l, to_light) || !same(o, to_observer)) {
      table = std::make_shared<const ShadingTable>(l, o);
      to_light = l;
      to_observer = o;
    }
    return table;
  }
};

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// One surface seen along a pixel's ray: a kept layer (shaded only when the
// blend reaches it: layer >= 0) or a cut face (coloured when found).
struct Fragment {
  float depth;
  float alpha;
  std::int32_t tissue;
  std::int32_t layer;  // -1: a cut face, rgb set
  float rgb[3];
};

// The camera's rays as affine maps of the image coordinates (u, v) in
// [-0.5, 0.5] (CONVENTIONS.md), read off Camera::ray_at: perspective
// dir = normalise(F + u A + v B) from a fixed origin; orthographic
// origin = P + u A + v B along F.
struct RayMap {
  bool perspective = false;
  Vec3 position, forward, a, b;
  double inv_w = 0, inv_h = 0;

  explicit RayMap(const Camera& c) : perspective(c.spec().projection == Projection::Perspective) {
    const double w = c.width(), h = c.height();
    inv_w = 1 / w;
    inv_h = 1 / h;
    forward = c.forward();
    // The unnormalised perspective direction: dir / dot(dir, F) = F + u A + v B.
    const auto point = [&](double x, double y) {
      const Ray r = c.ray_at(x, y);
      return perspective ? r.dir * (1 / dot(r.dir, forward)) : r.origin;
    };
    a = point(w, h / 2) - point(0, h / 2);
    b = point(w / 2, 0) - point(w / 2, h);
    position = perspective ? c.spec().position : point(w / 2, h / 2);
  }

  Ray ray(int x, int y) const {
    const double u = (x + 0.5) * inv_w - 0.5, v = 0.5 - (y + 0.5) * inv_h;
    if (!perspective) return {position + u * a + v * b, forward};
    const Vec3 d = forward + u * a + v * b;
    return {position, d * (1 / std::sqrt(dot(d, d)))};
  }
};

// Everything per scene the pixels share: the tables of ch. 8.4, 8.5.
struct Tables {
  RayMap rays;
  bool point_light = false;
  std::shared_ptr<const ShadingTable> shading;
  std::vector<PhongTable> phong;
  std::vector<ColourTable> colour;
  std::vector<float> opacity;   // 0 for a hidden tissue
  std::vector<ColourTable> plane_colour;
  std::vector<double> window_lo, window_scale;  // g = (value - lo) * scale
};

Vec3 to_light(const Scene& scene, const Camera& camera) {
  if (scene.light.type == LightType::Directional) return -normalize(scene.light.direction);
  return -camera.forward();  // head light: along the view from the eye
}

bool inside_tissue(const Tissue& t, double f) { return f >= t.iso && (!t.has_iso_high || f <= t.iso_high); }

class PixelCompositor {
 public:
  PixelCompositor(const LayerFrame& frame, const Scene& scene, const Tables& tables, const Field* field)
      : frame_(frame), scene_(scene), tables_(tables), field_(field) {
    fragments_.resize(scene.tissues.size() * (frame.layers + 1));
  }

  void run(int x, int y, std::uint8_t* out);

 private:
  NormalShade shade(float nx, float ny, float nz, const Ray& ray) const {
    if (!tables_.point_light) return tables_.shading->lookup(nx, ny, nz);
    // A point light at the eye (endoscopy, ch. 9.2): L = O = -ray
    // direction, so R.O = 2 (N.L)^2 - 1.
    const float ndotl = static_cast<float>(-(nx * ray.dir.x + ny * ray.dir.y + nz * ray.dir.z));
    return {ndotl, std::acos(std::clamp(2 * ndotl * ndotl - 1, -1.f, 1.f))};
  }
  bool kept(const Ray& ray, double* t0, double* t1, int* plane) const;
  void add_layers(std::size_t pix, double t0, double t1);
  void add_cut_faces(const Ray& ray, double t0, int plane);
  void shade_layer(std::size_t pix, const Ray& ray, Fragment* f) const;
  void blend(std::size_t pix, const Ray& ray, std::uint8_t* out);

  const LayerFrame& frame_;
  const Scene& scene_;
  const Tables& tables_;
  const Field* field_;
  std::vector<Fragment> fragments_;  // at most layers + 1 per tissue
  std::size_t count_ = 0;
};

// The part of the ray the cut planes keep: kept_interval (layers.h) with
// the same arithmetic, inline.
bool PixelCompositor::kept(const Ray& ray, double* t0, double* t1, int* plane) const {
  double lo = 0, hi = kInf;
  int entry = -1;
  const std::vector<CutPlane>& planes = scene_.cut_planes;
  for (std::size_t i = 0; i < planes.size(); ++i) {
    const double s0 = dot(ray.origin - planes[i].point, planes[i].normal);
    const double ds = dot(ray.dir, planes[i].normal);
    if (ds == 0) {
      if (s0 > 0) return false;
      continue;
    }
    const double t = -s0 / ds;
    if (ds < 0) {
      if (t > lo) {
        lo = t;
        entry = static_cast<int>(i);
      }
    } else {
      hi = std::min(hi, t);
    }
  }
  *t0 = lo;
  *t1 = hi;
  *plane = entry;
  return lo <= hi;
}

// Every kept layer of every visible tissue inside [t0, t1], as a fragment
// to shade once the blend reaches it.
void PixelCompositor::add_layers(std::size_t pix, double t0, double t1) {
  const std::size_t pixels = frame_.pixels();
  for (std::size_t t = 0; t < frame_.tissues.size(); ++t) {
    const float alpha = tables_.opacity[t];
    if (alpha <= 0) continue;
    const LayerBuffers& b = frame_.tissues[t];
    for (int l = 0; l < b.count[pix]; ++l) {
      const float d = b.depth[l * pixels + pix];
      if (d < t0 || d > t1) continue;  // removed by a cut plane
      Fragment& f = fragments_[count_++];  // fields one by one: no stack copy
      f.depth = d;
      f.alpha = alpha;
      f.tissue = static_cast<std::int32_t>(t);
      f.layer = l;
    }
  }
}

// A layer's colour: eq. 4.1 by tables (N.L and beta by the normal,
// S cos(beta)^n by beta), then the tissue's colour table.
void PixelCompositor::shade_layer(std::size_t pix, const Ray& ray, Fragment* f) const {
  const float* nf = &frame_.tissues[f->tissue].normal[3 * (f->layer * frame_.pixels() + pix)];
  const float g = tables_.phong[f->tissue].intensity(shade(nf[0], nf[1], nf[2], ray));
  tables_.colour[f->tissue].lookup(g, f->rgb);
}

// Where the kept region starts on a plane inside a tissue (F in the
// tissue's range there), the cut face: the field on the plane through the
// plane's window and colour (MPR), or the plane flat-shaded (ch. 8.7). The
// field is sampled only here, where a face can be drawn.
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
    const float alpha = tables_.opacity[t];
    if (alpha <= 0 || !inside_tissue(scene_.tissues[t], value)) continue;
    Fragment& f = fragments_[count_++];
    f.depth = static_cast<float>(t0);
    f.alpha = alpha;
    f.tissue = static_cast<std::int32_t>(t);
    f.layer = -1;
    if (cp.face == CutFace::Mpr) {
      const double g = (value - tables_.window_lo[plane]) * tables_.window_scale[plane];
      tables_.plane_colour[plane].lookup(static_cast<float>(g), f.rgb);
    } else {
      const NormalShade s = shade(static_cast<float>(n.x), static_cast<float>(n.y), static_cast<float>(n.z), ray);
      tables_.colour[t].lookup(tables_.phong[t].intensity(s), f.rgb);
    }
  }
}

float unit(float v) { return v <= 0 ? 0.f : (v >= 1 ? 1.f : v); }
std::uint8_t to_byte(float v) { return static_cast<std::uint8_t>(255 * unit(v) + 0.5f); }

// Fragments sorted by depth (stable: tissue order breaks ties), blended
// front to back: C += (1 - A) a c, A += (1 - A) a (fig. 9.3); a layer is
// shaded only when reached, none behind an opaque one.
void PixelCompositor::blend(std::size_t pix, const Ray& ray, std::uint8_t* out) {
  // Insertion sort: a handful of fragments, already in order per tissue.
  for (std::size_t i = 1; i < count_; ++i)
    for (std::size_t j = i; j > 0 && fragments_[j].depth < fragments_[j - 1].depth; --j)
      std::swap(fragments_[j], fragments_[j - 1]);
  float c[3] = {0, 0, 0}, alpha = 0;
  for (std::size_t i = 0; i < count_; ++i) {
    Fragment& f = fragments_[i];
    if (f.layer >= 0) shade_layer(pix, ray, &f);
    const float w = (1 - alpha) * f.alpha;
    for (int k = 0; k < 3; ++k) c[k] += w * f.rgb[k];
    alpha += w;
    if (alpha >= 1 - 1e-6f) break;
  }
  for (int k = 0; k < 3; ++k) out[k] = to_byte(c[k]);
  out[3] = to_byte(alpha);
}

void PixelCompositor::run(int x, int y, std::uint8_t* out) {
  count_ = 0;
  const std::size_t pix = static_cast<std::size_t>(y) * frame_.width + x;
  const Ray ray = tables_.rays.ray(x, y);
  double t0 = 0, t1 = kInf;
  int plane = -1;
  if (scene_.cut_planes.empty() || kept(ray, &t0, &t1, &plane)) {
    add_layers(pix, t0, t1);
    if (plane >= 0) add_cut_faces(ray, t0, plane);
  }
  blend(pix, ray, out);
}

bool needs_field(const Scene& scene) {
  for (const CutPlane& p : scene.cut_planes)
    if (p.face != CutFace::None) return true;
  return false;
}

}  // namespace

Compositor::Compositor(const Field* field) : field_(field), cache_(std::make_shared<Cache>()) {
  if (field_) {
    data_lo_ = field_->grid().min_value();
    data_hi_ = field_->grid().max_value();
    if (!(data_hi_ > data_lo_)) data_hi_ = data_lo_ + 1;
  }
}

Image8 Compositor::composite(const LayerFrame& frame, const Scene& scene, CompositeStats* stats) const {
  Image8 img;
  composite(frame, scene, &img, stats);
  return img;
}

void Compositor::composite(const LayerFrame& frame, const Scene& scene, Image8* out, CompositeStats* stats) const {
  const auto start = std::chrono::steady_clock::now();
  if (frame.width != scene.width || frame.height != scene.height || frame.tissues.size() != scene.tissues.size())
    throw std::invalid_argument("composite: the scene does not match the stored layers");
  if (!field_ && needs_field(scene))
    throw std::invalid_argument("cut_planes: drawing a cut face needs the volume");
  // The per-scene tables (ch. 8.4, 8.5). The observer in view coordinates
  // is (0, 0, -1) (ch. 8.4): O = -forward.
  const Camera camera(scene.camera, scene.width, scene.height);
  const bool point_light = scene.light.type == LightType::PointAtEye;
  Tables tables{RayMap(camera), point_light,
                point_light ? nullptr : cache_->get(to_light(scene, camera), -camera.forward()),
                {}, {}, {}, {}, {}, {}};
  for (const Tissue& ts : scene.tissues) {
    tables.phong.emplace_back(ts.shading);
    tables.colour.push_back(ColourTable::for_tissue(ts));
    tables.opacity.push_back(ts.visible && ts.opacity > 0 ? static_cast<float>(ts.opacity) : 0.f);
  }
  for (const CutPlane& p : scene.cut_planes) {
    tables.plane_colour.push_back(ColourTable::for_plane(p));
    const double lo = p.has_window ? p.window_lo : data_lo_, hi = p.has_window ? p.window_hi : data_hi_;
    tables.window_lo.push_back(lo);
    tables.window_scale.push_back(1 / (hi - lo));
  }
  // Every pixel is written: the storage is reused as it is.
  out->width = frame.width;
  out->height = frame.height;
  out->channels = 4;
  out->pixels.resize(frame.pixels() * 4);
  std::uint8_t* pixels = out->pixels.data();
  // Rows in parallel, one fragment list per task.
  tbb::parallel_for(tbb::blocked_range<int>(0, frame.height, 4), [&](const tbb::blocked_range<int>& rows) {
    PixelCompositor px(frame, scene, tables, field_);
    for (int y = rows.begin(); y < rows.end(); ++y)
      for (int x = 0; x < frame.width; ++x) px.run(x, y, pixels + 4 * (static_cast<std::size_t>(y) * frame.width + x));
  });
  if (stats)
    stats->composite_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace isocast
