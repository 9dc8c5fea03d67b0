#include "render/renderer.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "render/gradient.h"

namespace isocast {
namespace {

constexpr int kTile = 16;
constexpr float kNoHit = std::numeric_limits<float>::infinity();

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

struct TileRect {
  int x0, y0, x1, y1;
};

TileRect tile_rect(int tile, int width, int height) {
  const int tiles_x = (width + kTile - 1) / kTile;
  const int tx = tile % tiles_x, ty = tile / tiles_x;
  return {tx * kTile, ty * kTile, std::min(width, (tx + 1) * kTile), std::min(height, (ty + 1) * kTile)};
}

}  // namespace

Renderer::Renderer(const Grid& grid, const Scene& scene)
    : grid_(grid), scene_(scene), camera_(scene.camera, scene.width, scene.height) {
  if (scene.tissues.empty()) throw std::invalid_argument("tissues: at least one tissue is required");
  if (grid.v.empty()) throw std::invalid_argument("renderer: empty grid");
  for (std::size_t i = 0; i < scene.tissues.size(); ++i)
    if (!std::isfinite(scene.tissues[i].iso))
      throw std::invalid_argument("tissues[" + std::to_string(i) + "].iso: must be finite");
  filter_ = make_filter(scene.filter);
  gradient_kind_ = static_cast<int>(parse_gradient(scene.gradient));
  field_ = std::make_unique<Field>(grid, *filter_);
  traverser_ = std::make_unique<Traverser>(grid, scene.traversal, field_.get());
  // One binary shell per tissue (ch. 8.1); the fixed-step peer samples
  // every step and needs none (Shell::build_inclusive keeps surfaces
  // through samples exactly equal to iso).
  const auto t0 = std::chrono::steady_clock::now();
  if (scene.traversal.method == Method::Iso)
    for (const Tissue& t : scene.tissues) shells_.push_back(Shell::build_inclusive(grid, *filter_, {t.iso}));
  for (const Shell& shell : shells_) skips_.emplace_back(shell);
  shell_ms_ = ms_since(t0);
}

Renderer::~Renderer() = default;

Vec3 Renderer::world_normal(const Vec3& g, const Vec3& dir) const {
  return facing_world_normal(grid_.to_index, g, dir);
}

void Renderer::render_tile(int tile, Frame* frame, RayCounters* counters, std::int64_t* hits) const {
  const TileRect r = tile_rect(tile, frame->width, frame->height);
  const auto kind = static_cast<GradientKind>(gradient_kind_);
  for (int py = r.y0; py < r.y1; ++py)
    for (int px = r.x0; px < r.x1; ++px) {
      const Ray ray = camera_.ray(px, py);
      const std::size_t pix = static_cast<std::size_t>(py) * frame->width + px;
      for (std::size_t t = 0; t < scene_.tissues.size(); ++t) {
        Hit hit;
        const ShellSkip* shell = skips_.empty() ? nullptr : &skips_[t];
        if (!traverser_->first_hit(ray, scene_.tissues[t].iso, shell, &hit, counters)) continue;
        ++*hits;
        TissueBuffers& buf = frame->tissues[t];
        buf.depth[pix] = static_cast<float>(hit.t);
        if (kind == GradientKind::Surface) continue;  // from depth, later
        // Normal from the volume gradient, only at the hit.
        const Vec3 n = world_normal(volume_gradient(grid_, *filter_, kind, hit.index), ray.dir);
        buf.normal[3 * pix] = static_cast<float>(n.x);
        buf.normal[3 * pix + 1] = static_cast<float>(n.y);
        buf.normal[3 * pix + 2] = static_cast<float>(n.z);
      }
    }
}

// Surface gradient (ch. 5.2): the cross product of the hit points of the
// neighbouring pixels (central where both hit, one-sided otherwise).
void Renderer::surface_normals(int tile, Frame* frame) const {
  const TileRect r = tile_rect(tile, frame->width, frame->height);
  const int w = frame->width, h = frame->height;
  for (TissueBuffers& buf : frame->tissues) {
    auto point = [&](int x, int y, Vec3* p) {
      if (x < 0 || y < 0 || x >= w || y >= h) return false;
      const float d = buf.depth[static_cast<std::size_t>(y) * w + x];
      if (d == kNoHit) return false;
      const Ray ray = camera_.ray(x, y);
      *p = ray.origin + static_cast<double>(d) * ray.dir;
      return true;
    };
    // Difference across neighbours on one image axis.
    auto diff = [&](int x, int y, int dx, int dy, const Vec3& c, Vec3* out) {
      Vec3 a, b;
      const bool ha = point(x - dx, y - dy, &a), hb = point(x + dx, y + dy, &b);
      if (ha && hb) *out = b - a;
      else if (hb) *out = b - c;
      else if (ha) *out = c - a;
      else return false;
      return true;
    };
    for (int py = r.y0; py < r.y1; ++py)
      for (int px = r.x0; px < r.x1; ++px) {
        Vec3 c, du, dv;
        if (!point(px, py, &c)) continue;
        const Vec3 dir = camera_.ray(px, py).dir;
        Vec3 n = -dir;
        if (diff(px, py, 1, 0, c, &du) && diff(px, py, 0, 1, c, &dv)) {
          const Vec3 m = cross(du, dv);
          const double len = length(m);
          if (len > 0 && std::isfinite(len)) n = dot(m, dir) > 0 ? -m / len : m / len;
        }
        const std::size_t pix = static_cast<std::size_t>(py) * w + px;
        buf.normal[3 * pix] = static_cast<float>(n.x);
        buf.normal[3 * pix + 1] = static_cast<float>(n.y);
        buf.normal[3 * pix + 2] = static_cast<float>(n.z);
      }
  }
}

Frame Renderer::render(int threads) const {
  const auto t0 = std::chrono::steady_clock::now();
  Frame frame;
  frame.width = scene_.width;
  frame.height = scene_.height;
  const std::size_t pixels = static_cast<std::size_t>(frame.width) * frame.height;
  frame.tissues.resize(scene_.tissues.size());
  for (TissueBuffers& b : frame.tissues) {
    b.depth.assign(pixels, kNoHit);
    b.normal.assign(3 * pixels, 0.f);
  }
  const int tiles = ((frame.width + kTile - 1) / kTile) * ((frame.height + kTile - 1) / kTile);
  // Counters per tile, summed in tile order afterwards.
  std::vector<RayCounters> counters(tiles);
  std::vector<std::int64_t> hits(tiles, 0);
  tbb::task_arena arena(threads > 0 ? threads : tbb::task_arena::automatic);
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, tiles), [&](const tbb::blocked_range<int>& range) {
      for (int t = range.begin(); t < range.end(); ++t) render_tile(t, &frame, &counters[t], &hits[t]);
    });
    if (static_cast<GradientKind>(gradient_kind_) == GradientKind::Surface)
      tbb::parallel_for(tbb::blocked_range<int>(0, tiles), [&](const tbb::blocked_range<int>& range) {
        for (int t = range.begin(); t < range.end(); ++t) surface_normals(t, &frame);
      });
  });
  frame.stats.rays = static_cast<std::int64_t>(pixels) * static_cast<std::int64_t>(scene_.tissues.size());
  for (int t = 0; t < tiles; ++t) {
    frame.stats.counters += counters[t];
    frame.stats.hits += hits[t];
  }
  frame.stats.render_ms = ms_since(t0);
  return frame;
}

}  // namespace isocast
