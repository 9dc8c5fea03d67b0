// Projections: POST /v1/projections.

#include "server/server_impl.h"

#include <httplib.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/image_io.h"
#include "render/projection.h"
#include "render/projection_json.h"

namespace isocast::server {

// ---------------------------------------------------------------------------
// Projections (Bosma 2000, ch. 3): MPR, MIP, MinIP, CVP as a grey PNG,
// cached in the render cache by content like renders.

// The projection JSON of render/projection_json.h plus "volume" and
// "quality" ("interactive": half the width and height, MPR pixels twice as
// large so the plane's extent stays; PNG level 1).
ProjectionSpec parse_projection_request(json body, const VolumeSnapshot& v, const std::string& quality,
                                        const ServerConfig& config) {
  body.erase("volume");
  body.erase("quality");
  ProjectionSpec spec = parse_projection(body.dump(), *v.grid);
  if (spec.width > config.max_image)
    throw HttpError(400, "width: at most " + std::to_string(config.max_image), "width");
  if (spec.height > config.max_image)
    throw HttpError(400, "height: at most " + std::to_string(config.max_image), "height");
  if (!spec.window) {
    std::optional<Window> volume_window;
    if (v.info->has_window) volume_window = Window{v.info->window_center, v.info->window_width};
    spec.window = default_window(*v.grid, volume_window);
  }
  if (quality == "interactive") {
    const int w = spec.width, h = spec.height;
    spec.width = std::max(1, (w + 1) / 2);
    spec.height = std::max(1, (h + 1) / 2);
    spec.plane.pixel_mm *= static_cast<double>(w) / spec.width;
  }
  return spec;
}

void Server::Impl::post_projection(const httplib::Request& req, httplib::Response& res) {
  const json body = parse_body(req);
  const std::string volume = get_string(body, "volume", true);
  const VolumeSnapshot v = ready_volume(volume);
  std::string quality = "still";
  if (body.contains("quality")) {
    quality = get_string(body, "quality", false);
    if (quality != "interactive" && quality != "still")
      throw HttpError(400, "quality: must be \"interactive\" or \"still\"", "quality");
  }
  const ProjectionSpec spec = parse_projection_request(body, v, quality, config);
  const std::string id = hex64(fnv1a("projection\n" + volume + "\n" + quality + "\n" + projection_to_json(spec)));
  RenderPtr e;
  const bool hit = render_cache.get(id, &e);
  if (!hit) {
    std::shared_ptr<const Grid> grid = v.grid;
    std::shared_ptr<Pipeline> pipeline = v.pipeline;
    const int threads = config.render_threads;
    const bool monochrome1 = v.info->invert_display;
    e = run_on_pool<RenderPtr>(&req, "", [=, this]() -> RenderPtr {
      auto entry = std::make_shared<RenderEntry>();
      entry->projection = true;
      entry->id = id;
      entry->volume = volume;
      entry->quality = quality;
      // MIP/MinIP/CVP skip with the volume's range tree for the filter, the
      // one its renders use (built once per volume and filter, not per
      // request); MPR reads the samples directly.
      std::shared_ptr<const Pipeline::Prepared> prepared;
      if (spec.mode != ProjectionMode::Mpr && spec.skip) {
        double built_ms = 0;
        prepared = pipeline->prepare(spec.filter, &built_ms);
        // A filter prepared for the first time grew the volume's memory.
        if (built_ms > 0) volumes.fit_budget(volume);
      }
      const ProjectionResult r = project(*grid, spec, threads, prepared ? prepared->tree.get() : nullptr);
      entry->composite_ms = r.stats.ms;
      Image8 grey = to_grey(r, *spec.window);
      if (monochrome1) invert_grey(grey);
      entry->png = encode_png(grey, png_level(quality));
      entry->etag = quote_etag(fnv1a(entry->png.data(), entry->png.size()));
      metrics.rays += r.stats.rays;
      ++metrics.projections;
      render_cache.put(id, entry, entry->bytes());
      return entry;
    });
  }
  res.set_header("X-Cache", hit ? "hit" : "miss");
  res.set_header("X-Projection-Ms", std::to_string(e->composite_ms));
  res.set_header("Cache-Control", "private, no-cache");
  if (not_modified(req, res, e->etag)) return;
  res.set_content(std::string(e->png.begin(), e->png.end()), "image/png");
}

// GET /v1/volumes/{id}/value?x=&y=&z=: the sample nearest the LPS point
// (mm) as the grid holds it (HU for CT), with its index; nulls outside.
void Server::Impl::get_value(const httplib::Request& req, httplib::Response& res) {
  const std::string volume = req.matches[1];
  double p[3];
  const char* names[3] = {"x", "y", "z"};
  for (const auto& [key, value] : req.params)
    if (key != "x" && key != "y" && key != "z") throw HttpError(400, key + ": unknown query parameter", key);
  for (int c = 0; c < 3; ++c) {
    const std::string text = req.has_param(names[c]) ? req.get_param_value(names[c]) : "";
    char* end = nullptr;
    p[c] = std::strtod(text.c_str(), &end);
    if (text.empty() || *end != '\0' || !std::isfinite(p[c]))
      throw HttpError(400, std::string(names[c]) + ": must be a number (LPS mm)", names[c]);
  }
  const VolumeSnapshot v = ready_volume(volume);
  const Grid& g = *v.grid;
  const Vec3 ijk = g.to_index.transform_point(Vec3{p[0], p[1], p[2]});
  const long i = std::lround(ijk.x), j = std::lround(ijk.y), k = std::lround(ijk.z);
  json out{{"point", {p[0], p[1], p[2]}}, {"index", nullptr}, {"value", nullptr}};
  if (i >= 0 && j >= 0 && k >= 0 && i < g.nx && j < g.ny && k < g.nz) {
    out["index"] = {i, j, k};
    out["value"] = g.at(static_cast<int>(i), static_cast<int>(j), static_cast<int>(k));
  }
  send_json(res, out);
}

}  // namespace isocast::server
