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
// the trilinear field along the ray. Bricks of the volume's range tree
// (render/range_tree.h, the structure the iso-surface walk uses too: the
// coarsest node of its pyramid) whose bound on F cannot raise the running
// maximum (lower the running minimum) are passed without sampling (section
// 8.1, closing paragraph); skipping never changes the result, bit for bit
// (the bound holds every value a sample there could take).
//
// CVP: along each ray, the first sample above `threshold` starts the first
// vessel; the walk follows it while the samples stay above the threshold and
// stops at the first sample at or below it (the ray has left the vessel). The
// pixel is the maximum of the samples inside that first vessel. Rays on which
// no sample exceeds the threshold are NaN (background). Before the vessel,
// nodes whose bound is at or below the threshold are skipped.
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
#include "render/range_tree.h"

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
  bool skip = true;              // range-tree skipping (off only for tests/benchmarks)
};

struct ProjectionStats {
  std::int64_t rays = 0;           // rays cast (MPR: 0)
  std::int64_t cells_visited = 0;  // cells sampled
  std::int64_t cells_skipped = 0;  // cells passed inside skipped nodes
  std::int64_t samples = 0;        // field evaluations (MPR: one per pixel inside)
  double ms = 0;                   // project() wall time
};

struct ProjectionResult {
  int width = 0, height = 0;
  std::vector<float> values;  // width * height, row 0 at the top, NaN = none
  ProjectionStats stats;
};

// Throws std::invalid_argument naming the field for a degenerate spec
// (width, camera, plane.normal/up, pixel_mm, slab, exact with a non-trilinear
// filter). threads <= 0: every core. The image is the same for any thread
// count. `tree` (MIP/MinIP/CVP with skip): the grid's range tree built
// with spec.filter (RangeTree::fits, else std::invalid_argument), as a
// volume's Pipeline keeps it; null builds one for this call (a pass over
// the samples).
ProjectionResult project(const Grid& grid, const ProjectionSpec& spec, int threads = 0,
                         const RangeTree* tree = nullptr);

// The volume's window when it has one, else the data range
// (center = (min + max) / 2, width = max - min, or 1 for a constant grid).
Window default_window(const Grid& grid, const std::optional<Window>& volume_window);

// Linear window: grey = round(255 (v - (center - width/2)) / width), clamped
// to [0, 255]; NaN (nothing there) is 0. A one-channel image.
std::uint8_t window_grey(float value, const Window& window);
Image8 to_grey(const ProjectionResult& result, const Window& window);

}  // namespace isocast
