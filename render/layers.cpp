#include "render/layers.h"

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "render/coverage_raster.h"
#include "render/field.h"
#include "render/filter.h"
#include "render/gradient.h"
#include "render/shell.h"
#include "render/traverse.h"

namespace isocast {
namespace {

constexpr float kNoHit = std::numeric_limits<float>::infinity();
constexpr double kInf = std::numeric_limits<double>::infinity();
// Image rows per task of the frame's coverage (cast_coverage): 32 bands of
// a 512-row frame, each clipping every kept brick's rectangle to its rows.
constexpr int kCoverBandRows = 16;
// Above this many kept bricks, the coverage rasterises each brick's
// rectangle as it is listed, each thread over its ranges of bricks into an
// image of its own (their min is the coverage): the lists and bins of the
// banded path (about 40 bytes per brick) would be fresh memory every
// frame, which on this kind of machine costs about 2 ms per MB touched,
// more than the bands save (a 512x512x1000 CT keeps some 300k bricks).
constexpr std::size_t kCoverDirectBricks = 32768;
// Below it too, while the threads' images together stay this small: the
// banded path's list and bins are made on one thread, about 0.25 ms of a
// 12 ms frame at 2 threads (the head phantom), and the direct path was
// 2 to 5 % faster there, the same on the sphere (docs/bench/README.md).
constexpr std::size_t kCoverDirectImageBytes = std::size_t{32} << 20;
// render()'s tiles: kTile x kTile pixels, one task each.
constexpr int kTile = 16;

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

void validate(const Grid& grid, const Scene& scene) {
  if (scene.tissues.empty()) throw std::invalid_argument("tissues: at least one tissue is required");
  if (grid.empty()) throw std::invalid_argument("layers: empty grid");
  if (scene.layers < 1 || scene.layers > Scene::kMaxLayers)
    throw std::invalid_argument("layers: must be in [1, " + std::to_string(Scene::kMaxLayers) + "]");
  for (std::size_t i = 0; i < scene.tissues.size(); ++i) {
    const Tissue& t = scene.tissues[i];
    const std::string path = "tissues[" + std::to_string(i) + "]";
    if (!std::isfinite(t.iso)) throw std::invalid_argument(path + ".iso: must be finite");
    if (t.has_iso_high && !(std::isfinite(t.iso_high) && t.iso_high > t.iso))
      throw std::invalid_argument(path + ".iso_high: must be finite and greater than iso");
  }
}

// Runs f with `threads` workers. As many as the caller's arena offers (or
// threads <= 0): in that arena, whose workers are already there; a fresh
// task_arena per frame has to gather its workers first, and on a busy
// machine a frame could end before they joined (measured: the second
// thread did 0 to 40 % of a frame's work at load 8 to 11).
template <class F>
void in_arena(int threads, F&& f) {
  if (threads <= 0 || threads == tbb::this_task_arena::max_concurrency()) {
    f();
    return;
  }
  tbb::task_arena arena(threads);
  arena.execute(f);
}

std::uint64_t next_generation() {
  static std::atomic<std::uint64_t> last{0};
  return ++last;
}

// The iso-values whose crossings bound a tissue: one, or two for an interval.
std::vector<float> tissue_isos(const Tissue& t) {
  std::vector<float> isos{t.iso};
  if (t.has_iso_high) isos.push_back(t.iso_high);
  return isos;
}

}  // namespace

namespace {
// The missing pairs of one pixel (missing_layers).
void missing_at(const LayerFrame& frame, const Scene& scene, const Camera& camera, std::size_t p,
                std::vector<std::pair<std::int32_t, std::int32_t>>* out);
}  // namespace

std::vector<std::pair<std::int32_t, std::int32_t>> missing_layers(const LayerFrame& frame,
                                                                  const Scene& scene) {
  if (frame.width != scene.width || frame.height != scene.height || frame.tissues.size() != scene.tissues.size())
    throw std::invalid_argument("layers: the scene does not match the stored frame");
  if (frame.complete && same_view(frame.complete->camera, scene.camera) &&
      same_cuts(frame.complete->cut_planes, scene.cut_planes))
    return {};
  const Camera camera(scene.camera, scene.width, scene.height);
  // Per image row in parallel, joined in row order.
  std::vector<std::vector<std::pair<std::int32_t, std::int32_t>>> rows(frame.height);
  tbb::parallel_for(tbb::blocked_range<int>(0, frame.height, 8), [&](const tbb::blocked_range<int>& range) {
    for (int y = range.begin(); y < range.end(); ++y)
      for (int x = 0; x < frame.width; ++x)
        missing_at(frame, scene, camera, static_cast<std::size_t>(y) * frame.width + x, &rows[y]);
  });
  std::vector<std::pair<std::int32_t, std::int32_t>> out;
  for (const auto& r : rows) out.insert(out.end(), r.begin(), r.end());
  return out;
}

namespace {
void missing_at(const LayerFrame& frame, const Scene& scene, const Camera& camera, std::size_t p,
                std::vector<std::pair<std::int32_t, std::int32_t>>* out) {
  const std::size_t pixels = frame.pixels();
  {
    double n0, n1;
    const Ray ray = camera.ray(static_cast<int>(p % frame.width), static_cast<int>(p / frame.width));
    if (!kept_interval(ray, scene.cut_planes, &n0, &n1)) return;
    for (std::size_t t = 0; t < frame.tissues.size(); ++t) {
      if (!scene.tissues[t].visible) continue;
      const LayerBuffers& b = frame.tissues[t];
      // The fresh cast would keep the first `layers` crossings in [n0, n1]:
      // the known crossings give them when [n0, n1] starts inside the known
      // range and either ends inside it or already holds `layers` of them.
      // (A float tolerance of 1e-4 mm for the stored interval, kept in
      // float: the planes of the cast itself name no pair.)
      const double k0 = b.known_lo[p], k1 = b.known_hi[p];
      bool ok = k0 <= k1 && n0 >= k0 - 1e-4 * (1 + std::abs(k0));
      if (ok && n1 > k1 + 1e-4 * (1 + std::abs(k1))) {
        int inside = 0;
        for (int l = 0; l < b.count[p]; ++l) {
          const double d = b.depth[l * pixels + p];
          inside += d >= n0 && d <= n1;
        }
        ok = inside >= frame.layers;
      }
      if (!ok) out->emplace_back(static_cast<std::int32_t>(p), static_cast<std::int32_t>(t));
    }
  }
}
}  // namespace

struct LayerRenderer::Impl {
  const Grid& grid;
  Scene scene;
  Camera camera;
  std::unique_ptr<Filter> filter;
  std::unique_ptr<Field> field;
  std::vector<std::shared_ptr<const Shell>> shells;  // shared with a cache, maybe
  std::vector<ShellSkip> skips;  // one per tissue, pointing into shells
  // Or the range tree, shared by every tissue, and its skip per tissue
  // (with shells, for the per-cell test, when the filter is not trilinear).
  std::shared_ptr<const RangeTree> tree;
  std::vector<RangeSkip> ranges;
  std::unique_ptr<Traverser> traverser;
  GradientKind gradient = GradientKind::Central;
  bool linear_central = false;  // central gradient, trilinear filter: the written-out taps
  double advance_mm = 1e-3;  // t0 of the next crossing: just past the last

  Impl(const Grid& g, const Scene& s) : grid(g), scene(s), camera(s.camera, s.width, s.height) {}

  void setup(std::vector<std::shared_ptr<const Shell>> prebuilt, bool build);
  void setup_ranges(std::shared_ptr<const RangeTree> shared, std::vector<std::shared_ptr<const Shell>> cells = {});

  Vec3 world_normal(const Vec3& g, const Vec3& dir) const;
  // lead: no kept brick of the tissue before it (cast_coverage). defer:
  // where a tissue of one iso-value walked through the range tree leaves
  // its crossing unrefined (defer->pending; Traverser::first_hit).
  bool next_crossing(const Ray& ray, std::size_t tissue, double t0, double t1, Hit* hit,
                     RayCounters* counters, double lead = -kInf, Bracket* defer = nullptr) const;
  // A pixel whose first crossing trace() left as a bracket, with what
  // trace_from() needs once Traverser::refine has made its hit.
  struct Deferred {
    Bracket bracket;
    std::size_t pix = 0;
    Ray ray;
    double t1 = 0, lead = 0;
  };
  // cleared: the pixel's layers already hold no crossing (render()'s fresh
  // buffers), so they are not emptied again.
  // With defer, true when the first crossing was left in *defer (then
  // trace_from() takes the pixel on from its refined hit).
  bool trace(LayerFrame* frame, std::size_t pix, std::size_t tissue, const std::vector<CutPlane>& planes,
             RayCounters* counters, std::int64_t* hits, double lead = -kInf, bool cleared = false,
             Deferred* defer = nullptr) const;
  // trace() from the ray's first crossing on (`first`, in its kept
  // interval [.., t1]): its layer, then the next crossings after it.
  void trace_from(LayerFrame* frame, std::size_t pix, std::size_t tissue, const Ray& ray, double t1, Hit first,
                  RayCounters* counters, std::int64_t* hits, double lead) const;
  // What trace() writes for a ray that finds no crossing (its kept interval
  // from the planes only); for pixels cast_coverage() leaves out. With
  // cleared buffers and no plane that is what they hold: nothing is written.
  void write_miss(LayerFrame* frame, std::size_t pix, std::size_t tissue, const std::vector<CutPlane>& planes,
                 bool cleared = false) const;
  // Both: the pixel's layers emptied (unless cleared) and its kept interval
  // [*t0, *t1] from the planes (ray null: no plane, [0, inf)); false when
  // they keep nothing.
  bool clear_pixel(LayerFrame* frame, std::size_t pix, std::size_t tissue, const std::vector<CutPlane>& planes,
                   const Ray* ray, double* t0, double* t1, bool cleared) const;
  // Per pixel, the least t at which the tissue's ray may reach a kept
  // brick (+inf: never, -inf: anywhere); empty when every ray must be
  // walked (no range tree in use for the walk). Rasterised in bands of
  // band_rows image rows, one task each.
  std::vector<float> cast_coverage(std::size_t tissue, int band_rows) const;
  // The frame's choice of band_rows for cast_coverage (-1: direct).
  int cover_bands(std::size_t tissue) const {
    if (ranges.empty()) return kCoverBandRows;
    const std::size_t images = static_cast<std::size_t>(std::max(tbb::this_task_arena::max_concurrency(), 1)) *
                               static_cast<std::size_t>(camera.width()) * camera.height() * sizeof(float);
    return ranges[tissue].kept_count() > kCoverDirectBricks || images <= kCoverDirectImageBytes ? -1 : kCoverBandRows;
  }
  // Every (pixel, tissue) pair of the tile of kTile x kTile pixels at
  // (x0, y0), into render()'s cleared buffers: walked from its start (cover
  // empty), written as a miss (+inf) or walked from the cover's depth.
  // Not inlined: bench/frame_instructions.sh counts Impl::cast*.
  [[gnu::noinline]] void cast_tile(LayerFrame* frame, int x0, int y0, const std::vector<std::vector<float>>& cover,
                                   RayCounters* counters, std::int64_t* hits) const;
  void surface_normals(LayerFrame* frame, std::size_t pix, std::size_t tissue) const;
};

Vec3 LayerRenderer::Impl::world_normal(const Vec3& g, const Vec3& dir) const {
  return facing_world_normal(grid.to_index, g, dir);
}

// The nearest crossing of any of the tissue's iso-values in [t0, t1].
bool LayerRenderer::Impl::next_crossing(const Ray& ray, std::size_t tissue, double t0, double t1,
                                        Hit* hit, RayCounters* counters, double lead, Bracket* defer) const {
  const ShellSkip* skip = skips.empty() ? nullptr : &skips[tissue];
  const RangeSkip* range = ranges.empty() ? nullptr : &ranges[tissue];
  const Shell* cells = range && !shells.empty() ? shells[tissue].get() : nullptr;
  bool found = false;
  // The tissue's iso-values without a heap allocation per ray.
  const Tissue& ts = scene.tissues[tissue];
  const float isos[2] = {ts.iso, ts.iso_high};
  // Deferred only with one iso-value: two are compared by their refined t.
  Bracket* leave = range && !ts.has_iso_high ? defer : nullptr;
  for (int q = 0; q < (ts.has_iso_high ? 2 : 1); ++q) {
    const float iso = isos[q];
    Hit h;
    const double end = found ? hit->t : t1;
    const bool got = range ? traverser->first_hit(ray, iso, *range, cells, &h, counters, t0, end, lead, leave)
                           : traverser->first_hit(ray, iso, skip, &h, counters, t0, end);
    if (got && leave && leave->pending) return true;
    if (got && (!found || h.t < hit->t)) {
      *hit = h;
      found = true;
    }
  }
  return found;
}

// One pixel, one tissue: up to `layers` successive crossings in the part of
// the ray the planes keep, each next one searched from just past the last.
bool LayerRenderer::Impl::trace(LayerFrame* frame, std::size_t pix, std::size_t tissue,
                               const std::vector<CutPlane>& planes, RayCounters* counters,
                               std::int64_t* hits, double lead, bool cleared, Deferred* defer) const {
  const Ray ray = camera.ray(static_cast<int>(pix % frame->width), static_cast<int>(pix / frame->width));
  double t0, t1;
  if (!clear_pixel(frame, pix, tissue, planes, &ray, &t0, &t1, cleared)) return false;
  Hit first;
  Bracket* leave = defer ? &defer->bracket : nullptr;
  if (leave) leave->pending = false;
  if (!next_crossing(ray, tissue, t0, t1, &first, counters, lead, leave)) return false;
  if (leave && leave->pending) {
    defer->pix = pix;
    defer->ray = ray;
    defer->t1 = t1;
    defer->lead = lead;
    return true;
  }
  trace_from(frame, pix, tissue, ray, t1, first, counters, hits, lead);
  return false;
}

void LayerRenderer::Impl::trace_from(LayerFrame* frame, std::size_t pix, std::size_t tissue, const Ray& ray,
                                     double t1, Hit hit, RayCounters* counters, std::int64_t* hits,
                                     double lead) const {
  LayerBuffers& b = frame->tissues[tissue];
  const std::size_t pixels = frame->pixels();
  const int L = frame->layers;
  for (int l = 0; l < L; ++l) {
    if (l > 0 && !next_crossing(ray, tissue, hit.t + advance_mm, t1, &hit, counters, lead)) break;
    ++*hits;
    const std::size_t at = l * pixels + pix;
    b.depth[at] = static_cast<float>(hit.t);
    b.count[pix] = static_cast<std::uint8_t>(l + 1);
    if (l + 1 == L) b.known_hi[pix] = static_cast<float>(hit.t);
    if (gradient == GradientKind::Surface) continue;  // from depth, afterwards
    // Normal from the volume gradient, only at the hit.
    const Vec3 g = linear_central ? central_gradient_trilinear(grid, hit.index)
                                  : volume_gradient(grid, *filter, gradient, hit.index);
    const Vec3 n = world_normal(g, ray.dir);
    b.normal[3 * at] = static_cast<float>(n.x);
    b.normal[3 * at + 1] = static_cast<float>(n.y);
    b.normal[3 * at + 2] = static_cast<float>(n.z);
  }
}

void LayerRenderer::Impl::write_miss(LayerFrame* frame, std::size_t pix, std::size_t tissue,
                                    const std::vector<CutPlane>& planes, bool cleared) const {
  double t0, t1;
  if (planes.empty()) {
    if (!cleared) clear_pixel(frame, pix, tissue, planes, nullptr, &t0, &t1, false);
    return;
  }
  const Ray ray = camera.ray(static_cast<int>(pix % frame->width), static_cast<int>(pix / frame->width));
  clear_pixel(frame, pix, tissue, planes, &ray, &t0, &t1, cleared);
}

bool LayerRenderer::Impl::clear_pixel(LayerFrame* frame, std::size_t pix, std::size_t tissue,
                                      const std::vector<CutPlane>& planes, const Ray* ray, double* t0,
                                      double* t1, bool cleared) const {
  LayerBuffers& b = frame->tissues[tissue];
  const std::size_t pixels = frame->pixels();
  if (!cleared) {
    for (int l = 0; l < frame->layers; ++l) {
      b.depth[l * pixels + pix] = kNoHit;
      for (int c = 0; c < 3; ++c) b.normal[3 * (l * pixels + pix) + c] = 0.f;
    }
    b.count[pix] = 0;
  }
  *t0 = 0;
  *t1 = kInf;  // kept_interval's for no plane
  if (cleared && planes.empty()) return true;  // known_lo, known_hi hold 0, inf
  if (ray && !kept_interval(*ray, planes, t0, t1)) {
    // Nothing kept: not cast, so nothing of the ray is known (an empty
    // interval), and planes that keep some of it again find it missing.
    b.known_lo[pix] = kNoHit;
    b.known_hi[pix] = -kNoHit;
    return false;
  }
  b.known_lo[pix] = static_cast<float>(*t0);
  b.known_hi[pix] = static_cast<float>(*t1);
  return true;
}

// The frame's conservative coverage of a tissue's kept bricks, rasterised
// as SparseLeap does with its occupancy geometry to start rays late
// (Hadwiger et al. 2018), or as the frustum culling of Wald et al. 2005's
// implicit kd-tree: a ray finds a crossing only in a cell of a kept brick
// (Walk::run samples no other cell), and the walk's cells lie within
// rounding of the exact ray, so a ray whose pixel lies outside the image
// rectangle of every kept brick's box widened by 1/16 of a cell (plus half
// a pixel) would return no crossing, and one that lies inside reaches no
// kept brick before the least depth of the boxes over it (the depth along
// the view of a box's nearest corner; t >= depth on every ray). The
// rounding is some 1e-10 cell (the ray taken to index space, a cell
// clamped into a node); the box was widened by a whole cell, which started
// rays up to a cell early and walked more of them: 1/16 cell took 6-7 % off
// the head phantom's and the Philips CT's frames. Orthographic:
// image position and depth are affine in index space, so a box's rectangle
// is its centre's image +- the absolute column sums and t is the depth;
// perspective: the rectangle of its eight projected corners, and every
// pixel from t = -inf when a box reaches the camera's plane.
//
// The kept bricks are listed in brick order on one thread, their boxes'
// rectangles made in parallel, binned by band on one thread, then
// rasterised in bands of image rows, one task each, every band clipping
// its rectangles to its rows: a least depth is a min, so the bits do not
// depend on the bands, the threads or their order. With many kept bricks
// (band_rows < 0, kCoverDirectBricks) each rectangle is rasterised as its
// brick is listed instead, with no lists or bins (the same mins).
std::vector<float> LayerRenderer::Impl::cast_coverage(std::size_t tissue, int band_rows) const {
  if (ranges.empty()) return {};
  const RangeSkip& range = ranges[tissue];
  const RangeTree& tree = range.tree();
  const int n[3] = {grid.nx, grid.ny, grid.nz};
  if (!tree.usable()) return {};
  for (int ax = 0; ax < 3; ++ax)
    if (tree.cells(ax) != n[ax] - 1) return {};  // Walk does not use the tree then
  const int w = camera.width(), h = camera.height();
  constexpr float kNever = std::numeric_limits<float>::infinity();
  const std::size_t pixels = static_cast<std::size_t>(w) * h;
  if (range.empty()) return std::vector<float>(pixels, kNever);
  std::vector<float> lead;  // made where each path needs it
  constexpr double kWidenCells = 1.0 / 16;
  using cover::Rect;
  const cover::Kernels kernel = cover::kernels();
  const bool ortho = camera.spec().projection == Projection::Orthographic;
  // Orthographic: image x, y and depth z = A p + c for index-space p.
  cover::Ortho view{{0, 0, 0}, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}, w, h};
  if (ortho) {
    view.origin[2] = camera.image_point(grid.to_world.transform_point({0, 0, 0}), &view.origin[0], &view.origin[1]);
    for (int a = 0; a < 3; ++a) {
      Vec3 e{0, 0, 0};
      (a == 0 ? e.x : a == 1 ? e.y : e.z) = 1;
      double x, y;
      view.axis[a][2] = camera.image_point(grid.to_world.transform_point(e), &x, &y) - view.origin[2];
      view.axis[a][0] = x - view.origin[0];
      view.axis[a][1] = y - view.origin[1];
    }
  }
  constexpr int K = RangeTree::kBrick;
  const cover::Bricks bricks{K, {tree.cells(0), tree.cells(1), tree.cells(2)}, kWidenCells};
  cover::Perspective persp{};
  if (!ortho) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) persp.to_world[4 * r + c] = grid.to_world(r, c);
    const Vec3* frame[4] = {&camera.spec().position, &camera.forward(), &camera.right(), &camera.up()};
    double* dst[4] = {persp.position, persp.forward, persp.right, persp.up};
    for (int f = 0; f < 4; ++f)
      for (int a = 0; a < 3; ++a) dst[f][a] = (*frame[f])[a];
    persp.half_u = camera.half_extent_u();
    persp.half_v = camera.half_extent_v();
    persp.width = w;
    persp.height = h;
  }
  // A kept brick's rectangle in a perspective view (none: x0 > x1); false
  // when its box reaches the camera's plane (then every pixel is walked
  // from its start). Orthographic views take ortho_rects, a batch a call.
  auto project = [&](const std::array<int, 3>& m, Rect* out) { return kernel.perspective_rect(persp, bricks, m, out); };
  auto fill_into = [&](std::vector<float>& out, const Rect& q) { kernel.fill(out.data(), w, q); };
  auto fill = [&](const Rect& q) { fill_into(lead, q); };
  // Direct: each kept brick's rectangle as it is listed (the same mins),
  // the bricks split over the threads by ranges of the kept bits, each
  // thread into its own image of least depths, then their min.
  if (band_rows < 0) {
    std::atomic<bool> everywhere{false};
    tbb::enumerable_thread_specific<std::vector<float>> mine([&] { return std::vector<float>(pixels, kNever); });
    constexpr std::size_t kWordsPerTask = 64;  // 4096 bricks
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, range.kept_words(), kWordsPerTask),
                      [&](const tbb::blocked_range<std::size_t>& r) {
                        std::vector<float>& out = mine.local();
                        if (ortho) {
                          // A word's bricks at a time through the kernels.
                          std::array<int, 3> m[64];
                          Rect q[64];
                          for (std::size_t word = r.begin(); word < r.end(); ++word) {
                            std::size_t n = 0;
                            range.for_each_kept([&](int i, int j, int k) { m[n++] = {i, j, k}; }, word, word + 1);
                            kernel.ortho_rects(view, bricks, m, n, q);
                            for (std::size_t b = 0; b < n; ++b)
                              if (q[b].x0 <= q[b].x1) fill_into(out, q[b]);
                          }
                          return;
                        }
                        range.for_each_kept(
                            [&](int i, int j, int k) {
                              if (everywhere.load(std::memory_order_relaxed)) return;
                              Rect q;
                              if (!project({i, j, k}, &q)) everywhere.store(true, std::memory_order_relaxed);
                              else if (q.x0 <= q.x1) fill_into(out, q);
                            },
                            r.begin(), r.end());
                      });
    if (everywhere.load()) return std::vector<float>(pixels, -kNever);
    std::vector<std::vector<float>*> parts;
    for (std::vector<float>& part : mine) parts.push_back(&part);
    if (parts.empty()) return std::vector<float>(pixels, kNever);
    // The first thread's image, then the others' mins, in the same order
    // for every pixel; over the threads by blocks of pixels.
    lead.swap(*parts[0]);
    if (parts.size() > 1)
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, pixels, 16384), [&](const tbb::blocked_range<std::size_t>& r) {
        for (std::size_t i = 1; i < parts.size(); ++i) {
          const float* part = parts[i]->data();
          for (std::size_t p = r.begin(); p < r.end(); ++p) lead[p] = std::min(lead[p], part[p]);
        }
      });
    return lead;
  }
  // The kept bricks in brick order (one pass over the kept bits), then
  // their rectangles in parallel, each into its own slot.
  std::vector<std::array<int, 3>> kept;
  range.for_each_kept([&](int i, int j, int k) { kept.push_back({i, j, k}); });
  std::vector<Rect> rects(kept.size());
  std::atomic<bool> everywhere{false};  // a box reaches the camera's plane: walk every pixel
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, kept.size(), 512), [&](const tbb::blocked_range<std::size_t>& r) {
    if (ortho) {
      kernel.ortho_rects(view, bricks, kept.data() + r.begin(), r.size(), rects.data() + r.begin());
      return;
    }
    for (std::size_t b = r.begin(); b < r.end(); ++b)
      if (!project(kept[b], &rects[b])) everywhere.store(true, std::memory_order_relaxed);
  });
  if (everywhere.load()) return std::vector<float>(pixels, -kNever);
  lead.assign(pixels, kNever);
  // The rectangles of each band (a counting sort by the bands they span,
  // brick order kept within a band), so a band reads only its own.
  const int rows = std::max(band_rows, 1), bands = (h + rows - 1) / rows;
  std::vector<std::uint32_t> first(static_cast<std::size_t>(bands) + 1, 0);
  for (const Rect& q : rects)
    if (q.x0 <= q.x1)
      for (int band = q.y0 / rows; band <= q.y1 / rows; ++band) ++first[band + 1];
  for (int band = 0; band < bands; ++band) first[band + 1] += first[band];
  std::vector<std::uint32_t> in_band(first[bands]), next(first.begin(), first.end() - 1);
  for (std::size_t i = 0; i < rects.size(); ++i)
    if (rects[i].x0 <= rects[i].x1)
      for (int band = rects[i].y0 / rows; band <= rects[i].y1 / rows; ++band)
        in_band[next[band]++] = static_cast<std::uint32_t>(i);
  tbb::parallel_for(tbb::blocked_range<int>(0, bands, 1), [&](const tbb::blocked_range<int>& r) {
    for (int band = r.begin(); band < r.end(); ++band) {
      const int y_lo = band * rows, y_hi = std::min(y_lo + rows, h) - 1;
      for (std::uint32_t i = first[band]; i < first[band + 1]; ++i) {
        Rect q = rects[in_band[i]];  // a copy: the stores below cannot alias it
        q.y0 = std::max(q.y0, y_lo);
        q.y1 = std::min(q.y1, y_hi);
        fill(q);
      }
    }
  });
  return lead;
}

// Surface gradient (ch. 5.2) per layer: the cross product of the hit points
// of the neighbouring pixels in the same layer (central where both have
// one, one-sided otherwise).
void LayerRenderer::Impl::surface_normals(LayerFrame* frame, std::size_t pix, std::size_t tissue) const {
  LayerBuffers& b = frame->tissues[tissue];
  const int w = frame->width, h = frame->height;
  const std::size_t pixels = frame->pixels();
  const int px = static_cast<int>(pix % w), py = static_cast<int>(pix / w);
  for (int l = 0; l < b.count[pix]; ++l) {
    auto point = [&](int x, int y, Vec3* p) {
      if (x < 0 || y < 0 || x >= w || y >= h) return false;
      const float d = b.depth[l * pixels + static_cast<std::size_t>(y) * w + x];
      if (d == kNoHit) return false;
      const Ray ray = camera.ray(x, y);
      *p = ray.origin + static_cast<double>(d) * ray.dir;
      return true;
    };
    auto diff = [&](int dx, int dy, const Vec3& c, Vec3* out) {
      Vec3 a, bb;
      const bool ha = point(px - dx, py - dy, &a), hb = point(px + dx, py + dy, &bb);
      if (ha && hb) *out = bb - a;
      else if (hb) *out = bb - c;
      else if (ha) *out = c - a;
      else return false;
      return true;
    };
    Vec3 c, du, dv;
    if (!point(px, py, &c)) continue;
    const Vec3 dir = camera.ray(px, py).dir;
    Vec3 n = -dir;
    if (diff(1, 0, c, &du) && diff(0, 1, c, &dv)) {
      const Vec3 m = cross(du, dv);
      const double len = length(m);
      if (len > 0 && std::isfinite(len)) n = dot(m, dir) > 0 ? -m / len : m / len;
    }
    float* out = &b.normal[3 * (l * pixels + pix)];
    out[0] = static_cast<float>(n.x);
    out[1] = static_cast<float>(n.y);
    out[2] = static_cast<float>(n.z);
  }
}

// Filter, field, traverser and the shells (built, or handed in), then the
// step from one crossing to the search for the next.
void LayerRenderer::Impl::setup(std::vector<std::shared_ptr<const Shell>> prebuilt, bool build) {
  filter = make_filter(scene.filter);
  gradient = parse_gradient(scene.gradient);
  linear_central = gradient == GradientKind::Central && filter->name() == "trilinear";
  field = std::make_unique<Field>(grid, *filter);
  traverser = std::make_unique<Traverser>(grid, scene.traversal, field.get());
  // One shell per tissue (ch. 8.1, 8.3) for its iso-value(s).
  if (build && uses_shells(scene))
    for (const Tissue& t : scene.tissues)
      prebuilt.push_back(std::make_shared<const Shell>(Shell::build_inclusive(grid, *filter, shell_isos(t))));
  shells = std::move(prebuilt);
  if (ranges.empty())
    for (const auto& shell : shells) skips.emplace_back(*shell);
  // The next crossing starts past the refined one by more than its error:
  // 2 epsilon (eq. 7.5), a bisected cell diagonal, or a fixed step.
  double spacing = 0;
  for (int a = 0; a < 3; ++a) spacing = std::max(spacing, length(grid.to_world.column(a)));
  const TraversalOptions& o = scene.traversal;
  if (o.method == Method::FixedStep) advance_mm = o.step_voxels * spacing;
  else if (o.accuracy.bisections >= 0) advance_mm = 2 * std::sqrt(3.0) * spacing / std::ldexp(1.0, o.accuracy.bisections);
  else advance_mm = 2 * o.accuracy.epsilon_mm;
  advance_mm = std::max(advance_mm, 1e-6 * spacing);
}

// The range tree (given, or built for the scene's filter) and one skip per
// tissue from it; shells only for the per-cell test of a filter that is
// not trilinear (the corners give that test for trilinear).
void LayerRenderer::Impl::setup_ranges(std::shared_ptr<const RangeTree> shared,
                                       std::vector<std::shared_ptr<const Shell>> cells) {
  filter = make_filter(scene.filter);
  if (!uses_shells(scene)) {
    setup({}, false);
    return;
  }
  if (shared && !(shared->fits(grid) && shared->fits(*filter)))
    throw std::invalid_argument("range tree: built for another grid or filter");
  tree = shared ? std::move(shared) : std::make_shared<const RangeTree>(RangeTree::build(grid, *filter));
  const bool trilinear = filter->taps() == 2;  // the Traverser's specialised path
  // Trilinear: with the cell masks of the kept bricks (the per-cell corner test, made once).
  for (const Tissue& t : scene.tissues) ranges.emplace_back(*tree, shell_isos(t), trilinear ? &grid : nullptr);
  if (trilinear) cells.clear();
  const bool build = !trilinear && cells.empty();
  setup(std::move(cells), build);
}

LayerRenderer::LayerRenderer(const Grid& grid, const Scene& scene) : LayerRenderer(grid, scene, nullptr) {}

LayerRenderer::LayerRenderer(const Grid& grid, const Scene& scene, std::shared_ptr<const RangeTree> tree)
    : impl_(std::make_unique<Impl>(grid, scene)) {
  validate(grid, scene);
  impl_->setup_ranges(std::move(tree));
}

namespace {
// Prebuilt shells: one per tissue for the iso method, each of the grid's cells.
void check_prebuilt(const Grid& grid, const Scene& scene, const std::vector<std::shared_ptr<const Shell>>& shells) {
  const std::size_t want = LayerRenderer::uses_shells(scene) ? scene.tissues.size() : 0;
  if (shells.size() != want)
    throw std::invalid_argument("shells: " + std::to_string(want) + " prebuilt shells expected, got " +
                                std::to_string(shells.size()));
  for (const auto& s : shells)
    if (!s || s->cells_x() != std::max(0, grid.nx - 1) || s->cells_y() != std::max(0, grid.ny - 1) ||
        s->cells_z() != std::max(0, grid.nz - 1))
      throw std::invalid_argument("shells: a prebuilt shell does not fit the grid");
}
}  // namespace

LayerRenderer::LayerRenderer(const Grid& grid, const Scene& scene, std::shared_ptr<const RangeTree> tree,
                             std::vector<std::shared_ptr<const Shell>> cell_shells)
    : impl_(std::make_unique<Impl>(grid, scene)) {
  validate(grid, scene);
  check_prebuilt(grid, scene, cell_shells);
  impl_->setup_ranges(std::move(tree), std::move(cell_shells));
}

LayerRenderer::LayerRenderer(const Grid& grid, const Scene& scene, std::vector<std::shared_ptr<const Shell>> shells)
    : impl_(std::make_unique<Impl>(grid, scene)) {
  validate(grid, scene);
  check_prebuilt(grid, scene, shells);
  impl_->setup(std::move(shells), false);
}

std::vector<float> LayerRenderer::shell_isos(const Tissue& tissue) { return tissue_isos(tissue); }
bool LayerRenderer::uses_shells(const Scene& scene) { return scene.traversal.method == Method::Iso; }

LayerRenderer::~LayerRenderer() = default;

const Camera& LayerRenderer::camera() const { return impl_->camera; }
const Scene& LayerRenderer::scene() const { return impl_->scene; }
const Grid& LayerRenderer::grid() const { return impl_->grid; }
const std::shared_ptr<const RangeTree>& LayerRenderer::range_tree() const { return impl_->tree; }

void LayerRenderer::Impl::cast_tile(LayerFrame* frame, int x0, int y0, const std::vector<std::vector<float>>& cover,
                                    RayCounters* counters, std::int64_t* hits) const {
  const std::vector<CutPlane>& planes = scene.cut_planes;
  const int w = frame->width, x1 = std::min(x0 + kTile, w), y1 = std::min(y0 + kTile, frame->height);
  // Tissue by tissue (each pair writes only its own pixel and tissue: any
  // order gives the same frame). A miss without planes writes nothing.
  for (std::size_t t = 0; t < cover.size(); ++t) {
    const float* lead = cover[t].empty() ? nullptr : cover[t].data();
    // The first crossings left as brackets (one iso-value through the
    // range tree) are bisected kDeferred at a time (Traverser::refine; the
    // same hits), then each pixel goes on from its first crossing.
    constexpr int kDeferred = 8;
    Deferred waiting[kDeferred];
    int n = 0;
    auto settle = [&] {
      const Bracket* brackets[kDeferred];
      Hit found[kDeferred];
      for (int i = 0; i < n; ++i) brackets[i] = &waiting[i].bracket;
      traverser->refine(brackets, n, found, counters);
      for (int i = 0; i < n; ++i) {
        const Deferred& d = waiting[i];
        trace_from(frame, d.pix, t, d.ray, d.t1, found[i], counters, hits, d.lead);
      }
      n = 0;
    };
    for (int y = y0; y < y1; ++y)
      for (int x = x0; x < x1; ++x) {
        const std::size_t p = static_cast<std::size_t>(y) * w + x;
        const double start = lead ? lead[p] : -kInf;
        if (start == kNoHit) {
          if (!planes.empty()) write_miss(frame, p, t, planes, true);
        } else if (trace(frame, p, t, planes, counters, hits, start, true, &waiting[n]) && ++n == kDeferred) {
          settle();
        }
      }
    settle();
  }
}

std::vector<float> LayerRenderer::coverage(std::size_t tissue, int threads, int band_rows) const {
  if (tissue >= impl_->scene.tissues.size())
    throw std::invalid_argument("coverage: no tissue " + std::to_string(tissue));
  std::vector<float> lead;
  in_arena(threads, [&] { lead = impl_->cast_coverage(tissue, band_rows != 0 ? band_rows : impl_->cover_bands(tissue)); });
  return lead;
}

LayerFrame LayerRenderer::render(int threads, bool cull) const {
  const auto start = std::chrono::steady_clock::now();
  const Impl& m = *impl_;
  LayerFrame frame;
  frame.width = m.scene.width;
  frame.height = m.scene.height;
  frame.layers = m.scene.layers;
  const std::size_t pixels = frame.pixels();
  frame.tissues.resize(m.scene.tissues.size());
  // Made empty here, on the calling thread: filled by TBB workers (in
  // parallel, or beside the coverage) the buffers come from the workers'
  // malloc arenas, which hand their pages back when the frame is freed, so
  // every frame faulted in fresh pages (measured on the sphere, 2 threads:
  // 7 to 10 ms a frame, against 0.2 ms once malloc reuses the caller's).
  for (LayerBuffers& b : frame.tissues) {
    b.depth.assign(pixels * frame.layers, kNoHit);
    b.normal.assign(3 * pixels * frame.layers, 0.f);
    b.count.assign(pixels, 0);
    b.known_lo.assign(pixels, 0.f);
    b.known_hi.assign(pixels, kNoHit);
  }
  // Every (pixel, tissue) pair, clipped to the scene's planes, in tiles of
  // kTile x kTile pixels (no list of pairs: it would be megabytes of fresh
  // pages per frame), one task each: neighbouring rays cross the same
  // bricks, so a tile's rays share the cache lines and the traversal's
  // brick masks, and the tiles balance the threads (each pair writes only
  // its own pixel; counts are summed per tile, so any order gives the same
  // frame).
  const std::size_t tissues = frame.tissues.size(), pairs = pixels * tissues;
  const int tiles_x = (frame.width + kTile - 1) / kTile, tiles_y = (frame.height + kTile - 1) / kTile;
  std::vector<std::int64_t> hits(static_cast<std::size_t>(tiles_x) * tiles_y, 0);
  std::vector<RayCounters> counters(hits.size());
  in_arena(threads, [&] {
    // Per tissue and pixel, where the ray may first reach a kept brick
    // (+inf: never, a miss without a walk; empty: walk every ray).
    std::vector<std::vector<float>> cover(tissues);
    if (cull)
      tbb::parallel_for(std::size_t{0}, tissues, [&](std::size_t t) { cover[t] = m.cast_coverage(t, m.cover_bands(t)); });
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, hits.size(), 1), [&](const tbb::blocked_range<std::size_t>& r) {
      for (std::size_t c = r.begin(); c < r.end(); ++c) {
        m.cast_tile(&frame, static_cast<int>(c % tiles_x) * kTile, static_cast<int>(c / tiles_x) * kTile, cover,
                    &counters[c], &hits[c]);
      }
    });
    if (m.gradient == GradientKind::Surface)
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, pixels), [&](const tbb::blocked_range<std::size_t>& r) {
        for (std::size_t p = r.begin(); p < r.end(); ++p)
          for (std::size_t t = 0; t < frame.tissues.size(); ++t) m.surface_normals(&frame, p, t);
      });
  });
  frame.stats.rays = static_cast<std::int64_t>(pairs);
  for (std::int64_t h : hits) frame.stats.hits += h;
  for (const RayCounters& c : counters) frame.stats.counters += c;
  frame.stats.render_ms = ms_since(start);
  frame.generation = next_generation();
  frame.complete = LayerCompleteness{m.scene.camera, m.scene.cut_planes};
  return frame;
}

std::int64_t LayerRenderer::update(LayerFrame* frame, const Scene& scene, int threads) const {
  const Impl& m = *impl_;
  if (scene.width != m.scene.width || scene.height != m.scene.height ||
      scene.tissues.size() != m.scene.tissues.size() || frame->layers != m.scene.layers)
    throw std::invalid_argument("layers: the scene does not match the renderer's");
  const auto missing = missing_layers(*frame, scene);
  // Checked for the visible tissues: complete for these planes when they
  // are all of them (a hidden tissue's layers may be for other planes) and
  // the view is the renderer's.
  const bool all_visible =
      std::all_of(scene.tissues.begin(), scene.tissues.end(), [](const Tissue& t) { return t.visible; }) &&
      same_view(scene.camera, m.scene.camera);
  if (missing.empty()) {
    if (all_visible) frame->complete = LayerCompleteness{m.scene.camera, scene.cut_planes};
    return 0;
  }
  frame->parent_generation = frame->generation;
  frame->generation = next_generation();
  frame->changed_pixels.clear();
  for (const auto& pair : missing)  // in pixel order (missing_layers joins rows in order)
    if (frame->changed_pixels.empty() || frame->changed_pixels.back() != pair.first)
      frame->changed_pixels.push_back(pair.first);
  frame->complete.reset();
  if (all_visible) frame->complete = LayerCompleteness{m.scene.camera, scene.cut_planes};
  // Every pair writes only its own pixel of its own tissue's buffers.
  tbb::task_arena arena(threads > 0 ? threads : tbb::task_arena::automatic);
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, missing.size()), [&](const tbb::blocked_range<std::size_t>& r) {
      RayCounters c;
      std::int64_t h = 0;
      for (std::size_t i = r.begin(); i < r.end(); ++i)
        m.trace(frame, missing[i].first, missing[i].second, scene.cut_planes, &c, &h);
    });
  });
  if (m.gradient == GradientKind::Surface)
    for (const auto& [p, t] : missing) m.surface_normals(frame, p, t);
  return static_cast<std::int64_t>(missing.size());
}

}  // namespace isocast
