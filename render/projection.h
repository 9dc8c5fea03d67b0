// The other projections of Bosma 2000, chapter 3: multi-planar
// reformatting (MPR), maximum and minimum intensity projection (MIP, MinIP,
// section 3.3.1) and closest vessel projection (CVP, section 3.3.2).
//
// Every mode produces a float image of field values (row 0 at the top, NaN
// where the plane or ray misses the grid box, or, for CVP, where no vessel
// lies on the ray); to_grey() maps it through a window to 8 bits.
//
// MPR samples the chosen filter's reconstruction F (render/field.h) at the
// pixel centres of a plane. The plane's image axes follow the radiological
// views, in LPS (CONVENTIONS.md):
//   axial    seen from the feet:        image right = +L (patient's left),
//                                       image up = -P (anterior);
//   coronal  seen from the front:       image right = +L, image up = +S;
//   sagittal seen from patient's left:  image right = +P (posterior),
//                                       image up = +S (anterior on the left).
//   oblique  `normal` is the viewing direction (into the plane), `up` the
//            image's up; right = normal x up, up' = right x normal, as the
//            camera does (axial is oblique with normal +S, up -P; coronal
//            normal +P, up +S; sagittal normal -L, up +S).
// Pixel (px, py) lies at point + ((px + 0.5) - width/2) pixel_mm right
//                           - ((py + 0.5) - height/2) pixel_mm up'.
//
// MIP / MinIP walk each camera ray through the cells (a 3D DDA in index
// space) and sample F where the ray enters the box (or slab), at every cell
// face it crosses and where it leaves. The value found is the maximum
// (minimum) of F over those face crossings; inside a cell the trilinear
// field along the ray is a cubic whose maximum may lie between two faces:
// `exact` (trilinear only) also samples the cubic's extrema inside each cell
// (the roots of its derivative), which makes the result the true maximum of
// the trilinear field along the ray. Macro-cells (and the coarsest block of
// the bound pyramid, MacroRange) whose bound on F cannot raise the running
// maximum (lower the running minimum) are passed without sampling (section
// 8.1, closing paragraph); skipping never changes the result, bit for bit
// (the bound holds every value a sample there could take).
//
// CVP: along each ray, the first sample above `threshold` starts the first
// vessel; the walk follows it while the samples stay above the threshold and
// stops at the first sample at or below it (the ray has left the vessel). The
// pixel is the maximum of the samples inside that first vessel. Rays on which
// no sample exceeds the threshold are NaN (background). Before the vessel,
// macro-cells whose bound is at or below the threshold are skipped.
#pragma once

#include <cstdint>
#include <limits>
#include <optional>
#include <vector>

#include "core/geometry.h"
#include "core/image.h"
#include "core/volume.h"
#include "render/camera.h"
#include "render/filter.h"
#include "render/grid.h"

namespace isocast {

enum class ProjectionMode { Mpr, Mip, MinIp, Cvp };
enum class PlaneOrientation { Axial, Coronal, Sagittal, Oblique };

// The MPR plane (LPS mm).
struct PlaneSpec {
  PlaneOrientation orientation = PlaneOrientation::Axial;
  std::optional<Vec3> point;  // default: the grid's centre
  Vec3 normal{0, 0, 1};       // oblique only: viewing direction
  Vec3 up{0, -1, 0};          // oblique only: image up
  double pixel_mm = 0;        // <= 0: the grid's finest spacing
};

// A slab along each ray: only t in [near, far] (mm from the ray's origin).
struct SlabSpec {
  double near_mm = 0;
  double far_mm = std::numeric_limits<double>::infinity();
};

struct ProjectionSpec {
  ProjectionMode mode = ProjectionMode::Mip;
  int width = 512, height = 512;
  FilterSpec filter;
  // Display window; unset: the volume's window if any, else the data range
  // (default_window()).
  std::optional<Window> window;
  PlaneSpec plane;               // MPR
  CameraSpec camera;             // MIP, MinIP, CVP
  std::optional<SlabSpec> slab;  // MIP, MinIP, CVP
  double threshold = 0;          // CVP
  bool exact = false;            // MIP/MinIP/CVP, trilinear only (see above)
  bool skip = true;              // macro-cell skipping (off only for tests/benchmarks)
};

struct ProjectionStats {
  std::int64_t rays = 0;           // rays cast (MPR: 0)
  std::int64_t cells_visited = 0;  // cells sampled
  std::int64_t cells_skipped = 0;  // cells passed inside skipped macro-cells
  std::int64_t samples = 0;        // field evaluations (MPR: one per pixel inside)
  double ms = 0;                   // project() wall time
};

struct ProjectionResult {
  int width = 0, height = 0;
  std::vector<float> values;  // width * height, row 0 at the top, NaN = none
  ProjectionStats stats;
};

// Per macro-cell bounds [lo, hi] of F reconstructed with one filter: build
// once per (grid, filter) and pass to every project() on that grid.
// Trilinear takes the cell corners (F is their convex combination); any
// other filter the samples its taps read, c +- L^3 r (c, r their mid-point
// and half-range, L the filter's Lebesgue constant per axis). Above the
// macro-cells of kMacro cells a pyramid: level l has blocks of kMacro 2^l
// cells, each bounding its 2x2x2 children, up to one block for the grid,
// so a ray passes a large region that cannot matter in one step.
class MacroRange {
 public:
  static constexpr int kMacro = 8;  // level-0 block edge in cells
  static MacroRange build(const Grid& grid, const FilterSpec& filter);

  int levels() const { return static_cast<int>(levels_.size()); }
  // Blocks along each axis at a level (level 0: the macro-cells).
  int blocks_x(int level = 0) const { return levels_[level].n[0]; }
  int blocks_y(int level = 0) const { return levels_[level].n[1]; }
  int blocks_z(int level = 0) const { return levels_[level].n[2]; }
  int macro_x() const { return blocks_x(); }
  int macro_y() const { return blocks_y(); }
  int macro_z() const { return blocks_z(); }
  float lo(int mi, int mj, int mk, int level = 0) const { return levels_[level].lo[at(level, mi, mj, mk)]; }
  float hi(int mi, int mj, int mk, int level = 0) const { return levels_[level].hi[at(level, mi, mj, mk)]; }
  const FilterSpec& filter() const { return filter_; }
  // True when built for this grid's size and this filter.
  bool matches(const Grid& grid, const FilterSpec& filter) const;

 private:
  struct Level {
    int n[3] = {0, 0, 0};
    std::vector<float> lo, hi;
  };
  std::size_t at(int level, int mi, int mj, int mk) const {
    const Level& l = levels_[level];
    return mi + static_cast<std::size_t>(l.n[0]) * (mj + static_cast<std::size_t>(l.n[1]) * mk);
  }
  void build_pyramid();
  int nx_ = 0, ny_ = 0, nz_ = 0;
  FilterSpec filter_;
  std::vector<Level> levels_;
};

// Throws std::invalid_argument naming the field for a degenerate spec
// (width, camera, plane.normal/up, pixel_mm, slab, exact with a non-trilinear
// filter). threads <= 0: every core. The image is the same for any thread
// count. `ranges` (MIP/MinIP/CVP with skip) must match the grid and
// spec.filter; null builds them for this call.
ProjectionResult project(const Grid& grid, const ProjectionSpec& spec, int threads = 0,
                         const MacroRange* ranges = nullptr);

// The volume's window when it has one, else the data range
// (center = (min + max) / 2, width = max - min, or 1 for a constant grid).
Window default_window(const Grid& grid, const std::optional<Window>& volume_window);

// Linear window: grey = round(255 (v - (center - width/2)) / width), clamped
// to [0, 255]; NaN (nothing there) is 0. A one-channel image.
std::uint8_t window_grey(float value, const Window& window);
Image8 to_grey(const ProjectionResult& result, const Window& window);

}  // namespace isocast
