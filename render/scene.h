// A scene: what to render and how. Plain data, validated once by the JSON
// parser (scene_json.h) or by the renderer.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <vector>

#include "render/camera.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/traverse.h"

namespace isocast {

// Phong coefficients of a tissue: I = A + D (N.L) + S cos(beta)^n
// (Bosma 2000, eq. 4.1, ch. 8.4).
struct Shading {
  double ambient = 0.12;
  double diffuse = 0.75;
  double specular = 0.35;
  double exponent = 40;
};

struct Tissue {
  float iso = 0;
  std::string name;
  std::array<double, 3> color{1, 1, 1};  // linear RGB in [0, 1]
  // The deferred pipeline (ch. 8.4 to 8.7, render/composite.h).
  bool has_iso_high = false;  // an interval [iso, iso_high] (ch. 8.3)
  float iso_high = 0;
  bool use_hls = false;       // colour by HLS (ch. 8.5.2) instead of color
  double hue = 0;             // degrees, [0, 360)
  double saturation = 0;      // [0, 1]
  double opacity = 1;         // [0, 1]
  bool visible = true;
  Shading shading{};
};

// The light of the re-compositor. Head: along the view direction from the
// eye (L = O = -forward); directional: travelling along `direction` (world,
// unit); point at the eye (endoscopy): per pixel L = -ray direction.
enum class LightType { Head, Directional, PointAtEye };
struct Light {
  LightType type = LightType::Head;
  Vec3 direction{0, 0, 1};
};

// A cut plane removes the half-space its normal points into (ch. 8.7). Where
// it passes through a tissue's interior the cut face is drawn: "mpr" maps
// the field on the plane through window [lo, hi] and the plane's colour
// (color, or HLS hue/saturation), "flat" flat-shades it in the tissue's
// colour, "none" leaves it open. `invert` reverses the MPR grey (the high
// end of the window dark): a MONOCHROME1 series (DICOM PS3.3 C.7.6.3.1.2)
// shows its low values bright. Unset, it follows the volume
// (resolve_grey): the service and the CLI set it from the series.
enum class CutFace { Mpr, Flat, None };
struct CutPlane {
  Vec3 point;
  Vec3 normal{0, 0, 1};  // unit
  CutFace face = CutFace::Mpr;
  bool has_window = false;  // default window: the grid's data range
  double window_lo = 0, window_hi = 1;
  std::optional<bool> invert{};  // unset: not inverted, until resolve_grey
  std::array<double, 3> color{1, 1, 1};
  bool use_hls = false;
  double hue = 0, saturation = 0;
};

// Whether two views cast the same rays (every field equal, bit for bit),
// and whether two plane lists keep the same ray parts (points and normals;
// faces and colours aside).
bool same_view(const CameraSpec& a, const CameraSpec& b);
bool same_cuts(const std::vector<CutPlane>& a, const std::vector<CutPlane>& b);

struct Scene {
  int width = 512;
  int height = 512;
  CameraSpec camera;
  std::vector<Tissue> tissues;  // at least one
  FilterSpec filter;            // default trilinear
  // "central" (default, eq. 2.11), "intermediate", "congruent" or "surface".
  std::string gradient = "central";
  TraversalOptions traversal;   // accuracy, method, step_voxels, exact
  // The deferred pipeline (render/layers.h, render/composite.h).
  Light light;
  std::vector<CutPlane> cut_planes;
  int layers = 1;  // depth layers kept per tissue, [1, kMaxLayers]
  static constexpr int kMaxLayers = 8;
};

// Every cut plane whose `invert` is unset takes the volume's: true for a
// MONOCHROME1 series, so its MPR faces show as the modality meant them.
void resolve_grey(Scene* scene, bool monochrome1);

// The default scene for a grid: an anterior view (the camera in front of
// the patient, at -P, looking along +P in LPS, superior up, so the
// patient's left is on the image's right), orthographic, 512x512, fitting
// the whole grid box with 5 % margin, one tissue at `iso`.
Scene default_scene(const Grid& grid, float iso);

// The iso-value default_scene uses when none is given: 400 (bone, in HU)
// when the data range contains it, else the middle of the data range.
float default_iso(const Grid& grid);

}  // namespace isocast
