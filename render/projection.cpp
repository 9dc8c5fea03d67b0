// MPR, MIP/MinIP and closest vessel projection (Bosma 2000, ch. 3.3, 8.1);
// what each mode computes is stated in projection.h.
#include "render/projection.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>

#include "render/dda.h"
#include "render/field.h"
#include "render/index_ray.h"
#include "render/range_tree.h"

namespace isocast {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr int kTile = 32;
constexpr int kMaxSide = 16384;
const float kNaN = std::numeric_limits<float>::quiet_NaN();

[[noreturn]] void fail(const std::string& field, const std::string& what) {
  throw std::invalid_argument(field + ": " + what);
}

// ------------------------------------------------------------------ cells

int cells_along(int n) { return std::max(n - 1, 1); }

// Is the filter the specialised trilinear one (bounds from the corners)?
bool is_trilinear(const Filter& f) { return f.taps() == 2 && f.name() == "trilinear"; }

// ------------------------------------------------------------------ samplers

double lerp(double a, double b, double f) { return a + f * (b - a); }

// Trilinear (eq. 2.1 per axis) on one cell's eight corners, as lerps: at a
// corner it returns that sample exactly and it never leaves the corners'
// range (rounding is monotone), which keeps the range tree's bounds exact.
// T: the grid's sample type.
template <class T>
class TrilinearSampler {
 public:
  struct Cell {
    double c[8];  // c[i + 2 j + 4 k]
  };
  explicit TrilinearSampler(const Grid& grid) : grid_(grid), v_(grid.samples<T>()) {
    // Corner offsets; a one-sample axis repeats its sample (clamp to edge).
    const std::int64_t off[3] = {grid.nx > 1 ? 1 : 0, grid.ny > 1 ? grid.nx : 0,
                                 grid.nz > 1 ? static_cast<std::int64_t>(grid.nx) * grid.ny : 0};
    for (int n = 0; n < 8; ++n) corner_[n] = (n & 1 ? off[0] : 0) + (n & 2 ? off[1] : 0) + (n & 4 ? off[2] : 0);
  }
  Cell load(const int c[3]) const {
    const T* v = v_ + grid_.index(c[0], c[1], c[2]);
    Cell cell;
    for (int n = 0; n < 8; ++n) cell.c[n] = v[corner_[n]];
    return cell;
  }
  // The cell c after a DDA step of `step` on `axis` from the cell in p: the
  // four corners of the shared face move over, the other four are read.
  void advance(Cell* p, const int c[3], int axis, int step) const {
    // Per axis, the corners on its low face (bit clear); +bit: the high one.
    static constexpr int kLow[3][4] = {{0, 2, 4, 6}, {0, 1, 4, 5}, {0, 1, 2, 3}};
    const int bit = 1 << axis;
    const T* v = v_ + grid_.index(c[0], c[1], c[2]);
    const int* low = kLow[axis];
    if (step > 0) {
      for (int q = 0; q < 4; ++q) {
        p->c[low[q]] = p->c[low[q] + bit];
        p->c[low[q] + bit] = v[corner_[low[q] + bit]];
      }
    } else {
      for (int q = 0; q < 4; ++q) {
        p->c[low[q] + bit] = p->c[low[q]];
        p->c[low[q]] = v[corner_[low[q]]];
      }
    }
  }
  double eval(const Cell& p, const double f[3]) const {
    const double x00 = lerp(p.c[0], p.c[1], f[0]), x10 = lerp(p.c[2], p.c[3], f[0]);
    const double x01 = lerp(p.c[4], p.c[5], f[0]), x11 = lerp(p.c[6], p.c[7], f[0]);
    return lerp(lerp(x00, x10, f[1]), lerp(x01, x11, f[1]), f[2]);
  }

 private:
  const Grid& grid_;
  const T* v_;
  std::int64_t corner_[8];  // offset of corner n (i + 2 j + 4 k) from the cell's first sample
};

// Any other filter: the Field at the point.
class FieldSampler {
 public:
  struct Cell {
    int c[3];
  };
  explicit FieldSampler(const Field& field) : field_(field) {}
  Cell load(const int c[3]) const { return {{c[0], c[1], c[2]}}; }
  void advance(Cell* p, const int c[3], int, int) const { *p = load(c); }
  double eval(const Cell& cell, const double f[3]) const {
    return field_.value({cell.c[0] + f[0], cell.c[1] + f[1], cell.c[2] + f[2]});
  }

 private:
  const Field& field_;
};

// ------------------------------------------------------------ ray reduction

// What a ray keeps of its samples, per mode.
struct Reduce {
  ProjectionMode mode;
  double threshold;
  double best = std::nan("");  // max (MIP, CVP), min (MinIP); NaN before any
  bool in_vessel = false, done = false;
  // Counts the feeds that changed best or in_vessel: can_skip's answer for
  // one node changes only with them.
  std::uint32_t changes = 0;

  // Feed one sample; CVP sets done when the ray leaves the first vessel.
  void feed(double v) {
    switch (mode) {
      case ProjectionMode::Mip:
        if (!(v <= best)) {
          best = std::isnan(best) ? v : std::max(best, v);
          ++changes;
        }
        break;
      case ProjectionMode::MinIp:
        if (!(v >= best)) {
          best = std::isnan(best) ? v : std::min(best, v);
          ++changes;
        }
        break;
      case ProjectionMode::Cvp:
        if (v > threshold) {
          // Inside a vessel: the first sample above the threshold opens it.
          best = in_vessel ? std::max(best, v) : v;
          in_vessel = true;
          ++changes;
        } else if (in_vessel) {
          done = true;  // left the first vessel: its maximum is final
        }
        break;
      case ProjectionMode::Mpr:
        break;
    }
  }
  // Can a node with F in [lo, hi] change the result?
  bool can_skip(float lo, float hi) const {
    switch (mode) {
      case ProjectionMode::Mip: return !std::isnan(best) && hi <= best;
      case ProjectionMode::MinIp: return !std::isnan(best) && lo >= best;
      case ProjectionMode::Cvp: return !in_vessel && hi <= threshold;
      case ProjectionMode::Mpr: return false;
    }
    return false;
  }
};

// The walk of one ray through the cells: a 3D DDA over cells, with whole
// nodes of the range tree's pyramid passed when Reduce::can_skip says they
// cannot matter (the coarsest such node).
template <class Sampler>
class RayWalk {
 public:
  using Cell = typename Sampler::Cell;
  RayWalk(const Grid& grid, const Sampler& sampler, const RangeTree* tree, bool exact)
      : sampler_(sampler), tree_(tree), exact_(exact) {
    n_[0] = grid.nx;
    n_[1] = grid.ny;
    n_[2] = grid.nz;
    for (int ax = 0; ax < 3; ++ax) cells_[ax] = cells_along(n_[ax]);
    if (tree_)
      for (int l = 0; l < tree_->levels(); ++l)
        levels_.push_back({tree_->lo_level(l).data(), tree_->hi_level(l).data(),
                           static_cast<std::size_t>(tree_->nodes(l, 0)), static_cast<std::size_t>(tree_->nodes(l, 1))});
  }

  // Reduces the samples of the ray over [t0, t1] (box-clipped) into red.
  void run(const IndexRay& r, double t0, double t1, Reduce* red, ProjectionStats* stats) const;

 private:
  double local(const IndexRay& r, int ax, double t, const int c[3]) const {
    return std::clamp(r.a[ax] + t * r.b[ax] - c[ax], 0.0, 1.0);
  }
  // F at t inside cell c; face_axis >= 0 puts the point exactly on that face.
  double sample(const Cell& p, const IndexRay& r, double t, const int c[3], int face_axis,
                const int step[3]) const {
    double f[3];
    for (int ax = 0; ax < 3; ++ax) f[ax] = local(r, ax, t, c);
    if (face_axis >= 0) f[face_axis] = step[face_axis] > 0 ? 1.0 : 0.0;
    return sampler_.eval(p, f);
  }
  int extrema(const Cell& p, const IndexRay& r, const int c[3], double t_in, double t_out,
              double out[2]) const;
  bool skip_block(const IndexRay& r, const int step[3], double t_end, int level, int c[3], double* t_in) const;
  int skippable_level(const Reduce& red, const int c[3]) const;

  const Sampler& sampler_;
  const RangeTree* tree_;
  // The tree's levels as flat arrays (the skip test runs per brick entered
  // and per change of the reduction).
  struct LevelView {
    const float *lo, *hi;
    std::size_t nx, ny;
  };
  std::vector<LevelView> levels_;
  bool exact_;
  int n_[3], cells_[3];
};

// Exact mode (trilinear): the extrema of the cubic F(t) inside (t_in, t_out)
// (eq. 2.3: trilinear along a line is a cubic), the roots of its derivative.
template <class Sampler>
int RayWalk<Sampler>::extrema(const Cell& p, const IndexRay& r, const int c[3], double t_in,
                              double t_out, double out[2]) const {
  if constexpr (std::is_same_v<Sampler, FieldSampler>) {
    return 0;
  } else {
    const double* v = p.c;
    // Polynomial coefficients of the cell in local x, y, z.
    const double kx = v[1] - v[0], ky = v[2] - v[0], kz = v[4] - v[0];
    const double kxy = v[3] - v[1] - v[2] + v[0], kxz = v[5] - v[1] - v[4] + v[0];
    const double kyz = v[6] - v[2] - v[4] + v[0];
    const double kxyz = v[7] - v[3] - v[5] - v[6] + v[1] + v[2] + v[4] - v[0];
    const double x0 = local(r, 0, t_in, c), y0 = local(r, 1, t_in, c), z0 = local(r, 2, t_in, c);
    const double bx = r.b[0], by = r.b[1], bz = r.b[2];
    // F(t_in + s) = c0 + c1 s + c2 s^2 + c3 s^3; derivative 3 c3 s^2 + 2 c2 s + c1.
    const double c3 = kxyz * bx * by * bz;
    const double c2 = kxy * bx * by + kxz * bx * bz + kyz * by * bz + kxyz * (x0 * by * bz + y0 * bx * bz + z0 * bx * by);
    const double c1 = kx * bx + ky * by + kz * bz + kxy * (x0 * by + y0 * bx) + kxz * (x0 * bz + z0 * bx) +
                      kyz * (y0 * bz + z0 * by) + kxyz * (x0 * y0 * bz + x0 * z0 * by + y0 * z0 * bx);
    const double qa = 3 * c3, qb = 2 * c2, qc = c1;
    double roots[2];
    int nr = 0;
    const double scale = std::abs(qa) + std::abs(qb) + std::abs(qc);
    if (!(scale > 0)) return 0;
    if (std::abs(qa) <= 1e-14 * scale) {
      if (std::abs(qb) > 1e-14 * scale) roots[nr++] = -qc / qb;
    } else {
      const double disc = qb * qb - 4 * qa * qc;
      if (disc >= 0) {
        // The stable pair of quadratic roots.
        const double q = -0.5 * (qb + std::copysign(std::sqrt(disc), qb));
        if (q != 0) roots[nr++] = q / qa;
        roots[nr++] = q != 0 ? qc / q : -qb / (2 * qa);
      }
    }
    int k = 0;
    for (int i = 0; i < nr; ++i)
      if (roots[i] > 0 && roots[i] < t_out - t_in) out[k++] = t_in + roots[i];
    return k;
  }
}

// Pass the level-`level` node holding cell c: move c and t_in to where the
// ray enters the next node. False when the ray ends first.
template <class Sampler>
bool RayWalk<Sampler>::skip_block(const IndexRay& r, const int step[3], double t_end, int level, int c[3],
                                  double* t_in) const {
  const int B = RangeTree::kBrick << level;
  int lo[3], hi[3];  // the node's cells [lo, hi)
  for (int ax = 0; ax < 3; ++ax) {
    lo[ax] = c[ax] / B * B;
    hi[ax] = std::min(lo[ax] + B, cells_[ax]);
  }
  return dda::leave_box(r, step, lo, hi, cells_, t_end, c, t_in);
}

// The coarsest level whose node holding cell c cannot change the result
// (-1: not even the brick). A node bounds its children, so the levels that
// can be skipped are 0 .. the returned one.
template <class Sampler>
int RayWalk<Sampler>::skippable_level(const Reduce& red, const int c[3]) const {
  int level = -1;
  // Cells are >= 0: the node on level l by shifts (kBrick = 4 = 1 << 2).
  static_assert(RangeTree::kBrick == 4);
  for (int l = 0; l < static_cast<int>(levels_.size()); ++l) {
    const LevelView& v = levels_[static_cast<std::size_t>(l)];
    const unsigned sh = 2u + static_cast<unsigned>(l);
    const std::size_t at = (static_cast<unsigned>(c[0]) >> sh) +
                           v.nx * ((static_cast<unsigned>(c[1]) >> sh) + v.ny * (static_cast<unsigned>(c[2]) >> sh));
    if (!red.can_skip(v.lo[at], v.hi[at])) break;
    level = l;
  }
  return level;
}

template <class Sampler>
void RayWalk<Sampler>::run(const IndexRay& r, double t_start, double t_end, Reduce* red,
                           ProjectionStats* stats) const {
  // Set up the 3D DDA (dda.h): the start cell and the steps.
  int c[3], step[3];
  dda::steps(r, step);
  for (int ax = 0; ax < 3; ++ax) c[ax] = dda::cell_at(r, ax, t_start, false, 0, cells_[ax] - 1);
  const int c_start[3] = {c[0], c[1], c[2]};
  std::int64_t visited = 0;
  // Every cell the DDA passed from c_start to c_end was visited or skipped.
  auto count = [&](const int c_end[3]) {
    stats->cells_visited += visited;
    stats->cells_skipped += std::max<std::int64_t>(dda::cells_crossed(c_start, c_end) - visited, 0);
  };
  auto end_of_ray = [&] {
    int ce[3];
    dda::end_cell(r, t_end, step, c_start, cells_, ce);
    count(ce);
  };
  // The sample where the ray enters the box (or slab).
  red->feed(sample(sampler_.load(c), r, t_start, c, -1, step));
  ++stats->samples;
  double t_in = t_start;
  // Per axis, t of the next cell face (kept between steps: a step changes
  // one axis' cell, a skip all three).
  double t_face[3];
  for (int ax = 0; ax < 3; ++ax) t_face[ax] = dda::next_face(r, ax, c[ax], step[ax]);
  // Whether the skip test must be made: its answer depends only on the
  // brick the cell is in (every node holding the cell holds its brick) and
  // on the reduction's state, so it is made again only when either changed.
  bool new_brick = true;
  std::uint32_t changes = red->changes;
  Cell p{};
  bool have_cell = false;  // p holds the cell before a DDA step along moved_axis
  int moved_axis = 0;
  for (;;) {
    if (red->done) return count(c);
    // Skip nodes that cannot change the result (ch. 8.1).
    if (tree_ && (new_brick || changes != red->changes)) {
      new_brick = false;
      changes = red->changes;
      const int level = skippable_level(*red, c);
      if (level >= 0) {
        if (!skip_block(r, step, t_end, level, c, &t_in)) return end_of_ray();
        for (int ax = 0; ax < 3; ++ax) t_face[ax] = dda::next_face(r, ax, c[ax], step[ax]);
        new_brick = true;
        have_cell = false;
        continue;
      }
    }
    // Exit of this cell: the nearest next cell face (DDA step).
    int axis = -1;
    double t_out = t_end;
    for (int ax = 0; ax < 3; ++ax) {
      if (t_face[ax] < t_out) {
        t_out = t_face[ax];
        axis = ax;
      }
    }
    t_out = std::max(t_out, t_in);
    const bool last_cell = axis < 0 || c[axis] + step[axis] < 0 || c[axis] + step[axis] >= cells_[axis];
    ++visited;
    // The cell's samples: moved over from the cell before when the DDA
    // stepped from a sampled one, else read.
    if (have_cell) sampler_.advance(&p, c, moved_axis, step[moved_axis]);
    else p = sampler_.load(c);
    have_cell = false;
    // Points in this cell: the cubic's extrema (exact mode), then the exit.
    double pts[3];
    int np = exact_ ? extrema(p, r, c, t_in, t_out, pts) : 0;
    if (np == 2 && pts[0] > pts[1]) std::swap(pts[0], pts[1]);
    pts[np++] = t_out;
    for (int i = 0; i < np && !red->done; ++i) {
      const bool face = i == np - 1 && axis >= 0 && t_out < t_end;
      red->feed(sample(p, r, pts[i], c, face ? axis : -1, step));
      ++stats->samples;
    }
    if (red->done) return count(c);
    if (last_cell || t_out >= t_end) return end_of_ray();
    // DDA step into the neighbouring cell.
    c[axis] += step[axis];
    t_face[axis] = dda::next_face(r, axis, c[axis], step[axis]);
    have_cell = true;
    moved_axis = axis;
    // Cells are >= 0 and kBrick a power of two: a mask, no division.
    static_assert((RangeTree::kBrick & (RangeTree::kBrick - 1)) == 0);
    new_brick = (static_cast<unsigned>(step[axis] > 0 ? c[axis] : c[axis] + 1) & (RangeTree::kBrick - 1u)) == 0;
    t_in = t_out;
  }
}

// ------------------------------------------------------------------- set-up

double finest_spacing(const Grid& grid) {
  double s = kInf;
  for (int c = 0; c < 3; ++c) s = std::min(s, length(grid.to_world.column(c)));
  return s > 0 && std::isfinite(s) ? s : 1.0;
}

Vec3 grid_centre(const Grid& grid) {
  return grid.to_world.transform_point({(grid.nx - 1) * 0.5, (grid.ny - 1) * 0.5, (grid.nz - 1) * 0.5});
}

// The plane's viewing direction and image up in LPS (projection.h).
void plane_axes(const PlaneSpec& plane, Vec3* normal, Vec3* up) {
  switch (plane.orientation) {
    case PlaneOrientation::Axial: *normal = {0, 0, 1}, *up = {0, -1, 0}; return;
    case PlaneOrientation::Coronal: *normal = {0, 1, 0}, *up = {0, 0, 1}; return;
    case PlaneOrientation::Sagittal: *normal = {-1, 0, 0}, *up = {0, 0, 1}; return;
    case PlaneOrientation::Oblique: *normal = plane.normal, *up = plane.up; return;
  }
}

void check_spec(const ProjectionSpec& spec, const Filter& filter) {
  if (spec.width < 1 || spec.width > kMaxSide) fail("width", "must be in [1, 16384]");
  if (spec.height < 1 || spec.height > kMaxSide) fail("height", "must be in [1, 16384]");
  if (spec.window && !(std::isfinite(spec.window->center) && std::isfinite(spec.window->width) &&
                       spec.window->width > 0))
    fail("window", "center must be finite and width positive");
  if (spec.mode == ProjectionMode::Mpr) return;
  if (spec.slab && !(spec.slab->near_mm >= 0 && spec.slab->far_mm > spec.slab->near_mm))
    fail("slab", "must have 0 <= near < far");
  if (spec.exact && !is_trilinear(filter)) fail("exact", "only available with the trilinear filter");
  if (spec.mode == ProjectionMode::Cvp && !std::isfinite(spec.threshold)) fail("threshold", "must be finite");
}

// Run body(px, py) over every pixel, in tiles, with per-tile stats summed
// in tile order (the same for any thread count).
template <class Body>
void for_tiles(int width, int height, int threads, ProjectionStats* total, const Body& body) {
  const int tx = (width + kTile - 1) / kTile, ty = (height + kTile - 1) / kTile;
  std::vector<ProjectionStats> per_tile(static_cast<std::size_t>(tx) * ty);
  tbb::task_arena arena(threads > 0 ? threads : tbb::task_arena::automatic);
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, tx * ty), [&](const tbb::blocked_range<int>& range) {
      for (int t = range.begin(); t < range.end(); ++t) {
        const int x0 = (t % tx) * kTile, y0 = (t / tx) * kTile;
        for (int py = y0; py < std::min(y0 + kTile, height); ++py)
          for (int px = x0; px < std::min(x0 + kTile, width); ++px) body(px, py, &per_tile[t]);
      }
    });
  });
  for (const ProjectionStats& s : per_tile) {
    total->rays += s.rays;
    total->cells_visited += s.cells_visited;
    total->cells_skipped += s.cells_skipped;
    total->samples += s.samples;
  }
}

// MPR: F at each pixel centre of the plane; NaN outside the grid box (a
// point within 1e-6 voxel of a face counts as on it, so a plane through the
// first or last slice is not lost to rounding of the affine's inverse).
void project_mpr(const Grid& grid, const ProjectionSpec& spec, const Filter& filter, int threads,
                 ProjectionResult* out) {
  Vec3 n, up;
  plane_axes(spec.plane, &n, &up);
  if (!(length(n) > 0) || !std::isfinite(length(n))) fail("plane.normal", "must not be zero");
  if (!(length(up) > 0) || !std::isfinite(length(up))) fail("plane.up", "must not be zero");
  const Vec3 forward = normalize(n);
  const Vec3 right = normalize(cross(forward, up));
  if (!(length(right) > 0.5)) fail("plane.up", "must not be parallel to plane.normal");
  const Vec3 image_up = cross(right, forward);
  const double pixel = spec.plane.pixel_mm > 0 ? spec.plane.pixel_mm : finest_spacing(grid);
  if (!std::isfinite(pixel)) fail("plane.pixel_mm", "must be finite");
  const Vec3 point = spec.plane.point.value_or(grid_centre(grid));
  const Field field(grid, filter);
  const int n_[3] = {grid.nx, grid.ny, grid.nz};
  constexpr double kTol = 1e-6;
  for_tiles(spec.width, spec.height, threads, &out->stats, [&](int px, int py, ProjectionStats* st) {
    const double u = (px + 0.5) - 0.5 * spec.width, v = 0.5 * spec.height - (py + 0.5);
    const Vec3 world = point + right * (u * pixel) + image_up * (v * pixel);
    Vec3 p = grid.to_index.transform_point(world);
    float value = kNaN;
    bool inside = true;
    for (int ax = 0; ax < 3; ++ax) {
      if (!(p[ax] >= -kTol && p[ax] <= n_[ax] - 1 + kTol)) inside = false;
      p[ax] = std::clamp(p[ax], 0.0, n_[ax] - 1.0);
    }
    if (inside) {
      value = static_cast<float>(field.value(p));
      ++st->samples;
    }
    out->values[static_cast<std::size_t>(py) * spec.width + px] = value;
  });
}

// MIP / MinIP / CVP: one ray per pixel, walked by RayWalk.
template <class Sampler>
void project_rays(const Grid& grid, const ProjectionSpec& spec, const Sampler& sampler,
                  const RangeTree* tree, int threads, ProjectionResult* out) {
  const Camera camera(spec.camera, spec.width, spec.height);
  const RayWalk<Sampler> walk(grid, sampler, tree, spec.exact);
  const int n[3] = {grid.nx, grid.ny, grid.nz};
  const double near = spec.slab ? spec.slab->near_mm : 0.0, far = spec.slab ? spec.slab->far_mm : kInf;
  for_tiles(spec.width, spec.height, threads, &out->stats, [&](int px, int py, ProjectionStats* st) {
    ++st->rays;
    const IndexRay r = to_index_ray(grid, camera.ray(px, py));
    Reduce red{spec.mode, spec.threshold};
    double t0, t1;
    if (clip_to_box(r, n, near, far, &t0, &t1) && std::isfinite(t1)) walk.run(r, t0, t1, &red, st);
    out->values[static_cast<std::size_t>(py) * spec.width + px] =
        std::isnan(red.best) ? kNaN : static_cast<float>(red.best);
  });
}

}  // namespace

ProjectionResult project(const Grid& grid, const ProjectionSpec& spec, int threads, const RangeTree* tree) {
  const auto t0 = std::chrono::steady_clock::now();
  std::unique_ptr<Filter> filter;
  try {
    filter = make_filter(spec.filter);
  } catch (const std::invalid_argument& e) {
    fail("filter", e.what());
  }
  check_spec(spec, *filter);
  if (grid.empty()) throw std::invalid_argument("grid: no samples");
  ProjectionResult out;
  out.width = spec.width;
  out.height = spec.height;
  out.values.assign(static_cast<std::size_t>(spec.width) * spec.height, kNaN);
  if (spec.mode == ProjectionMode::Mpr) {
    project_mpr(grid, spec, *filter, threads, &out);
  } else {
    // The range tree: the caller's when it fits, else built here. A grid
    // with one sample on an axis has none (usable() false): no skipping.
    RangeTree own;
    if (spec.skip && tree && !(tree->fits(grid) && tree->fits(*filter)))
      throw std::invalid_argument("tree: built for another grid or filter");
    if (spec.skip && !tree) {
      own = RangeTree::build(grid, *filter);
      tree = &own;
    }
    if (!spec.skip || !tree->usable()) tree = nullptr;
    if (is_trilinear(*filter)) {
      grid.visit([&](const auto* samples) {
        using T = std::remove_cv_t<std::remove_pointer_t<decltype(samples)>>;
        project_rays(grid, spec, TrilinearSampler<T>(grid), tree, threads, &out);
      });
    } else {
      const Field field(grid, *filter);
      project_rays(grid, spec, FieldSampler(field), tree, threads, &out);
    }
  }
  out.stats.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

Window default_window(const Grid& grid, const std::optional<Window>& volume_window) {
  if (volume_window && std::isfinite(volume_window->center) && volume_window->width > 0) return *volume_window;
  const double lo = grid.min_value(), hi = grid.max_value();
  Window w;
  w.center = 0.5 * (lo + hi);
  w.width = hi > lo ? hi - lo : 1.0;
  return w;
}

std::uint8_t window_grey(float value, const Window& window) {
  if (std::isnan(value)) return 0;
  const double lo = window.center - 0.5 * window.width;
  const double g = std::floor(255.0 * ((static_cast<double>(value) - lo) / window.width) + 0.5);
  return static_cast<std::uint8_t>(std::clamp(g, 0.0, 255.0));
}

Image8 to_grey(const ProjectionResult& result, const Window& window) {
  if (!(window.width > 0) || !std::isfinite(window.center)) fail("window", "center must be finite and width positive");
  Image8 img;
  img.width = result.width;
  img.height = result.height;
  img.channels = 1;
  img.pixels.resize(result.values.size());
  for (std::size_t i = 0; i < result.values.size(); ++i) img.pixels[i] = window_grey(result.values[i], window);
  return img;
}

}  // namespace isocast
