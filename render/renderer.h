// The renderer: per pixel a camera ray, per tissue its first hit (the hit
// iterator of traverse.h) and a normal, into per-tissue buffers.
// Multi-threaded over 16x16 image tiles; the buffers are identical for any
// thread count.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "render/camera.h"
#include "render/field.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/scene.h"
#include "render/shell.h"
#include "render/traverse.h"

namespace isocast {

struct TissueBuffers {
  // Per pixel (row 0 at the top): mm along the normalised ray from its
  // origin to the first hit, +inf for no hit (CONVENTIONS.md).
  std::vector<float> depth;
  // Per pixel x, y, z: the unit world normal at the hit, turned to face the
  // viewer (dot(n, ray direction) <= 0); 0, 0, 0 where there is no hit.
  std::vector<float> normal;
};

struct RenderStats {
  std::int64_t rays = 0;  // camera rays (pixels x tissues)
  std::int64_t hits = 0;
  RayCounters counters;
  double render_ms = 0;
};

struct Frame {
  int width = 0, height = 0;
  std::vector<TissueBuffers> tissues;  // in scene order
  RenderStats stats;
};

class Renderer {
 public:
  // Validates the scene (std::invalid_argument naming the field), makes the
  // filter and builds one shell per tissue. Keeps a reference to grid.
  Renderer(const Grid& grid, const Scene& scene);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  // threads <= 0: every core TBB offers.
  Frame render(int threads = 0) const;

  const Camera& camera() const { return camera_; }
  const Scene& scene() const { return scene_; }
  double shell_ms() const { return shell_ms_; }
  // The world normal for an index-space gradient g: n = M^-T g, normalised,
  // facing against dir; -dir when g is zero or not finite.
  Vec3 world_normal(const Vec3& g, const Vec3& dir) const;

 private:
  void render_tile(int tile, Frame* frame, RayCounters* counters, std::int64_t* hits) const;
  void surface_normals(int tile, Frame* frame) const;

  const Grid& grid_;
  Scene scene_;
  Camera camera_;
  std::unique_ptr<Filter> filter_;
  std::unique_ptr<Field> field_;
  std::vector<Shell> shells_;
  std::vector<ShellSkip> skips_;  // one per shell, pointing into shells_
  std::unique_ptr<Traverser> traverser_;
  int gradient_kind_ = 0;  // GradientKind
  double shell_ms_ = 0;
};

}  // namespace isocast
