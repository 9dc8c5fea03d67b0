// The hit iterator between traversal and shading (Bosma 2000, ch. 5, 8.1):
// a world ray, a t-range, a shell and an iso-value in; the first hit out.
//
// The ray is taken to index space (p(t) = M^-1 (o + t d), |d| = 1 in world,
// so t stays in world mm), clipped to the grid box [0, n-1]^3 and walked
// cell by cell with a 3D DDA. Empty macro-cells and cells outside the shell
// are skipped without sampling. In the other cells the field is sampled
// where the ray leaves the cell (a bilinear interpolation on the face for
// trilinear, section 5.2); the first strict sign change of F - iso is
// refined by bisection and one regula-falsi step (eq. 5.1, 5.2).
//
// Sign rule: a sample exactly equal to iso has no sign. A hit needs a
// sample below and a sample above iso; when samples equal to iso lie
// between them, the hit is the first of those (an exact root). A field that
// touches iso without crossing gives no hit (CONVENTIONS.md).
#pragma once

#include <cstdint>
#include <limits>

#include "io/geometry.h"
#include "render/camera.h"
#include "render/grid.h"

namespace isocast {

class Shell;
class Field;

// How far to refine a bracket: a number of bisections, or bisect until the
// bracket is shorter than epsilon_mm (eq. 7.5). bisections >= 0 wins.
struct Accuracy {
  int bisections = -1;
  double epsilon_mm = 1e-3;
};

enum class Method {
  Iso,        // face sampling + bisection (this thesis)
  FixedStep,  // super-resolution volume rendering (section 4.3): the peer
};

struct TraversalOptions {
  Accuracy accuracy;
  Method method = Method::Iso;
  // Fixed-step: the step in voxels of index-space length along the ray.
  double step_voxels = 0.5;
  // Trilinear only: also find surfaces that enter and leave a cell between
  // two face samples, and the first root when the cubic has several.
  bool exact = false;
};

// Work done for rays, summed in the render stats.
struct RayCounters {
  std::int64_t cells_visited = 0;  // cells sampled (in the shell)
  std::int64_t cells_skipped = 0;  // cells passed without sampling
  std::int64_t samples = 0;        // face samples (fixed step: step samples)
  std::int64_t bisections = 0;
  RayCounters& operator+=(const RayCounters& o) {
    cells_visited += o.cells_visited;
    cells_skipped += o.cells_skipped;
    samples += o.samples;
    bisections += o.bisections;
    return *this;
  }
};

struct Hit {
  double t = std::numeric_limits<double>::infinity();  // mm along the ray
  Vec3 index;                                          // hit point, index space
};

class Traverser {
 public:
  // field: the reconstruction to sample; null means trilinear, which uses a
  // specialised path. The grid and field must outlive the traverser.
  Traverser(const Grid& grid, const TraversalOptions& options, const Field* field = nullptr);

  // First hit of `iso` along the world ray with t in [t0, t1]. shell may be
  // null (every cell is sampled); when given it must be built for this iso
  // (or a set containing it) and the traverser's filter.
  bool first_hit(const Ray& ray, float iso, const Shell* shell, Hit* hit, RayCounters* counters,
                 double t0 = 0, double t1 = std::numeric_limits<double>::infinity()) const;

  const Grid& grid() const { return grid_; }
  const TraversalOptions& options() const { return options_; }

 private:
  const Grid& grid_;
  TraversalOptions options_;
  const Field* field_;
};

}  // namespace isocast
