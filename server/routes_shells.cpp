// Shells: the shell cache shared by renders and POST /v1/shells.

#include "server/server_impl.h"

#include <httplib.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "render/scene_json.h"

namespace isocast::server {

// ---------------------------------------------------------------------------
// Shells, shared by renders and /v1/shells: keyed by the content of what
// they are built from (volume, iso-values, filter, the inclusive rule of
// Shell::build_inclusive).

std::string filter_json(const FilterSpec& f) {
  Scene s;
  s.tissues.resize(1);
  s.filter = f;
  return json::parse(scene_to_json(s))["filter"].dump();
}

std::string shell_key(const std::string& volume, const std::vector<float>& isos, const FilterSpec& filter) {
  std::string key = "shell\ninclusive\n" + volume + "\n" + filter_json(filter) + "\n";
  for (float iso : isos) key += json(iso).dump() + " ";
  return hex64(fnv1a(key));
}

// Where a shell is cached: under its volume, so that a volume gone drops its shells.
std::string shell_slot(const std::string& volume, const std::string& key) { return volume + "\n" + key; }

// The shells of a scene's tissues, from the cache or built (and cached).
std::vector<ShellPtr> Server::Impl::shells_for(const std::string& volume, const Grid& grid, const Scene& scene,
                                               const Filter& filter, int* built, double* build_ms) {
  std::vector<ShellPtr> out;
  if (!LayerRenderer::uses_shells(scene)) return out;
  for (const Tissue& t : scene.tissues) {
    const std::vector<float> isos = LayerRenderer::shell_isos(t);
    const std::string key = shell_slot(volume, shell_key(volume, isos, scene.filter));
    ShellPtr shell;
    if (!shell_cache.get(key, &shell)) {
      shell = std::make_shared<const Shell>(Shell::build_inclusive(grid, filter, isos));
      ++metrics.shells_built;
      ++*built;
      *build_ms += shell->stats().build_ms;
      shell_cache.put(key, shell, shell->stats().bytes);
    }
    out.push_back(std::move(shell));
  }
  return out;
}

// The scene's layers through the volume's pipeline: the prepared filter,
// field and range tree shared by every render of it; shells only for the
// per-cell test of a filter that is not trilinear, from the cache.
std::unique_ptr<LayerRenderer> Server::Impl::layers_for(Pipeline& pipeline, const std::string& volume,
                                                        const Scene& scene, RenderEntry* stats) {
  PipelineTimings t;
  int built = 0;
  double build_ms = 0;
  auto renderer = pipeline.layers(scene, &t, [&](const Filter& filter) {
    return shells_for(volume, pipeline.grid(), scene, filter, &built, &build_ms);
  });
  if (stats) {
    stats->prepare_ms = t.prepare_ms;
    stats->layers_setup_ms = t.layers_setup_ms;
    stats->shells_built = built;
    stats->shell_ms = build_ms;
  }
  // A filter prepared for the first time grew the volume's memory.
  if (t.prepare_ms > 0) volumes.fit_budget(volume);
  return renderer;
}

// ---------------------------------------------------------------------------
// Shells: built (or reused) for (volume, iso-values, filter) as renders
// use them, statistics returned.

void Server::Impl::post_shell(const httplib::Request& req, httplib::Response& res) {
  const json body = parse_body(req);
  only_keys(body, "", {"volume", "iso", "iso_high", "filter"});
  const std::string volume = get_string(body, "volume", true);
  if (!body.contains("iso")) throw HttpError(400, "iso: required", "iso");
  // Iso-values and filter go through the scene parser, so they are checked
  // the same way as a render's.
  json tissue{{"iso", get_number(body["iso"], "iso")}};
  if (body.contains("iso_high")) tissue["iso_high"] = get_number(body["iso_high"], "iso_high");
  json probe{{"tissues", json::array({tissue})}};
  if (body.contains("filter")) probe["filter"] = body["filter"];
  Scene s;
  try {
    s = parse_scene(probe.dump());
  } catch (const std::invalid_argument& e) {
    std::string msg = e.what();
    if (msg.rfind("tissues[0].", 0) == 0) msg = msg.substr(11);
    throw HttpError(400, msg, field_of(msg));
  }
  const VolumeSnapshot v = ready_volume(volume);
  const std::vector<float> isos = LayerRenderer::shell_isos(s.tissues[0]);
  ShellPtr probe_shell;
  const bool cached = shell_cache.peek(shell_slot(volume, shell_key(volume, isos, s.filter)), &probe_shell);
  std::shared_ptr<const Grid> grid = v.grid;
  auto build = [=, this] {
    int built = 0;
    double ms = 0;
    return shells_for(volume, *grid, s, *make_filter(s.filter), &built, &ms).at(0);
  };
  // A cached shell is only looked up; building one runs on the render pool.
  const ShellPtr shell = cached ? build() : run_on_pool<ShellPtr>(&req, "", build);
  const ShellStats& st = shell->stats();
  const json canon = json::parse(scene_to_json(s));
  send_json(res, {{"key", shell_key(volume, isos, s.filter)},
                  {"volume", volume},
                  {"iso", canon["tissues"][0]["iso"]},
                  {"iso_high", s.tissues[0].has_iso_high ? canon["tissues"][0]["iso_high"] : json(nullptr)},
                  {"filter", canon["filter"]},
                  {"cached", cached},
                  {"build_ms", st.build_ms},
                  {"bytes", st.bytes},
                  {"cells", st.cells},
                  {"cells_in_shell", st.cells_in_shell},
                  {"fraction", st.cells > 0 ? static_cast<double>(st.cells_in_shell) / st.cells : 0.0}});
}

}  // namespace isocast::server
