// Scene <-> JSON (nlohmann-json stays inside scene_json.cpp).
//
// {
//   "width": 512, "height": 512,
//   "camera": {"projection": "orthographic" | "perspective",
//              "position": [x, y, z], "look_at": [x, y, z], "up": [x, y, z],
//              "height_mm": h | "fov_deg": f},
//   "tissues": [{"iso": v, "name": "bone", "color": [r, g, b]}],
//   "filter": "trilinear" | {"name": "cubic", "B": b, "C": c} | {"name": "quartic", "a": a},
//   "gradient": "central" | "intermediate" | "congruent" | "surface",
//   "accuracy": {"epsilon_mm": e} | {"bisections": n},
//   "method": "iso" | "fixed-step", "step_voxels": s,
//   "exact": false
// }
// Only "tissues" is required; the rest defaults as in scene.h (camera
// fields missing from "camera" keep the defaults of `base`).
#pragma once

#include <string>

#include "render/scene.h"

namespace isocast {

// Strict: unknown keys, wrong types and out-of-range values throw
// std::invalid_argument naming the field path ("camera.fov_deg: must be in
// (0, 180)"); malformed JSON throws std::invalid_argument too.
Scene parse_scene(const std::string& json_text, const Scene& base = Scene{});
std::string scene_to_json(const Scene& scene);

// Re-compositing changes (render/composite.h) applied to a scene, as strict:
// {"tissues": [partial tissues matched by index: "color" | "hls", "opacity",
//  "visible", "shading"], "cut_planes": [...] (replaces the list),
//  "light": {...}}. Per tissue the scene also takes "iso_high", "hls",
// "opacity", "visible", "shading"; per scene "light", "cut_planes",
// "layers" (render/scene.h).
Scene apply_changes(const Scene& base, const std::string& changes_json);

}  // namespace isocast
