// Depth layers (Bosma 2000, ch. 8.6, 8.7, fig. 9.3): per pixel and tissue
// up to `layers` successive crossings of the tissue's iso-surface(s) along
// the camera ray, each with its depth and world normal, found with the hit
// iterator (traverse.h: first_hit with t0 just past the previous hit).
//
// The buffers are everything the re-compositor (composite.h) needs: it
// applies shading, colour, light, visibility, opacity and cut planes in 2D
// without casting a ray. Only when a new set of cut planes removes every
// kept crossing that could be seen (the kept layers run out) are those
// pixels cast again, here (LayerRenderer::update).
#pragma once

#include <algorithm>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <utility>
#include <vector>

#include "render/camera.h"
#include "render/grid.h"
#include "render/range_tree.h"
#include "render/scene.h"
#include "render/shell.h"

namespace isocast {

struct LayerBuffers {
  // Layer l of pixel p at [l * pixels + p]: mm along the normalised ray
  // from its origin, +inf where the pixel has fewer than l + 1 crossings.
  std::vector<float> depth;
  // x, y, z at 3 * (l * pixels + p): the unit world normal facing the
  // viewer (dot(n, ray direction) <= 0); 0, 0, 0 where there is no layer.
  std::vector<float> normal;
  // Crossings kept per pixel, <= layers.
  std::vector<std::uint8_t> count;
  // Per pixel, the ray interval [known_lo, known_hi] in which every crossing
  // is known (kept): the part of the ray the cast covered, ending at the
  // last kept crossing when all `layers` were filled (more may follow);
  // empty (+inf, -inf) where the planes kept nothing and the ray was not cast.
  std::vector<float> known_lo, known_hi;
};

struct LayerStats {
  std::int64_t rays = 0;  // traversals cast (pixel, tissue) pairs
  std::int64_t hits = 0;  // crossings kept
  RayCounters counters;   // render(): summed over every traversal
  double render_ms = 0;
};

// The view and cut planes a frame's layers are complete for: every
// tissue's kept crossings are those a fresh cast of that view with those
// planes keeps (render(), and update() when every tissue is visible).
struct LayerCompleteness {
  CameraSpec camera;
  std::vector<CutPlane> cut_planes;
};

struct LayerFrame {
  int width = 0, height = 0;
  int layers = 1;
  std::vector<LayerBuffers> tissues;  // in scene order
  LayerStats stats;
  // Identifies the buffers' content for caches (the Compositor's): a new
  // process-wide value from render() and from each update() that casts;
  // copies share it. 0: unknown (read from disk, built by hand), never
  // cached. Code that edits the buffers in any other way sets it to 0.
  std::uint64_t generation = 0;
  // After an update() that cast: the generation it started from and the
  // pixels it cast (ascending), so a cache of that generation can patch
  // just those. 0 and empty otherwise.
  std::uint64_t parent_generation = 0;
  std::vector<std::int32_t> changed_pixels;
  // Set by render() and update(); then missing_layers() for the same view
  // and planes is empty without looking at a pixel. Unset: unknown.
  std::optional<LayerCompleteness> complete;
  std::size_t pixels() const { return static_cast<std::size_t>(width) * height; }
};

// The part of a ray kept by cut planes (each removes the half-space its
// normal points into), intersected with t >= 0: [*t0, *t1], t1 may be +inf.
// False when nothing of the ray is kept. *entry_plane: the plane the ray
// enters the kept region through at t0 (-1: t0 = 0, no plane).
// Inline: the per-pixel loops of missing_layers() and the compositor.
inline bool kept_interval(const Ray& ray, const std::vector<CutPlane>& planes, double* t0, double* t1,
                          int* entry_plane = nullptr) {
  // Kept: dot(p - point, normal) <= 0 for every plane (a convex region, so
  // one interval of the ray).
  double lo = 0, hi = std::numeric_limits<double>::infinity();
  int entry = -1;
  for (std::size_t i = 0; i < planes.size(); ++i) {
    const double s0 = dot(ray.origin - planes[i].point, planes[i].normal);
    const double ds = dot(ray.dir, planes[i].normal);
    if (ds == 0) {
      if (s0 > 0) return false;  // parallel, in the removed half-space
      continue;
    }
    const double t = -s0 / ds;  // where the ray meets the plane
    if (ds < 0) {               // entering the kept half-space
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
  if (entry_plane) *entry_plane = entry;
  return lo <= hi;
}

// The (pixel, tissue) pairs whose kept layers do not give the first
// `frame.layers` crossings of the ray part kept by scene.cut_planes
// (visible tissues only). A 2D operation on the buffers: no ray is cast;
// none at all when frame.complete names the scene's camera and planes.
std::vector<std::pair<std::int32_t, std::int32_t>> missing_layers(const LayerFrame& frame,
                                                                  const Scene& scene);

class LayerRenderer {
 public:
  // Validates the scene (std::invalid_argument naming the field), makes the
  // filter and field, builds the range tree (range_tree.h) for the scene's
  // filter and, with any filter but trilinear, one shell per tissue for
  // the per-cell test. Keeps a reference to grid.
  LayerRenderer(const Grid& grid, const Scene& scene);
  // The same with a range tree built once for this grid and a filter
  // whose bounds hold for the scene's (RangeTree::fits), shared by every
  // tissue and iso-value: with the trilinear filter an iso change then
  // reads no sample before the cast. Null: built here. Throws
  // std::invalid_argument when the tree does not fit the grid or filter.
  LayerRenderer(const Grid& grid, const Scene& scene, std::shared_ptr<const RangeTree> tree);
  // The same with the per-cell test's shells of a filter that is not
  // trilinear prebuilt (as the shell constructor below takes them) rather
  // than built here; none otherwise. Same errors as both.
  LayerRenderer(const Grid& grid, const Scene& scene, std::shared_ptr<const RangeTree> tree,
                std::vector<std::shared_ptr<const Shell>> cell_shells);
  // The same with prebuilt shells (e.g. from a cache), one per tissue in
  // scene order, each Shell::build_inclusive(grid, filter of the scene,
  // shell_isos(tissue)); none when the scene's method is "fixed-step".
  // Throws std::invalid_argument when their count or size does not fit.
  LayerRenderer(const Grid& grid, const Scene& scene, std::vector<std::shared_ptr<const Shell>> shells);
  ~LayerRenderer();
  LayerRenderer(const LayerRenderer&) = delete;
  LayerRenderer& operator=(const LayerRenderer&) = delete;

  // Every pixel, every tissue, rays clipped to the scene's cut planes.
  // threads <= 0: every core TBB offers. Identical for any thread count.
  // With the range tree, pixels whose ray meets no kept brick of a tissue
  // (per-frame coverage: each kept brick's box, widened by a cell, projected
  // to the image) are written as misses without a walk, and the other rays
  // skip straight to the least depth of the boxes over their pixel;
  // cull = false walks every ray from its start (the same frame; only the
  // counters differ: a culled ray counts no cell and no sample).
  LayerFrame render(int threads = 0, bool cull = true) const;

  // The coverage render() culls with, for tissue (in scene order): per
  // pixel (row-major), the least depth at which its ray may reach a kept
  // brick of the tissue; +inf: never (a miss without a walk), -inf: from
  // the ray's start. Empty when render() walks every ray (no range tree,
  // or one the walk does not use). Rasterised in bands of band_rows rows,
  // one task each, on `threads` (<= 0: every core), or (band_rows < 0)
  // brick by brick, each thread into an image of its own; 0: render()'s
  // choice (direct above 32768 kept bricks, or while the threads' images
  // together take at most 32 MB). The same bits for any of these. Throws
  // std::invalid_argument for a tissue index out of range.
  std::vector<float> coverage(std::size_t tissue, int threads = 0, int band_rows = 0) const;

  // Casts again the pairs missing_layers(*frame, scene) names, clipped to
  // scene.cut_planes, and returns how many were cast. scene must be this
  // renderer's scene with other compositing fields (cut planes, light,
  // colours, opacity, visibility).
  std::int64_t update(LayerFrame* frame, const Scene& scene, int threads = 0) const;

  // The iso-values a tissue's shell is built for: iso, and iso_high for
  // an interval (ch. 8.3).
  static std::vector<float> shell_isos(const Tissue& tissue);
  // Whether the scene's traversal uses shells at all (method "iso").
  static bool uses_shells(const Scene& scene);

  const Camera& camera() const;
  const Scene& scene() const;
  const Grid& grid() const;
  // The range tree in use (null with prebuilt shells or fixed-step).
  const std::shared_ptr<const RangeTree>& range_tree() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace isocast
