// ProjectionSpec <-> JSON (nlohmann-json stays inside projection_json.cpp).
//
// {
//   "mode": "mpr" | "mip" | "minip" | "cvp",            (required)
//   "width": 512, "height": 512,                        (1..16384)
//   "filter": "trilinear" | {"name": "cubic", "B": b, "C": c} | ...  (as scenes)
//   "window": {"center": c, "width": w} | {"lo": l, "hi": h},
//                                                       (w > 0, h > l; default:
//                                                        the volume's window,
//                                                        else the data range)
//   mpr only:
//   "plane": {"orientation": "axial" | "coronal" | "sagittal" | "oblique",
//             "point": [x, y, z],                       (LPS mm; default: grid centre)
//             "normal": [x, y, z], "up": [x, y, z],     (oblique only, both required)
//             "pixel_mm": p},                           (> 0; default: finest spacing)
//   mip / minip / cvp only:
//   "camera": {...},                                    (as scenes)
//   "slab": {"near": n, "far": f},                      (mm along each ray, 0 <= n < f)
//   "exact": false,                                     (trilinear only)
//   "skip": true,                                       (range-tree skipping)
//   cvp only:
//   "threshold": t                                      (required for cvp)
// }
// Fields of another mode are rejected (e.g. "plane" with "mip"), so a
// request never carries a setting that is silently ignored.
#pragma once

#include <string>

#include "render/grid.h"
#include "render/projection.h"

namespace isocast {

// Strict: unknown keys, wrong types, out-of-range values and malformed JSON
// throw std::invalid_argument naming the field path ("plane.normal: must not
// be zero"). `grid` resolves the defaults that depend on it: the plane's
// point (grid centre) and pixel_mm (finest spacing).
ProjectionSpec parse_projection(const std::string& json_text, const Grid& grid);
std::string projection_to_json(const ProjectionSpec& spec);

}  // namespace isocast
