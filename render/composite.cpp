#include "render/composite.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <vector>

#include "render/camera.h"
#include "render/colour.h"
#include "render/shading_tables.h"

namespace isocast {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// One surface seen along a pixel's ray: a kept layer (shaded only when the
// blend reaches it: layer >= 0) or a cut face (layer -1, coloured when
// reached from the field on the plane, one value per pixel).
struct Fragment {
  float depth;
  std::int16_t tissue;
  std::int8_t layer;
  std::int8_t plane;  // a cut face's plane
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

// What a frame's layers in depth order depend on: its content and the view
// (the rays, for the shading of a point light).
struct GeometryKey {
  std::uint64_t generation = 0;
  CameraSpec camera;

  GeometryKey(const LayerFrame& frame, const Scene& scene) : generation(frame.generation), camera(scene.camera) {}
  bool operator==(const GeometryKey& o) const { return generation == o.generation && same_view(camera, o.camera); }
};

// The part of a pixel's ray the cut planes keep, [t0, t1] (kept), the
// plane it enters through (-1: none) and, where that point is inside the
// data, the field there (has_value).
struct PixelClip {
  double t0, t1, value;
  std::int32_t plane;
  bool kept, has_value;
};

// What the layers' N.L and beta depend on besides the normals.
struct LightKey {
  LightType type = LightType::Head;
  Vec3 to_light, to_observer;
  bool operator==(const LightKey& o) const {
    return type == o.type && to_light == o.to_light && to_observer == o.to_observer;
  }
};

}  // namespace

// One frame's layers of every tissue, per pixel in depth order (the
// geometry stage of fig. 8.6), and, for one light, each layer's N.L and
// beta (the shading stage). A change of colour, opacity, visibility,
// shading parameters or cut planes re-composites from these: the planes
// clip the ordered list and add their faces, with no sorting and, for the
// same light, no normal look-up.
struct Compositor::Prepared {
  GeometryKey key;
  std::size_t capacity = 0;          // per pixel: tissues x layers
  std::vector<std::uint8_t> count;   // per pixel
  std::vector<Fragment> fragments;   // pixel p's at p * capacity: every tissue's layers, hidden ones too
  bool lit = false;                  // shade holds `light`'s values
  LightKey light, last_light;
  std::vector<NormalShade> shade;  // per fragment, NaN N.L: not looked up yet
  // The clipping stage, for one list of cut planes (kept the second time
  // in a row it is composited): per pixel the kept ray part and the field
  // where its cut face would be.
  bool clipped = false;
  std::vector<CutPlane> clip_planes, last_planes;
  std::vector<PixelClip> clip;

  explicit Prepared(GeometryKey k) : key(std::move(k)) {}
  // Pixel p's layers into its slots (and their shading marked unknown).
  template <class Gatherer>
  void gather(Gatherer& px, const LayerFrame& frame, std::size_t p) {
    std::size_t n = 0;
    const auto* f = px.layers(static_cast<int>(p % frame.width), static_cast<int>(p / frame.width), &n);
    std::copy(f, f + n, fragments.begin() + static_cast<std::ptrdiff_t>(p * capacity));
    count[p] = static_cast<std::uint8_t>(n);
    if (!shade.empty())
      for (std::size_t i = 0; i < capacity; ++i) shade[p * capacity + i].ndotl = std::numeric_limits<float>::quiet_NaN();
  }
};

namespace {
// The shading table depends only on the light and the observer (ch. 8.4):
// the last few of the process are kept, most recent first, so a change of
// colour, opacity or cut planes, or a new Compositor (one per render in the
// service), for a light and observer seen before builds none of its
// (kCells + 1)^2 nodes.
std::shared_ptr<const ShadingTable> shared_shading_table(const Vec3& l, const Vec3& o) {
  constexpr std::size_t kKept = 8;  // about 0.5 MB each
  struct Entry {
    Vec3 l, o;
    std::shared_ptr<const ShadingTable> table;
  };
  static std::mutex mutex;
  static std::vector<Entry> recent;
  {
    const std::lock_guard<std::mutex> lock(mutex);
    for (std::size_t i = 0; i < recent.size(); ++i)
      if (recent[i].l == l && recent[i].o == o) {
        std::rotate(recent.begin(), recent.begin() + i, recent.begin() + i + 1);
        return recent.front().table;
      }
  }
  auto table = std::make_shared<const ShadingTable>(l, o);  // built unlocked
  const std::lock_guard<std::mutex> lock(mutex);
  recent.insert(recent.begin(), Entry{l, o, table});
  if (recent.size() > kKept) recent.pop_back();
  return table;
}
}  // namespace

// What a Compositor keeps between composites: the prepared stages, built
// the second time in a row the same frame and view are composited (a frame
// composited once is composited directly), and the data range. (Shading
// tables are kept process-wide: shared_shading_table.)
struct Compositor::Cache {
  std::mutex mutex;
  std::unique_ptr<Prepared> prepared;       // out of here while a composite uses it
  std::unique_ptr<GeometryKey> last_geometry;  // of the last composite
  bool has_range = false;
  double data_lo = 0, data_hi = 1;

  // The default MPR window, the data's range: found the first time a face
  // needs it (a pass over every sample).
  void data_range(const Grid& grid, double* lo, double* hi) {
    const std::lock_guard<std::mutex> lock(mutex);
    if (!has_range) {
      if (!grid.empty())
        grid.visit([&](const auto* v) {
          const auto mm = std::minmax_element(v, v + grid.size());
          data_lo = *mm.first;
          data_hi = *mm.second;
        });
      if (!(data_hi > data_lo)) data_hi = data_lo + 1;
      has_range = true;
    }
    *lo = data_lo;
    *hi = data_hi;
  }
};

namespace {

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

float unit(float v) { return v <= 0 ? 0.f : (v >= 1 ? 1.f : v); }
std::uint8_t to_byte(float v) { return static_cast<std::uint8_t>(255 * unit(v) + 0.5f); }

// Front to back: C += (1 - A) a c, A += (1 - A) a (fig. 9.3).
struct Blend {
  float c[3] = {0, 0, 0}, alpha = 0;
  // False once opaque: nothing behind is seen (or shaded).
  bool add(float a, const float* rgb) {
    const float w = (1 - alpha) * a;
    for (int k = 0; k < 3; ++k) c[k] += w * rgb[k];
    alpha += w;
    return alpha < 1 - 1e-6f;
  }
  void write(std::uint8_t* out) const {
    for (int k = 0; k < 3; ++k) out[k] = to_byte(c[k]);
    out[3] = to_byte(alpha);
  }
};

// Finds a pixel's fragments (the geometry stage) and blends them (the
// shading and colour stages), directly or from a Prepared.
class PixelCompositor {
 public:
  // all_tissues: fragments of hidden tissues too (a Prepared's).
  PixelCompositor(const LayerFrame& frame, const Scene& scene, const Tables& tables, const Field* field,
                  bool all_tissues = false)
      : frame_(frame), scene_(scene), tables_(tables), field_(field), all_(all_tissues) {
    fragments_.resize(scene.tissues.size() * (frame.layers + 1));
  }

  // Directly: the pixel's kept layers and cut faces, sorted, blended.
  void composite(int x, int y, std::uint8_t* out);
  // Every layer of every tissue of pixel (x, y), unclipped, in depth order.
  const Fragment* layers(int x, int y, std::size_t* count);
  // From a Prepared's ordered layers (shade: theirs, looked up where NaN
  // and stored; null: looked up, not kept): clipped by the planes, the cut
  // faces put where the sort would put them.
  // clip: the pixel's clipping stage, read (fill false) or computed and
  // written (fill true); null: computed.
  void composite_ordered(int x, int y, const Fragment* ordered, std::size_t count, NormalShade* shade,
                         PixelClip* clip, bool fill, std::uint8_t* out);

 private:
  NormalShade shade(float nx, float ny, float nz, const Ray& ray) const {
    if (!tables_.point_light) return tables_.shading->lookup(nx, ny, nz);
    // A point light at the eye (endoscopy, ch. 9.2): L = O = -ray
    // direction, so R.O = 2 (N.L)^2 - 1.
    const float ndotl = static_cast<float>(-(nx * ray.dir.x + ny * ray.dir.y + nz * ray.dir.z));
    return {ndotl, std::acos(std::clamp(2 * ndotl * ndotl - 1, -1.f, 1.f))};
  }
  NormalShade layer_shade(std::size_t pix, const Ray& ray, const Fragment& f) const {
    const float* n = &frame_.tissues[f.tissue].normal[3 * (f.layer * frame_.pixels() + pix)];
    return shade(n[0], n[1], n[2], ray);
  }
  void layer_rgb(const NormalShade& s, const Fragment& f, float* rgb) const {
    tables_.colour[f.tissue].lookup(tables_.phong[f.tissue].intensity(s), rgb);
  }
  void face_rgb(const Ray& ray, const Fragment& f, float* rgb) const;
  void add_layers(std::size_t pix, double t0, double t1);
  bool sample_face(const Ray& ray, double t0, double* value) const;
  void add_cut_faces(double t0, int plane, double value);
  void sort();

  const LayerFrame& frame_;
  const Scene& scene_;
  const Tables& tables_;
  const Field* field_;
  const bool all_;
  std::vector<Fragment> fragments_;  // at most layers + 1 per tissue
  std::size_t count_ = 0;
  double face_value_ = 0;  // the field where this pixel's cut face is
};

// Every kept layer of every visible tissue (every tissue: all_) inside
// [t0, t1].
void PixelCompositor::add_layers(std::size_t pix, double t0, double t1) {
  const std::size_t pixels = frame_.pixels();
  for (std::size_t t = 0; t < frame_.tissues.size(); ++t) {
    if (!all_ && tables_.opacity[t] <= 0) continue;
    const LayerBuffers& b = frame_.tissues[t];
    for (int l = 0; l < b.count[pix]; ++l) {
      const float d = b.depth[l * pixels + pix];
      if (d < t0 || d > t1) continue;  // removed by a cut plane
      Fragment& f = fragments_[count_++];  // fields one by one: no stack copy
      f.depth = d;
      f.tissue = static_cast<std::int16_t>(t);
      f.layer = static_cast<std::int8_t>(l);
    }
  }
}

// The field where the kept region starts on a plane, when that point is
// inside the data. Sampled only where a face can be drawn.
bool PixelCompositor::sample_face(const Ray& ray, double t0, double* value) const {
  const Grid& grid = field_->grid();
  const Vec3 p = grid.to_index.transform_point(ray.origin + t0 * ray.dir);
  constexpr double kTol = 1e-9;
  if (p.x < -kTol || p.y < -kTol || p.z < -kTol || p.x > grid.nx - 1 + kTol || p.y > grid.ny - 1 + kTol ||
      p.z > grid.nz - 1 + kTol)
    return false;  // outside the data
  *value = field_->value(p);
  return true;
}

// Where the kept region starts on a plane inside a tissue (F in the
// tissue's range there), the cut face of each visible such tissue.
void PixelCompositor::add_cut_faces(double t0, int plane, double value) {
  if (scene_.cut_planes[plane].face == CutFace::None) return;
  face_value_ = value;
  for (std::size_t t = 0; t < scene_.tissues.size(); ++t) {
    if (tables_.opacity[t] <= 0 || !inside_tissue(scene_.tissues[t], value)) continue;
    Fragment& f = fragments_[count_++];
    f.depth = static_cast<float>(t0);
    f.tissue = static_cast<std::int16_t>(t);
    f.layer = -1;
    f.plane = static_cast<std::int8_t>(plane);
  }
}

// A cut face's colour: the field on the plane through the plane's window
// and colour (MPR), or the plane flat-shaded in the tissue's colour (ch. 8.7).
void PixelCompositor::face_rgb(const Ray& ray, const Fragment& f, float* rgb) const {
  const CutPlane& cp = scene_.cut_planes[f.plane];
  if (cp.face == CutFace::Mpr) {
    const double g = (face_value_ - tables_.window_lo[f.plane]) * tables_.window_scale[f.plane];
    tables_.plane_colour[f.plane].lookup(static_cast<float>(g), rgb);
    return;
  }
  Vec3 n = cp.normal;
  if (dot(n, ray.dir) > 0) n = -n;
  const NormalShade s = shade(static_cast<float>(n.x), static_cast<float>(n.y), static_cast<float>(n.z), ray);
  tables_.colour[f.tissue].lookup(tables_.phong[f.tissue].intensity(s), rgb);
}

// By depth, stable (tissue order breaks ties, faces after layers): an
// insertion sort of a handful of fragments, already in order per tissue.
void PixelCompositor::sort() {
  for (std::size_t i = 1; i < count_; ++i)
    for (std::size_t j = i; j > 0 && fragments_[j].depth < fragments_[j - 1].depth; --j)
      std::swap(fragments_[j], fragments_[j - 1]);
}

// A layer is shaded (eq. 4.1 by tables: N.L and beta by the normal,
// S cos(beta)^n by beta, then the tissue's colour table) only when the
// blend reaches it, none behind an opaque one.
void PixelCompositor::composite(int x, int y, std::uint8_t* out) {
  count_ = 0;
  const std::size_t pix = static_cast<std::size_t>(y) * frame_.width + x;
  const bool planes = !scene_.cut_planes.empty();
  if (!planes) {
    // No plane: the pixel's layers alone, and no ray for a pixel without
    // any (the background: most pixels of most frames).
    add_layers(pix, 0, kInf);
    if (count_ == 0) {
      Blend().write(out);
      return;
    }
  }
  const Ray ray = tables_.rays.ray(x, y);
  double t0 = 0, t1 = kInf;
  int plane = -1;
  if (planes && kept_interval(ray, scene_.cut_planes, &t0, &t1, &plane)) {
    add_layers(pix, t0, t1);
    double value;
    if (plane >= 0 && scene_.cut_planes[plane].face != CutFace::None && sample_face(ray, t0, &value))
      add_cut_faces(t0, plane, value);
  }
  sort();
  Blend blend;
  for (std::size_t i = 0; i < count_; ++i) {
    const Fragment& f = fragments_[i];
    float rgb[3];
    if (f.layer >= 0) layer_rgb(layer_shade(pix, ray, f), f, rgb);
    else face_rgb(ray, f, rgb);
    if (!blend.add(tables_.opacity[f.tissue], rgb)) break;
  }
  blend.write(out);
}

const Fragment* PixelCompositor::layers(int x, int y, std::size_t* count) {
  count_ = 0;
  add_layers(static_cast<std::size_t>(y) * frame_.width + x, -kInf, kInf);
  sort();
  *count = count_;
  return fragments_.data();
}

// The same blend order as composite(): the ordered layers inside [t0, t1],
// and the faces (all at depth t0 in float) after the layers of depth <= it.
void PixelCompositor::composite_ordered(int x, int y, const Fragment* ordered, std::size_t count,
                                        NormalShade* shade, PixelClip* clip, bool fill, std::uint8_t* out) {
  count_ = 0;
  if (count == 0 && scene_.cut_planes.empty()) {  // the background: no ray needed
    Blend().write(out);
    return;
  }
  const std::size_t pix = static_cast<std::size_t>(y) * frame_.width + x;
  const Ray ray = tables_.rays.ray(x, y);
  double t0 = -kInf, t1 = kInf;
  Blend blend;
  if (!scene_.cut_planes.empty()) {
    PixelClip c;
    if (clip && !fill) {
      c = *clip;
    } else {
      c.t0 = 0;
      c.t1 = kInf;
      c.value = 0;
      c.plane = -1;
      c.kept = kept_interval(ray, scene_.cut_planes, &c.t0, &c.t1, &c.plane);
      c.has_value = c.kept && c.plane >= 0 && (fill || scene_.cut_planes[c.plane].face != CutFace::None) &&
                    sample_face(ray, c.t0, &c.value);
      if (clip) *clip = c;
    }
    if (!c.kept) {
      blend.write(out);
      return;
    }
    t0 = c.t0;
    t1 = c.t1;
    if (c.has_value) add_cut_faces(t0, c.plane, c.value);
  }
  std::size_t face = 0;  // the next face to blend
  const auto faces_up_to = [&](float depth) {
    for (; face < count_ && fragments_[face].depth <= depth; ++face) {
      float rgb[3];
      face_rgb(ray, fragments_[face], rgb);
      if (!blend.add(tables_.opacity[fragments_[face].tissue], rgb)) return false;
    }
    return true;
  };
  for (std::size_t i = 0; i < count; ++i) {
    const Fragment& f = ordered[i];
    const float a = tables_.opacity[f.tissue];
    if (a <= 0 || f.depth < t0 || f.depth > t1) continue;
    if (count_ > face && f.depth > fragments_[face].depth && !faces_up_to(f.depth)) {
      blend.write(out);
      return;
    }
    NormalShade s;
    if (!shade) {
      s = layer_shade(pix, ray, f);
    } else {
      if (std::isnan(shade[i].ndotl)) shade[i] = layer_shade(pix, ray, f);
      s = shade[i];
    }
    float rgb[3];
    layer_rgb(s, f, rgb);
    if (!blend.add(a, rgb)) {
      blend.write(out);
      return;
    }
  }
  faces_up_to(kInf);
  blend.write(out);
}

bool needs_field(const Scene& scene) {
  for (const CutPlane& p : scene.cut_planes)
    if (p.face != CutFace::None) return true;
  return false;
}

// A Prepared holds at most this many bytes; a larger frame is composited
// directly every time.
constexpr std::size_t kMaxPreparedBytes = std::size_t{256} << 20;

// A Prepared's bytes: every pixel's slots for all its layers with their
// shading, and the clipping stage.
std::size_t prepared_bound(const LayerFrame& frame) {
  const std::size_t slots = frame.pixels() * frame.tissues.size() * static_cast<std::size_t>(frame.layers);
  return frame.pixels() * (1 + sizeof(PixelClip)) + slots * (sizeof(Fragment) + sizeof(NormalShade));
}

}  // namespace

Compositor::Compositor(const Field* field) : field_(field), cache_(std::make_shared<Cache>()) {}

Compositor::~Compositor() = default;

std::size_t Compositor::kept_bytes_bound(const LayerFrame& frame) {
  const std::size_t b = prepared_bound(frame);
  return b <= kMaxPreparedBytes ? b : 0;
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
  const LightKey light{scene.light.type, point_light ? Vec3{} : to_light(scene, camera),
                       point_light ? Vec3{} : -camera.forward()};
  Tables tables{RayMap(camera), point_light,
                point_light ? nullptr : shared_shading_table(light.to_light, light.to_observer),
                {}, {}, {}, {}, {}, {}};
  for (const Tissue& ts : scene.tissues) {
    tables.phong.emplace_back(ts.shading);
    tables.colour.push_back(ColourTable::for_tissue(ts));
    tables.opacity.push_back(ts.visible && ts.opacity > 0 ? static_cast<float>(ts.opacity) : 0.f);
  }
  for (const CutPlane& p : scene.cut_planes) {
    tables.plane_colour.push_back(ColourTable::for_plane(p));
    double lo = p.window_lo, hi = p.window_hi;
    if (!p.has_window && field_) cache_->data_range(field_->grid(), &lo, &hi);
    // Inverted: g = (hi - value) / (hi - lo), the window read from its top.
    if (p.invert.value_or(false)) std::swap(lo, hi);
    tables.window_lo.push_back(lo);
    tables.window_scale.push_back(1 / (hi - lo));
  }
  // Every pixel is written: the storage is reused as it is.
  out->width = frame.width;
  out->height = frame.height;
  out->channels = 4;
  out->pixels.resize(frame.pixels() * 4);
  std::uint8_t* pixels = out->pixels.data();
  const std::size_t width = static_cast<std::size_t>(frame.width);

  // The prepared stages for this frame, view and planes: kept from the
  // last composite, or built when the last composite had the same key.
  if (stats) stats->patched_pixels = 0;
  std::unique_ptr<Prepared> prep;
  bool build = false, patch = false;
  if (frame.generation != 0) {
    GeometryKey key(frame, scene);
    const std::lock_guard<std::mutex> lock(cache_->mutex);
    Prepared* kept = cache_->prepared.get();
    if (kept && kept->key == key) {
      prep = std::move(cache_->prepared);
    } else if (kept && frame.parent_generation != 0 && kept->key.generation == frame.parent_generation &&
               same_view(kept->key.camera, scene.camera) && frame.changed_pixels.size() <= frame.pixels() / 4) {
      prep = std::move(cache_->prepared);
      patch = true;
    } else {
      build = cache_->last_geometry && *cache_->last_geometry == key;
    }
    cache_->last_geometry = std::make_unique<GeometryKey>(std::move(key));
  }
  // A frame that update() made from the kept one: only its re-cast pixels
  // are gathered again.
  if (patch) {
    const std::vector<std::int32_t>& changed = frame.changed_pixels;
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, changed.size(), 64),
                      [&](const tbb::blocked_range<std::size_t>& r) {
                        PixelCompositor px(frame, scene, tables, field_, true);
                        for (std::size_t i = r.begin(); i < r.end(); ++i)
                          prep->gather(px, frame, static_cast<std::size_t>(changed[i]));
                      });
    prep->key.generation = frame.generation;
    if (stats) stats->patched_pixels = static_cast<std::int64_t>(changed.size());
  }
  if (build && prepared_bound(frame) <= kMaxPreparedBytes) {
    // Rows in parallel, each pixel into its own slots.
    prep = std::make_unique<Prepared>(GeometryKey(frame, scene));
    prep->last_light = light;  // composited twice in a row with the geometry
    prep->last_planes = scene.cut_planes;
    prep->capacity = static_cast<std::size_t>(frame.layers) * frame.tissues.size();
    prep->count.resize(frame.pixels());
    prep->fragments.resize(frame.pixels() * prep->capacity);
    tbb::parallel_for(tbb::blocked_range<int>(0, frame.height, 4), [&](const tbb::blocked_range<int>& r) {
      PixelCompositor px(frame, scene, tables, field_, true);
      for (int y = r.begin(); y < r.end(); ++y)
        for (int x = 0; x < frame.width; ++x) prep->gather(px, frame, y * width + x);
    });
  }

  const bool prep_used = prep != nullptr;
  if (!prep) {
    // Directly: rows in parallel, one fragment list per task. Without cut
    // planes a pixel that no visible tissue has a layer at is the
    // background, copied (composite() would blend nothing into it).
    std::vector<const std::uint8_t*> counts;
    if (scene.cut_planes.empty())
      for (std::size_t t = 0; t < frame.tissues.size(); ++t)
        if (tables.opacity[t] > 0) counts.push_back(frame.tissues[t].count.data());
    std::uint8_t background[4];
    Blend().write(background);
    const bool planes = !scene.cut_planes.empty();
    tbb::parallel_for(tbb::blocked_range<int>(0, frame.height, 4), [&](const tbb::blocked_range<int>& rows) {
      PixelCompositor px(frame, scene, tables, field_);
      // Local copies: a store through the image's bytes may alias anything.
      const std::vector<const std::uint8_t*> count = counts;
      std::uint8_t eight[32];
      for (int i = 0; i < 8; ++i) std::memcpy(eight + 4 * i, background, 4);
      const int w = frame.width;
      for (int y = rows.begin(); y < rows.end(); ++y) {
        const std::size_t row = static_cast<std::size_t>(y) * width;
        for (int x = 0; x < w;) {
          if (!planes && x + 8 <= w) {
            // Eight pixels with no layer of a visible tissue at once.
            std::uint64_t any = 0;
            for (const std::uint8_t* c : count) {
              std::uint64_t v;
              std::memcpy(&v, c + row + x, 8);
              any |= v;
            }
            if (any == 0) {
              std::memcpy(pixels + 4 * (row + x), eight, 32);
              x += 8;
              continue;
            }
          }
          const std::size_t pix = row + x;
          bool empty = !planes;
          for (std::size_t t = 0; t < count.size() && empty; ++t) empty = count[t][pix] == 0;
          if (empty) std::memcpy(pixels + 4 * pix, background, 4);
          else px.composite(x, y, pixels + 4 * pix);
          ++x;
        }
      }
    });
  } else {
    // The shading stage is kept for a light composited twice in a row
    // (a dragged light is looked up, not kept).
    Prepared& pr = *prep;
    const bool keep_shade = (pr.lit && pr.light == light) || pr.last_light == light;
    const bool fresh_shade = keep_shade && !(pr.lit && pr.light == light);
    if (fresh_shade) {
      NormalShade unknown;
      unknown.ndotl = std::numeric_limits<float>::quiet_NaN();
      pr.shade.assign(pr.fragments.size(), unknown);
      pr.lit = true;
      pr.light = light;
    }
    pr.last_light = light;
    NormalShade* shade = keep_shade ? pr.shade.data() : nullptr;
    // Likewise the clipping stage for planes composited twice in a row.
    const bool same_clip = pr.clipped && same_cuts(pr.clip_planes, scene.cut_planes);
    const bool fill_clip = !same_clip && !scene.cut_planes.empty() && !pr.last_planes.empty() &&
                           same_cuts(pr.last_planes, scene.cut_planes);
    if (fill_clip) {
      pr.clip.resize(frame.pixels());
      pr.clip_planes = scene.cut_planes;
      pr.clipped = true;
    }
    pr.last_planes = scene.cut_planes;
    PixelClip* clip = same_clip || fill_clip ? pr.clip.data() : nullptr;
    if (stats) {
      stats->kept_geometry = !build && !patch;
      stats->kept_shading = keep_shade && !fresh_shade;
      stats->kept_clipping = same_clip;
    }
    tbb::parallel_for(tbb::blocked_range<int>(0, frame.height, 4), [&](const tbb::blocked_range<int>& rows) {
      PixelCompositor px(frame, scene, tables, field_);
      for (int y = rows.begin(); y < rows.end(); ++y)
        for (int x = 0; x < frame.width; ++x) {
          const std::size_t pix = y * width + x;
          const std::size_t b = pix * pr.capacity;
          px.composite_ordered(x, y, pr.fragments.data() + b, pr.count[pix], shade ? shade + b : nullptr,
                               clip ? clip + pix : nullptr, fill_clip, pixels + 4 * pix);
        }
    });
    const std::lock_guard<std::mutex> lock(cache_->mutex);
    cache_->prepared = std::move(prep);
  }
  if (stats && !prep_used) stats->kept_geometry = stats->kept_shading = stats->kept_clipping = false;
  if (stats)
    stats->composite_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace isocast
