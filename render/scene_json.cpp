#include "render/scene_json.h"

#include <cmath>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "render/gradient.h"
#include "render/json_text.h"

namespace isocast {
namespace {

using nlohmann::json;

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw std::invalid_argument(path + ": " + what);
}

// Every key of object j must be one of `allowed`.
void only_keys(const json& j, const std::string& path, std::initializer_list<const char*> allowed) {
  if (!j.is_object()) fail(path.empty() ? "scene" : path, "must be an object");
  for (const auto& [key, value] : j.items()) {
    bool ok = false;
    for (const char* a : allowed) ok = ok || key == a;
    if (!ok) fail(path.empty() ? key : path + "." + key, "unknown key");
  }
}

double number(const json& j, const std::string& path) {
  if (!j.is_number()) fail(path, "must be a number");
  const double v = j.get<double>();
  if (!std::isfinite(v)) fail(path, "must be finite");
  return v;
}

long long integer(const json& j, const std::string& path, long long lo, long long hi) {
  if (!j.is_number_integer()) fail(path, "must be an integer");
  const long long v = j.get<long long>();
  if (v < lo || v > hi) fail(path, "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v;
}

std::string string(const json& j, const std::string& path) {
  if (!j.is_string()) fail(path, "must be a string");
  return j.get<std::string>();
}

Vec3 vec3(const json& j, const std::string& path) {
  if (!j.is_array() || j.size() != 3) fail(path, "must be an array of 3 numbers");
  return {number(j[0], path + "[0]"), number(j[1], path + "[1]"), number(j[2], path + "[2]")};
}

void parse_camera(const json& j, CameraSpec* cam) {
  only_keys(j, "camera", {"projection", "position", "look_at", "up", "height_mm", "fov_deg"});
  if (j.contains("projection")) {
    const std::string p = string(j["projection"], "camera.projection");
    if (p == "orthographic") cam->projection = Projection::Orthographic;
    else if (p == "perspective") cam->projection = Projection::Perspective;
    else fail("camera.projection", "must be \"orthographic\" or \"perspective\"");
  }
  const bool ortho = cam->projection == Projection::Orthographic;
  if (j.contains("position")) cam->position = vec3(j["position"], "camera.position");
  if (j.contains("look_at")) cam->look_at = vec3(j["look_at"], "camera.look_at");
  if (j.contains("up")) cam->up = vec3(j["up"], "camera.up");
  if (j.contains("height_mm")) {
    if (!ortho) fail("camera.height_mm", "only for the orthographic projection");
    cam->height_mm = number(j["height_mm"], "camera.height_mm");
    if (!(cam->height_mm > 0)) fail("camera.height_mm", "must be positive");
  }
  if (j.contains("fov_deg")) {
    if (ortho) fail("camera.fov_deg", "only for the perspective projection");
    cam->fov_deg = number(j["fov_deg"], "camera.fov_deg");
    if (!(cam->fov_deg > 0 && cam->fov_deg < 180)) fail("camera.fov_deg", "must be in (0, 180)");
  }
}

double unit_number(const json& j, const std::string& path) {
  const double v = number(j, path);
  if (v < 0 || v > 1) fail(path, "must be in [0, 1]");
  return v;
}

// "hls": {"hue": degrees in [0, 360), "saturation": [0, 1]} (ch. 8.5.2).
void parse_hls(const json& j, const std::string& path, double* hue, double* saturation) {
  only_keys(j, path, {"hue", "saturation"});
  if (!j.contains("hue")) fail(path + ".hue", "required");
  *hue = number(j["hue"], path + ".hue");
  if (*hue < 0 || *hue >= 360) fail(path + ".hue", "must be in [0, 360)");
  *saturation = j.contains("saturation") ? unit_number(j["saturation"], path + ".saturation") : 1.0;
}

void parse_shading(const json& j, const std::string& path, Shading* sh) {
  only_keys(j, path, {"ambient", "diffuse", "specular", "exponent"});
  if (j.contains("ambient")) sh->ambient = unit_number(j["ambient"], path + ".ambient");
  if (j.contains("diffuse")) sh->diffuse = unit_number(j["diffuse"], path + ".diffuse");
  if (j.contains("specular")) sh->specular = unit_number(j["specular"], path + ".specular");
  if (j.contains("exponent")) {
    sh->exponent = number(j["exponent"], path + ".exponent");
    if (sh->exponent < 0 || sh->exponent > 1000) fail(path + ".exponent", "must be in [0, 1000]");
  }
}

Vec3 unit_vec3(const json& j, const std::string& path) {
  const Vec3 v = vec3(j, path);
  const double len = length(v);
  if (!(len > 0)) fail(path, "must not be zero");
  // Already unit to rounding (as scene_to_json writes a normalised vector):
  // kept as is, so a scene round-trips through JSON bit for bit (normalising
  // twice can move the last bit; found by fuzz_scene).
  if (std::abs(len - 1) <= 1e-15) return v;
  return normalize(v);
}

// The compositing fields of a tissue; also applies a partial tissue (the
// changes of `isocast composite`).
void parse_tissue_look(const json& j, const std::string& path, Tissue* t) {
  if (j.contains("color") && j.contains("hls")) fail(path, "give at most one of \"color\" and \"hls\"");
  if (j.contains("color")) {
    const Vec3 c = vec3(j["color"], path + ".color");
    for (int a = 0; a < 3; ++a) {
      if (c[a] < 0 || c[a] > 1) fail(path + ".color", "components must be in [0, 1]");
      t->color[a] = c[a];
    }
    t->use_hls = false;
  }
  if (j.contains("hls")) {
    parse_hls(j["hls"], path + ".hls", &t->hue, &t->saturation);
    t->use_hls = true;
  }
  if (j.contains("opacity")) t->opacity = unit_number(j["opacity"], path + ".opacity");
  if (j.contains("visible")) {
    if (!j["visible"].is_boolean()) fail(path + ".visible", "must be true or false");
    t->visible = j["visible"].get<bool>();
  }
  if (j.contains("shading")) parse_shading(j["shading"], path + ".shading", &t->shading);
}

Tissue parse_tissue(const json& j, const std::string& path) {
  only_keys(j, path, {"iso", "name", "color", "iso_high", "hls", "opacity", "visible", "shading"});
  Tissue t;
  if (!j.contains("iso")) fail(path + ".iso", "required");
  const double iso = number(j["iso"], path + ".iso");
  if (std::abs(iso) > 3.4e38) fail(path + ".iso", "out of float range");
  t.iso = static_cast<float>(iso);
  if (j.contains("name")) t.name = string(j["name"], path + ".name");
  if (j.contains("iso_high")) {
    const double hi = number(j["iso_high"], path + ".iso_high");
    if (std::abs(hi) > 3.4e38) fail(path + ".iso_high", "out of float range");
    if (!(hi > t.iso)) fail(path + ".iso_high", "must be greater than iso");
    t.has_iso_high = true;
    t.iso_high = static_cast<float>(hi);
  }
  parse_tissue_look(j, path, &t);
  return t;
}

FilterSpec parse_filter(const json& j) {
  FilterSpec f;
  if (j.is_string()) {
    f.name = j.get<std::string>();
  } else if (j.is_object()) {
    if (!j.contains("name")) fail("filter.name", "required");
    f.name = string(j["name"], "filter.name");
    if (f.name == "cubic") {
      only_keys(j, "filter", {"name", "B", "C"});
      if (j.contains("B")) f.B = number(j["B"], "filter.B");
      if (j.contains("C")) f.C = number(j["C"], "filter.C");
    } else if (f.name == "quartic") {
      only_keys(j, "filter", {"name", "a"});
      if (j.contains("a")) f.a = number(j["a"], "filter.a");
    } else {
      only_keys(j, "filter", {"name"});
    }
  } else {
    fail("filter", "must be a name or an object with \"name\"");
  }
  try {
    make_filter(f);
  } catch (const std::invalid_argument& e) {
    fail("filter", e.what());
  }
  return f;
}

void parse_accuracy(const json& j, Accuracy* acc) {
  only_keys(j, "accuracy", {"epsilon_mm", "bisections"});
  if (j.contains("epsilon_mm") == j.contains("bisections"))
    fail("accuracy", "give exactly one of \"epsilon_mm\" and \"bisections\"");
  if (j.contains("epsilon_mm")) {
    acc->bisections = -1;
    acc->epsilon_mm = number(j["epsilon_mm"], "accuracy.epsilon_mm");
    if (!(acc->epsilon_mm > 0)) fail("accuracy.epsilon_mm", "must be positive");
  } else {
    acc->bisections = static_cast<int>(integer(j["bisections"], "accuracy.bisections", 0, 60));
  }
}

json vec_json(const Vec3& v) { return json::array({v.x, v.y, v.z}); }

// "light": {"type": "head"} | {"type": "directional", "direction": [x, y, z]}
// | {"type": "point_at_eye"}.
Light parse_light(const json& j, const std::string& path) {
  if (!j.is_object() || !j.contains("type")) fail(path + ".type", "required");
  const std::string type = string(j["type"], path + ".type");
  Light l;
  if (type == "directional") {
    only_keys(j, path, {"type", "direction"});
    if (!j.contains("direction")) fail(path + ".direction", "required");
    l.type = LightType::Directional;
    l.direction = unit_vec3(j["direction"], path + ".direction");
  } else if (type == "head" || type == "point_at_eye") {
    only_keys(j, path, {"type"});
    l.type = type == "head" ? LightType::Head : LightType::PointAtEye;
  } else {
    fail(path + ".type", "must be \"head\", \"directional\" or \"point_at_eye\"");
  }
  return l;
}

// "cut_planes": [{"point", "normal", "face", "window", "invert", "color" | "hls"}].
std::vector<CutPlane> parse_cut_planes(const json& j, const std::string& path) {
  if (!j.is_array()) fail(path, "must be an array");
  if (j.size() > 16) fail(path, "at most 16 cut planes");
  std::vector<CutPlane> planes;
  for (std::size_t i = 0; i < j.size(); ++i) {
    const std::string p = path + "[" + std::to_string(i) + "]";
    const json& c = j[i];
    only_keys(c, p, {"point", "normal", "face", "window", "invert", "color", "hls"});
    CutPlane cp;
    if (!c.contains("point")) fail(p + ".point", "required");
    if (!c.contains("normal")) fail(p + ".normal", "required");
    cp.point = vec3(c["point"], p + ".point");
    cp.normal = unit_vec3(c["normal"], p + ".normal");
    if (c.contains("face")) {
      const std::string f = string(c["face"], p + ".face");
      if (f == "mpr") cp.face = CutFace::Mpr;
      else if (f == "flat") cp.face = CutFace::Flat;
      else if (f == "none") cp.face = CutFace::None;
      else fail(p + ".face", "must be \"mpr\", \"flat\" or \"none\"");
    }
    if (c.contains("window")) {
      const json& w = c["window"];
      if (!w.is_array() || w.size() != 2) fail(p + ".window", "must be [lo, hi]");
      cp.window_lo = number(w[0], p + ".window[0]");
      cp.window_hi = number(w[1], p + ".window[1]");
      if (!(cp.window_hi > cp.window_lo)) fail(p + ".window", "hi must be greater than lo");
      cp.has_window = true;
    }
    if (c.contains("invert")) {
      if (!c["invert"].is_boolean()) fail(p + ".invert", "must be true or false");
      cp.invert = c["invert"].get<bool>();
    }
    if (c.contains("color") && c.contains("hls")) fail(p, "give at most one of \"color\" and \"hls\"");
    if (c.contains("color")) {
      const Vec3 col = vec3(c["color"], p + ".color");
      for (int a = 0; a < 3; ++a) {
        if (col[a] < 0 || col[a] > 1) fail(p + ".color", "components must be in [0, 1]");
        cp.color[a] = col[a];
      }
    }
    if (c.contains("hls")) {
      parse_hls(c["hls"], p + ".hls", &cp.hue, &cp.saturation);
      cp.use_hls = true;
    }
    planes.push_back(cp);
  }
  return planes;
}

json light_json(const Light& l) {
  if (l.type == LightType::Directional) return json{{"type", "directional"}, {"direction", vec_json(l.direction)}};
  return json{{"type", l.type == LightType::Head ? "head" : "point_at_eye"}};
}

json cut_planes_json(const std::vector<CutPlane>& planes) {
  json a = json::array();
  for (const CutPlane& c : planes) {
    json cj{{"point", vec_json(c.point)}, {"normal", vec_json(c.normal)},
            {"face", c.face == CutFace::Mpr ? "mpr" : (c.face == CutFace::Flat ? "flat" : "none")}};
    if (c.has_window) cj["window"] = json::array({c.window_lo, c.window_hi});
    if (c.invert) cj["invert"] = *c.invert;
    if (c.use_hls) cj["hls"] = json{{"hue", c.hue}, {"saturation", c.saturation}};
    else cj["color"] = json::array({c.color[0], c.color[1], c.color[2]});
    a.push_back(cj);
  }
  return a;
}

}  // namespace

Scene parse_scene(const std::string& json_text, const Scene& base) {
  json j = parse_json(json_text, "scene");
  only_keys(j, "", {"width", "height", "camera", "tissues", "filter", "gradient", "accuracy",
                    "method", "step_voxels", "exact", "light", "cut_planes", "layers"});
  Scene s = base;
  if (j.contains("width")) s.width = static_cast<int>(integer(j["width"], "width", 1, 16384));
  if (j.contains("height")) s.height = static_cast<int>(integer(j["height"], "height", 1, 16384));
  if (j.contains("camera")) parse_camera(j["camera"], &s.camera);
  if (j.contains("tissues")) {
    const json& t = j["tissues"];
    if (!t.is_array()) fail("tissues", "must be an array");
    s.tissues.clear();
    for (std::size_t i = 0; i < t.size(); ++i)
      s.tissues.push_back(parse_tissue(t[i], "tissues[" + std::to_string(i) + "]"));
  }
  if (s.tissues.empty()) fail("tissues", "at least one tissue is required");
  if (j.contains("filter")) s.filter = parse_filter(j["filter"]);
  if (j.contains("gradient")) {
    s.gradient = string(j["gradient"], "gradient");
    try {
      parse_gradient(s.gradient);
    } catch (const std::invalid_argument& e) {
      fail("gradient", e.what());
    }
  }
  if (j.contains("accuracy")) parse_accuracy(j["accuracy"], &s.traversal.accuracy);
  if (j.contains("method")) {
    const std::string m = string(j["method"], "method");
    if (m == "iso") s.traversal.method = Method::Iso;
    else if (m == "fixed-step") s.traversal.method = Method::FixedStep;
    else fail("method", "must be \"iso\" or \"fixed-step\"");
  }
  if (j.contains("step_voxels")) {
    s.traversal.step_voxels = number(j["step_voxels"], "step_voxels");
    if (!(s.traversal.step_voxels >= 1e-3 && s.traversal.step_voxels <= 1e3))
      fail("step_voxels", "must be in [0.001, 1000]");
  }
  if (j.contains("exact")) {
    if (!j["exact"].is_boolean()) fail("exact", "must be true or false");
    s.traversal.exact = j["exact"].get<bool>();
  }
  if (j.contains("light")) s.light = parse_light(j["light"], "light");
  if (j.contains("cut_planes")) s.cut_planes = parse_cut_planes(j["cut_planes"], "cut_planes");
  if (j.contains("layers")) s.layers = static_cast<int>(integer(j["layers"], "layers", 1, Scene::kMaxLayers));
  if (s.traversal.exact && s.filter.name != "trilinear")
    fail("exact", "only available with the trilinear filter");
  // The camera as a whole (up parallel to the view, look_at == position).
  (void)Camera(s.camera, s.width, s.height);
  return s;
}

Scene apply_changes(const Scene& base, const std::string& changes_text) {
  json j = parse_json(changes_text, "changes");
  only_keys(j, "changes", {"tissues", "cut_planes", "light"});
  Scene s = base;
  if (j.contains("tissues")) {
    const json& t = j["tissues"];
    if (!t.is_array()) fail("changes.tissues", "must be an array");
    if (t.size() > s.tissues.size()) fail("changes.tissues", "more entries than the scene has tissues");
    for (std::size_t i = 0; i < t.size(); ++i) {
      const std::string path = "changes.tissues[" + std::to_string(i) + "]";
      only_keys(t[i], path, {"color", "hls", "opacity", "visible", "shading"});
      parse_tissue_look(t[i], path, &s.tissues[i]);
    }
  }
  if (j.contains("cut_planes")) s.cut_planes = parse_cut_planes(j["cut_planes"], "changes.cut_planes");
  if (j.contains("light")) s.light = parse_light(j["light"], "changes.light");
  return s;
}

std::string scene_to_json(const Scene& s) {
  json j;
  j["width"] = s.width;
  j["height"] = s.height;
  json cam;
  const bool ortho = s.camera.projection == Projection::Orthographic;
  cam["projection"] = ortho ? "orthographic" : "perspective";
  cam["position"] = vec_json(s.camera.position);
  cam["look_at"] = vec_json(s.camera.look_at);
  cam["up"] = vec_json(s.camera.up);
  if (ortho) cam["height_mm"] = s.camera.height_mm;
  else cam["fov_deg"] = s.camera.fov_deg;
  j["camera"] = cam;
  json tissues = json::array();
  for (const Tissue& t : s.tissues) {
    json tj{{"iso", t.iso}, {"color", {t.color[0], t.color[1], t.color[2]}}};
    if (!t.name.empty()) tj["name"] = t.name;
    if (t.has_iso_high) tj["iso_high"] = t.iso_high;
    if (t.use_hls) {
      tj.erase("color");
      tj["hls"] = json{{"hue", t.hue}, {"saturation", t.saturation}};
    }
    tj["opacity"] = t.opacity;
    tj["visible"] = t.visible;
    tj["shading"] = json{{"ambient", t.shading.ambient}, {"diffuse", t.shading.diffuse},
                         {"specular", t.shading.specular}, {"exponent", t.shading.exponent}};
    tissues.push_back(tj);
  }
  j["tissues"] = tissues;
  if (s.filter.name == "cubic")
    j["filter"] = json{{"name", "cubic"}, {"B", s.filter.B}, {"C", s.filter.C}};
  else if (s.filter.name == "quartic")
    j["filter"] = json{{"name", "quartic"}, {"a", s.filter.a}};
  else j["filter"] = s.filter.name;
  j["gradient"] = s.gradient;
  if (s.traversal.accuracy.bisections >= 0)
    j["accuracy"] = json{{"bisections", s.traversal.accuracy.bisections}};
  else
    j["accuracy"] = json{{"epsilon_mm", s.traversal.accuracy.epsilon_mm}};
  j["method"] = s.traversal.method == Method::Iso ? "iso" : "fixed-step";
  j["step_voxels"] = s.traversal.step_voxels;
  j["exact"] = s.traversal.exact;
  j["light"] = light_json(s.light);
  j["cut_planes"] = cut_planes_json(s.cut_planes);
  j["layers"] = s.layers;
  return j.dump();
}

}  // namespace isocast
