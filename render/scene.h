// A scene: what to render and how. Plain data, validated once by the JSON
// parser (scene_json.h) or by the renderer.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "render/camera.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/traverse.h"

namespace isocast {

struct Tissue {
  float iso = 0;
  std::string name;
  std::array<double, 3> color{1, 1, 1};  // linear RGB in [0, 1]
};

struct Scene {
  int width = 512;
  int height = 512;
  CameraSpec camera;
  std::vector<Tissue> tissues;  // at least one
  FilterSpec filter;            // default trilinear
  // "central" (default, eq. 2.11), "intermediate", "congruent" or "surface".
  std::string gradient = "central";
  TraversalOptions traversal;   // accuracy, method, step_voxels, exact
};

// The default scene for a grid: an anterior view (the camera in front of
// the patient, at -P, looking along +P in LPS, superior up, so the
// patient's left is on the image's right), orthographic, 512x512, fitting
// the whole grid box with 5 % margin, one tissue at `iso`.
Scene default_scene(const Grid& grid, float iso);

// The iso-value default_scene uses when none is given: 400 (bone, in HU)
// when the data range contains it, else the middle of the data range.
float default_iso(const Grid& grid);

}  // namespace isocast
