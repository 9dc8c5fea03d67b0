// Strict JSON mapping of ProjectionSpec (fields: projection_json.h). The
// camera and filter go through parse_scene, so they follow exactly the rules
// (and error messages) of scenes.
#include "render/projection_json.h"

#include <cmath>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "render/json_text.h"
#include "render/scene.h"
#include "render/scene_json.h"

namespace isocast {
namespace {

using nlohmann::json;

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw std::invalid_argument(path + ": " + what);
}

void only_keys(const json& j, const std::string& path, std::initializer_list<const char*> allowed) {
  if (!j.is_object()) fail(path, "must be an object");
  for (const auto& [key, value] : j.items()) {
    bool ok = false;
    for (const char* a : allowed) ok = ok || key == a;
    if (!ok) fail(path == "projection" ? key : path + "." + key, "unknown key");
  }
}

double number(const json& j, const std::string& path) {
  if (!j.is_number()) fail(path, "must be a number");
  const double v = j.get<double>();
  if (!std::isfinite(v)) fail(path, "must be finite");
  return v;
}

bool boolean(const json& j, const std::string& path) {
  if (!j.is_boolean()) fail(path, "must be true or false");
  return j.get<bool>();
}

Vec3 vec3(const json& j, const std::string& path) {
  if (!j.is_array() || j.size() != 3) fail(path, "must be an array of 3 numbers");
  return {number(j[0], path + "[0]"), number(j[1], path + "[1]"), number(j[2], path + "[2]")};
}

Vec3 nonzero_vec3(const json& j, const std::string& path) {
  const Vec3 v = vec3(j, path);
  if (!(length(v) > 0)) fail(path, "must not be zero");
  return v;
}

ProjectionMode parse_mode(const json& j) {
  if (!j.is_string()) fail("mode", "must be a string");
  const std::string m = j.get<std::string>();
  if (m == "mpr") return ProjectionMode::Mpr;
  if (m == "mip") return ProjectionMode::Mip;
  if (m == "minip") return ProjectionMode::MinIp;
  if (m == "cvp") return ProjectionMode::Cvp;
  fail("mode", "must be \"mpr\", \"mip\", \"minip\" or \"cvp\"");
}

// "window": {"center", "width"} | {"lo", "hi"}.
Window parse_window(const json& j) {
  only_keys(j, "window", {"center", "width", "lo", "hi"});
  const bool cw = j.contains("center") || j.contains("width");
  const bool lh = j.contains("lo") || j.contains("hi");
  if (cw == lh) fail("window", "give \"center\" and \"width\", or \"lo\" and \"hi\"");
  Window w;
  if (cw) {
    if (!j.contains("center")) fail("window.center", "required");
    if (!j.contains("width")) fail("window.width", "required");
    w.center = number(j["center"], "window.center");
    w.width = number(j["width"], "window.width");
    if (!(w.width > 0)) fail("window.width", "must be positive");
  } else {
    if (!j.contains("lo")) fail("window.lo", "required");
    if (!j.contains("hi")) fail("window.hi", "required");
    const double lo = number(j["lo"], "window.lo"), hi = number(j["hi"], "window.hi");
    if (!(hi > lo)) fail("window.hi", "must be greater than window.lo");
    w.center = 0.5 * (lo + hi);
    w.width = hi - lo;
  }
  return w;
}

PlaneSpec parse_plane(const json& j, const Grid& grid) {
  only_keys(j, "plane", {"orientation", "point", "normal", "up", "pixel_mm"});
  PlaneSpec p;
  if (j.contains("orientation")) {
    if (!j["orientation"].is_string()) fail("plane.orientation", "must be a string");
    const std::string o = j["orientation"].get<std::string>();
    if (o == "axial") p.orientation = PlaneOrientation::Axial;
    else if (o == "coronal") p.orientation = PlaneOrientation::Coronal;
    else if (o == "sagittal") p.orientation = PlaneOrientation::Sagittal;
    else if (o == "oblique") p.orientation = PlaneOrientation::Oblique;
    else fail("plane.orientation", "must be \"axial\", \"coronal\", \"sagittal\" or \"oblique\"");
  }
  const bool oblique = p.orientation == PlaneOrientation::Oblique;
  for (const char* key : {"normal", "up"}) {
    const std::string path = std::string("plane.") + key;
    if (!oblique && j.contains(key)) fail(path, "only for the oblique orientation");
    if (oblique && !j.contains(key)) fail(path, "required for the oblique orientation");
  }
  if (oblique) {
    p.normal = nonzero_vec3(j["normal"], "plane.normal");
    p.up = nonzero_vec3(j["up"], "plane.up");
    if (!(length(cross(normalize(p.normal), normalize(p.up))) > 1e-6))
      fail("plane.up", "must not be parallel to plane.normal");
  }
  p.point = j.contains("point")
                ? vec3(j["point"], "plane.point")
                : grid.to_world.transform_point({(grid.nx - 1) * 0.5, (grid.ny - 1) * 0.5, (grid.nz - 1) * 0.5});
  if (j.contains("pixel_mm")) {
    p.pixel_mm = number(j["pixel_mm"], "plane.pixel_mm");
    if (!(p.pixel_mm > 0)) fail("plane.pixel_mm", "must be positive");
  } else {
    p.pixel_mm = std::numeric_limits<double>::infinity();
    for (int c = 0; c < 3; ++c) p.pixel_mm = std::min(p.pixel_mm, length(grid.to_world.column(c)));
    if (!(p.pixel_mm > 0) || !std::isfinite(p.pixel_mm)) p.pixel_mm = 1;
  }
  return p;
}

SlabSpec parse_slab(const json& j) {
  only_keys(j, "slab", {"near", "far"});
  SlabSpec s;
  if (j.contains("near")) s.near_mm = number(j["near"], "slab.near");
  if (j.contains("far")) s.far_mm = number(j["far"], "slab.far");
  if (s.near_mm < 0) fail("slab.near", "must not be negative");
  if (!(s.far_mm > s.near_mm)) fail("slab.far", "must be greater than slab.near");
  return s;
}

// Camera and filter through the scene parser (same fields, same errors),
// over the fitted default camera of the grid (an anterior view).
void parse_camera_and_filter(const json& j, const Grid& grid, ProjectionSpec* spec) {
  json scene{{"tissues", json::array({json{{"iso", 0}}})}, {"width", spec->width}, {"height", spec->height}};
  if (j.contains("camera")) scene["camera"] = j["camera"];
  if (j.contains("filter")) scene["filter"] = j["filter"];
  Scene base = default_scene(grid, 0.f);
  base.width = spec->width;
  base.height = spec->height;
  const Scene s = parse_scene(scene.dump(), base);
  spec->camera = s.camera;
  spec->filter = s.filter;
}

json vec_json(const Vec3& v) { return json::array({v.x, v.y, v.z}); }

}  // namespace

ProjectionSpec parse_projection(const std::string& json_text, const Grid& grid) {
  json j = parse_json(json_text, "projection");
  only_keys(j, "projection", {"mode", "width", "height", "filter", "window", "plane", "camera", "slab",
                              "threshold", "exact", "skip"});
  if (!j.contains("mode")) fail("mode", "required");
  ProjectionSpec spec;
  spec.mode = parse_mode(j["mode"]);
  const bool mpr = spec.mode == ProjectionMode::Mpr, cvp = spec.mode == ProjectionMode::Cvp;
  // Fields of another mode would be silently ignored: reject them.
  for (const char* key : {"camera", "slab", "exact", "skip"})
    if (mpr && j.contains(key)) fail(key, "not used by mode \"mpr\"");
  if (!mpr && j.contains("plane")) fail("plane", "only for mode \"mpr\"");
  if (!cvp && j.contains("threshold")) fail("threshold", "only for mode \"cvp\"");
  if (cvp && !j.contains("threshold")) fail("threshold", "required for mode \"cvp\"");
  for (const char* key : {"width", "height"}) {
    if (!j.contains(key)) continue;
    const json& v = j[key];
    if (!v.is_number_integer()) fail(key, "must be an integer");
    const long long n = v.get<long long>();
    if (n < 1 || n > 16384) fail(key, "must be in [1, 16384]");
    (std::string(key) == "width" ? spec.width : spec.height) = static_cast<int>(n);
  }
  parse_camera_and_filter(j, grid, &spec);
  if (j.contains("window")) spec.window = parse_window(j["window"]);
  if (mpr) spec.plane = parse_plane(j.contains("plane") ? j["plane"] : json::object(), grid);
  if (j.contains("slab")) spec.slab = parse_slab(j["slab"]);
  if (cvp) spec.threshold = number(j["threshold"], "threshold");
  if (j.contains("exact")) spec.exact = boolean(j["exact"], "exact");
  if (j.contains("skip")) spec.skip = boolean(j["skip"], "skip");
  if (spec.exact && spec.filter.name != "trilinear") fail("exact", "only available with the trilinear filter");
  return spec;
}

std::string projection_to_json(const ProjectionSpec& spec) {
  static const char* kModes[] = {"mpr", "mip", "minip", "cvp"};
  json j{{"mode", kModes[static_cast<int>(spec.mode)]}, {"width", spec.width}, {"height", spec.height}};
  if (spec.filter.name == "cubic") j["filter"] = json{{"name", "cubic"}, {"B", spec.filter.B}, {"C", spec.filter.C}};
  else if (spec.filter.name == "quartic") j["filter"] = json{{"name", "quartic"}, {"a", spec.filter.a}};
  else j["filter"] = spec.filter.name;
  if (spec.window) j["window"] = json{{"center", spec.window->center}, {"width", spec.window->width}};
  if (spec.mode == ProjectionMode::Mpr) {
    static const char* kOrient[] = {"axial", "coronal", "sagittal", "oblique"};
    json p{{"orientation", kOrient[static_cast<int>(spec.plane.orientation)]}};
    if (spec.plane.point) p["point"] = vec_json(*spec.plane.point);
    if (spec.plane.orientation == PlaneOrientation::Oblique) {
      p["normal"] = vec_json(spec.plane.normal);
      p["up"] = vec_json(spec.plane.up);
    }
    if (spec.plane.pixel_mm > 0) p["pixel_mm"] = spec.plane.pixel_mm;
    j["plane"] = p;
    return j.dump();
  }
  const CameraSpec& c = spec.camera;
  const bool ortho = c.projection == Projection::Orthographic;
  json cam{{"projection", ortho ? "orthographic" : "perspective"},
           {"position", vec_json(c.position)},
           {"look_at", vec_json(c.look_at)},
           {"up", vec_json(c.up)}};
  if (ortho) cam["height_mm"] = c.height_mm;
  else cam["fov_deg"] = c.fov_deg;
  j["camera"] = cam;
  if (spec.slab) {
    json s{{"near", spec.slab->near_mm}};
    if (std::isfinite(spec.slab->far_mm)) s["far"] = spec.slab->far_mm;
    j["slab"] = s;
  }
  if (spec.mode == ProjectionMode::Cvp) j["threshold"] = spec.threshold;
  j["exact"] = spec.exact;
  j["skip"] = spec.skip;
  return j.dump();
}

}  // namespace isocast
