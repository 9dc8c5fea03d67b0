// Renders and composites: POST /v1/renders, GET /v1/renders/{id} (and its
// image.png, depth.exr, depth), POST /v1/renders/{id}/composite.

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

#include "io/image_io.h"
#include "server/frame_codec.h"
#include "server/route_alias.h"
#include "render/scene_json.h"

namespace isocast::server {

// ---------------------------------------------------------------------------
// Renders

// The request's scene: server keys taken out, the rest parsed strictly over
// the volume's default scene, then bounded.
struct RenderRequest {
  std::string volume, quality = "still", client;
  Scene scene;
};

RenderRequest parse_render_request(const json& body, const VolumeSnapshot& v, const ServerConfig& config) {
  RenderRequest r;
  json scene = body;
  r.volume = get_string(body, "volume", true);
  if (body.contains("quality")) {
    r.quality = get_string(body, "quality", false);
    if (r.quality != "interactive" && r.quality != "still")
      throw HttpError(400, "quality: must be \"interactive\" or \"still\"", "quality");
  }
  r.client = get_string(body, "client", false);
  if (r.client.empty()) r.client = get_string(body, "session", false);
  if (body.contains("viewport")) {
    const json& vp = body["viewport"];
    if (!vp.is_array() || vp.size() != 2 || !vp[0].is_number_integer() || !vp[1].is_number_integer())
      throw HttpError(400, "viewport: must be [width, height]", "viewport");
    scene["width"] = vp[0];
    scene["height"] = vp[1];
  }
  for (const char* k : {"volume", "quality", "client", "session", "viewport"}) scene.erase(k);
  // The default iso-value was found once, at load time (it scans the samples).
  r.scene = parse_scene(scene.dump(), default_scene(*v.grid, v.info->default_iso));
  resolve_grey(&r.scene, v.info->invert_display);
  if (r.scene.width > config.max_image)
    throw HttpError(400, "width: at most " + std::to_string(config.max_image), "width");
  if (r.scene.height > config.max_image)
    throw HttpError(400, "height: at most " + std::to_string(config.max_image), "height");
  if (static_cast<int>(r.scene.tissues.size()) > config.max_tissues)
    throw HttpError(400, "tissues: at most " + std::to_string(config.max_tissues), "tissues");
  // The kept layers (per pixel, tissue and layer a depth and a normal, per
  // pixel and tissue a count and the known interval) must fit the render
  // cache's budget.
  const double frame_bytes = static_cast<double>(r.scene.width) * r.scene.height * r.scene.tissues.size() *
                             (16.0 * r.scene.layers + 9.0);
  if (frame_bytes > static_cast<double>(config.render_cache_bytes))
    throw HttpError(400, "layers: width x height x tissues x layers needs more than render_cache_mb", "layers");
  return r;
}

// "interactive": half the resolution (same view); "still": as asked.
Scene effective_scene(Scene s, const std::string& quality) {
  if (quality == "interactive") {
    s.width = std::max(1, (s.width + 1) / 2);
    s.height = std::max(1, (s.height + 1) / 2);
  }
  return s;
}

int png_level(const std::string& quality) { return quality == "interactive" ? 1 : 6; }


// ---------------------------------------------------------------------------
// Renders: depth layers by LayerRenderer, the image by Compositor (Bosma
// 2000, ch. 8.4 to 8.7), both through the volume's Pipeline (its prepared
// filter, field and range tree, built once per volume and filter), the
// frame kept for re-compositing.

RenderPtr Server::Impl::render(const httplib::Request* req, const std::string& volume, Scene scene,
                               const std::string& quality, const std::string& client, bool* cache_hit) {
  const VolumeSnapshot v = ready_volume(volume, false);  // post_render checked it
  scene = effective_scene(std::move(scene), quality);
  const std::string key = volume + "\n" + quality + "\n" + scene_to_json(scene);
  const std::string id = hex64(fnv1a(key));
  RenderPtr hit;
  if (render_cache.get(id, &hit)) {
    *cache_hit = true;
    return hit;
  }
  *cache_hit = false;
  const int threads = config.render_threads;
  std::shared_ptr<const Grid> grid = v.grid;
  std::shared_ptr<Pipeline> pipeline = v.pipeline;
  const bool monochrome1 = v.info->invert_display;
  return run_on_pool<RenderPtr>(req, client, [=, this]() -> RenderPtr {
    auto e = std::make_shared<RenderEntry>();
    e->id = id;
    e->monochrome1 = monochrome1;
    e->volume = volume;
    e->quality = quality;
    e->scene = scene;
    e->grid = grid;
    e->pipeline = pipeline;
    e->png_level = png_level(quality);
    e->frame = layers_for(*pipeline, volume, scene, e.get())->render(threads);
    e->prepared = pipeline->prepare(scene.filter);  // ready: layers_for prepared it
    e->compositor = std::make_unique<Compositor>(e->prepared->field.get());
    CompositeStats cs;
    const Image8 image = e->compositor->composite(e->frame, scene, &cs);
    e->composite_ms = cs.composite_ms;
    const auto t0 = Clock::now();
    e->png = encode_png(image, e->png_level);
    e->encode_ms = ms_since(t0);
    e->etag = quote_etag(fnv1a(e->png.data(), e->png.size()));
    e->jpeg = encode_frame(image, FrameFormat::Jpeg, quality, e->png_level);
    e->jpeg_etag = quote_etag(fnv1a(e->jpeg.data(), e->jpeg.size()));
    metrics.rays += e->frame.stats.rays;
    ++metrics.renders;
    {
      std::lock_guard lock(metrics.mutex);
      metrics.render_ms_total += e->frame.stats.render_ms;
      metrics.render_ms_max = std::max(metrics.render_ms_max, e->frame.stats.render_ms);
    }
    render_cache.put(id, e, e->bytes());
    return e;
  });
}

// The frame format a request's Accept asks for (406 when neither PNG nor JPEG).
FrameFormat accepted_format(const httplib::Request& req, const std::string& quality) {
  const std::optional<FrameFormat> f =
      frame_format(req.get_header_value("Accept"), req.has_header("Accept"), quality == "interactive");
  if (!f) throw HttpError(406, "Accept: the frame is image/png or image/jpeg", "Accept");
  return *f;
}

// A frame. POST answers are negotiated (Vary: Accept) and not cached; the
// GETs of a stored render's image are content-addressed (the id derives
// from the volume's identity and the scene), so immutable.
void send_frame(const httplib::Request& req, httplib::Response& res, const RenderEntry& e,
                const std::vector<std::uint8_t>& bytes, const std::string& etag, FrameFormat f,
                bool content_addressed = false) {
  res.set_header("X-Render-Id", e.id);
  if (content_addressed) {
    res.set_header("Cache-Control", "public, max-age=31536000, immutable");
  } else {
    res.set_header("Cache-Control", "private, no-cache");
    res.set_header("Vary", "Accept");
  }
  if (not_modified(req, res, etag)) return;
  res.set_content(std::string(bytes.begin(), bytes.end()), media_type_of(f));
}

void Server::Impl::post_render(const httplib::Request& req, httplib::Response& res) {
  const json body = parse_body(req);
  const VolumeSnapshot v = ready_volume(get_string(body, "volume", true));
  const RenderRequest r = parse_render_request(body, v, config);
  bool hit = false;
  const RenderPtr e = render(&req, r.volume, r.scene, r.quality, r.client, &hit);
  res.set_header("X-Cache", hit ? "hit" : "miss");
  res.set_header("X-Render-Ms", std::to_string(e->frame.stats.render_ms));
  if (accepted_format(req, r.quality) == FrameFormat::Jpeg)
    return send_frame(req, res, *e, e->jpeg, e->jpeg_etag, FrameFormat::Jpeg);
  send_frame(req, res, *e, e->png, e->etag, FrameFormat::Png);
}

RenderPtr Server::Impl::stored(const std::string& id) {
  RenderPtr e;
  // Unknown here also when the path names another volume (server/route_alias.h).
  if (!render_cache.peek(id, &e) || e->projection || !path_volume_allows(e->volume))
    throw HttpError(404, "no stored render with id " + id + " (never made, or evicted)", "id", "render_unknown");
  // Never a frame of data its volume's source no longer holds.
  if (const std::string gone = volumes.verify(e->volume); !gone.empty()) {
    drop_volume(e->volume);
    throw HttpError(410, "render " + id + " is of a volume that is gone: " + gone, "id");
  }
  return e;
}

void Server::Impl::get_render(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  const LayerStats& st = e->frame.stats;
  json tissues = json::array();
  for (std::size_t t = 0; t < e->scene.tissues.size(); ++t) {
    const Tissue& ts = e->scene.tissues[t];
    const auto& c = e->frame.tissues[t].count;
    const auto hits = std::count_if(c.begin(), c.end(), [](std::uint8_t n) { return n > 0; });
    tissues.push_back({{"name", ts.name}, {"iso", ts.iso}, {"color", ts.color}, {"hits", hits}});
  }
  send_json(res, {{"id", e->id},
                  {"volume", e->volume},
                  {"quality", e->quality},
                  {"width", e->frame.width},
                  {"height", e->frame.height},
                  {"layers", e->frame.layers},
                  {"etag", e->etag},
                  {"png_bytes", e->png.size()},
                  {"bytes", e->bytes()},
                  {"scene", json::parse(scene_to_json(e->scene))},
                  {"tissues", tissues},
                  {"stats",
                   {{"rays", st.rays},
                    {"hits", st.hits},
                    {"render_ms", st.render_ms},
                    {"shell_ms", e->shell_ms},
                    {"shells_built", e->shells_built},
                    {"prepare_ms", e->prepare_ms},
                    {"layers_setup_ms", e->layers_setup_ms},
                    {"composite_ms", e->composite_ms},
                    {"encode_ms", e->encode_ms}}}});
}

void Server::Impl::get_render_png(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  send_frame(req, res, *e, e->png, e->etag, FrameFormat::Png, true);
}

void Server::Impl::get_render_jpeg(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  send_frame(req, res, *e, e->jpeg, e->jpeg_etag, FrameFormat::Jpeg, true);
}

// Per pixel the nearest kept crossing (layer 0: the casts were clipped to
// the scene's cut planes) of the visible tissues, or of one tissue
// (`only` >= 0); +inf where there is none. *which: the tissue, -1.
std::vector<float> nearest_depth(const RenderEntry& e, int only, std::vector<int>* which = nullptr) {
  const std::size_t pixels = e.frame.pixels();
  std::vector<float> d(pixels, std::numeric_limits<float>::infinity());
  if (which) which->assign(pixels, -1);
  for (std::size_t t = 0; t < e.frame.tissues.size(); ++t) {
    const Tissue& ts = e.scene.tissues[t];
    if (only >= 0 ? static_cast<int>(t) != only : !(ts.visible && ts.opacity > 0)) continue;
    const LayerBuffers& b = e.frame.tissues[t];
    for (std::size_t p = 0; p < pixels; ++p)
      if (b.count[p] > 0 && b.depth[p] < d[p]) {
        d[p] = b.depth[p];
        if (which) (*which)[p] = static_cast<int>(t);
      }
  }
  return d;
}

int tissue_param(const httplib::Request& req, const RenderEntry& e) {
  if (!req.has_param("tissue")) return -1;
  const std::string s = req.get_param_value("tissue");
  std::size_t used = 0;
  int t = -1;
  try {
    t = std::stoi(s, &used);
  } catch (const std::exception&) {
  }
  if (used != s.size() || t < 0 || t >= static_cast<int>(e.frame.tissues.size()))
    throw HttpError(400, "tissue: must be a tissue index of this render", "tissue");
  return t;
}

void Server::Impl::get_depth_exr(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  const std::vector<std::uint8_t> exr =
      encode_depth_exr(nearest_depth(*e, tissue_param(req, *e)), e->frame.width, e->frame.height);
  res.set_header("X-Render-Id", e->id);
  res.set_header("Cache-Control", "public, max-age=31536000, immutable");  // content-addressed
  if (not_modified(req, res, quote_etag(fnv1a(exr.data(), exr.size())))) return;
  res.set_content(std::string(exr.begin(), exr.end()), "image/x-exr");
}

int pixel_param(const httplib::Request& req, const char* name, int size) {
  if (!req.has_param(name)) throw HttpError(400, std::string(name) + ": required", name);
  try {
    std::size_t used = 0;
    const std::string s = req.get_param_value(name);
    const int v = std::stoi(s, &used);
    if (used == s.size() && v >= 0 && v < size) return v;
  } catch (const std::exception&) {
  }
  throw HttpError(400, std::string(name) + ": must be a pixel index in [0, " + std::to_string(size) + ")", name);
}

// Depth (mm) and world point (LPS mm) of the nearest kept visible crossing
// under a pixel.
void Server::Impl::get_depth_pixel(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  const int x = pixel_param(req, "x", e->frame.width), y = pixel_param(req, "y", e->frame.height);
  const std::size_t pix = static_cast<std::size_t>(y) * e->frame.width + x;
  std::vector<int> which;
  const std::vector<float> d = nearest_depth(*e, tissue_param(req, *e), &which);
  json j{{"x", x}, {"y", y}, {"depth_mm", nullptr}, {"tissue", nullptr}, {"point", nullptr}};
  if (which[pix] >= 0) {
    const Ray ray = Camera(e->scene.camera, e->frame.width, e->frame.height).ray(x, y);
    const Vec3 p = ray.origin + ray.dir * static_cast<double>(d[pix]);
    j["depth_mm"] = d[pix];
    j["tissue"] = which[pix];
    j["point"] = {p.x, p.y, p.z};
  }
  send_json(res, j);
}

// ---------------------------------------------------------------------------
// Re-compositing: the changes of `isocast composite --changes`
// (render/scene_json.h apply_changes) over the stored scene; only the
// (pixel, tissue) pairs missing_layers() names are cast again.

Scene changed_scene(const Scene& stored_scene, json body) {
  body.erase("quality");
  try {
    return apply_changes(stored_scene, body.dump());
  } catch (const std::invalid_argument& e) {
    // The parser names fields under "changes."; the request body is that object.
    std::string msg = e.what();
    if (msg.rfind("changes.", 0) == 0) msg = msg.substr(8);
    else if (msg.rfind("changes: ", 0) == 0) msg = "body: " + msg.substr(9);
    throw HttpError(400, msg, field_of(msg));
  }
}

void Server::Impl::post_composite(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  const json body = parse_body(req);
  std::string quality = e->quality;
  if (body.contains("quality")) {
    quality = get_string(body, "quality", false);
    if (quality != "interactive" && quality != "still")
      throw HttpError(400, "quality: must be \"interactive\" or \"still\"", "quality");
  }
  Scene scene = changed_scene(e->scene, body);
  resolve_grey(&scene, e->monochrome1);
  const FrameFormat format = accepted_format(req, quality);
  const auto t0 = Clock::now();
  std::int64_t rays = 0;
  Image8 image;
  if (missing_layers(e->frame, scene).empty()) {
    image = e->compositor->composite(e->frame, scene);
  } else {
    // Kept layers run out under the new cut planes: cast those pairs again,
    // on the render pool, into a copy of the stored frame. The job owns all
    // it uses: it may outlive this request (client gone, timeout).
    const int threads = config.render_threads;
    auto [img, cast] = run_on_pool<std::pair<Image8, std::int64_t>>(&req, "", [e, scene, threads, this] {
      LayerFrame frame = e->frame;
      const std::int64_t n = layers_for(*e->pipeline, e->volume, e->scene, nullptr)->update(&frame, scene, threads);
      metrics.rays += n;
      return std::make_pair(Compositor(e->prepared->field.get()).composite(frame, scene), n);
    });
    image = std::move(img);
    rays = cast;
  }
  const std::vector<std::uint8_t> frame = encode_frame(image, format, quality, png_level(quality));
  const double ms = ms_since(t0);
  ++metrics.composites;
  {
    std::lock_guard lock(metrics.mutex);
    metrics.composite_ms_total += ms;
  }
  res.set_header("X-Rays-Cast", std::to_string(rays));
  res.set_header("X-Composite-Ms", std::to_string(ms));
  send_frame(req, res, *e, frame, quote_etag(fnv1a(frame.data(), frame.size())), format);
}

}  // namespace isocast::server
