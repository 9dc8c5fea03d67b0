#include "server/server.h"

#include <httplib.h>

#include <arpa/inet.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <chrono>
#include <cmath>
#include <future>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <map>
#include <stdexcept>
#include <thread>

#include "io/error.h"
#include "io/image_io.h"
#include "render/composite.h"
#include "render/field.h"
#include "render/filter.h"
#include "render/json_text.h"
#include "render/layers.h"
#include "render/projection.h"
#include "render/projection_json.h"
#include "render/scene_json.h"
#include "render/shell.h"
#include "samples/phantoms.h"
#include "server/connection.h"
#include "server/dicomweb.h"
#include "server/http_guard.h"
#include "server/lru_cache.h"
#include "server/orthanc.h"
#include "server/paths.h"
#include "server/render_queue.h"
#include "server/volume_store.h"
#include "server/web_assets.h"

namespace isocast::server {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// ---------------------------------------------------------------------------
// Errors: every refusal is {"error": message, "field": name or null}.

struct HttpError : std::runtime_error {
  HttpError(int s, const std::string& msg, std::string f = "")
      : std::runtime_error(msg), status(s), field(std::move(f)) {}
  int status;
  std::string field;
};

// A superseded request is not a failure: answered 204 with X-Superseded.
struct SupersededAnswer {};

// Strings from the request (paths, keys) may be invalid UTF-8: replaced
// by U+FFFD rather than failing the answer.
void send_json(httplib::Response& res, const json& j, int status = 200) {
  res.status = status;
  res.set_content(j.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

void send_error(httplib::Response& res, int status, const std::string& msg, const std::string& field) {
  send_json(res, {{"error", msg}, {"field", field.empty() ? json(nullptr) : json(field)}}, status);
}

// The field a parser named at the start of its message ("camera.fov_deg: ...").
std::string field_of(const std::string& message) {
  const auto colon = message.find(": ");
  if (colon == std::string::npos || colon == 0) return "";
  const std::string head = message.substr(0, colon);
  if (head.find(' ') != std::string::npos) return "";
  return head;
}

using Handler = std::function<void(const httplib::Request&, httplib::Response&)>;

// Turns exceptions into JSON errors: HttpError as given, invalid_argument a
// 400 naming its field, IoError a 422, anything else a 500.
Handler guarded(Handler h) {
  return [h = std::move(h)](const httplib::Request& req, httplib::Response& res) {
    try {
      h(req, res);
    } catch (const SupersededAnswer&) {
      res.status = 204;
      res.set_header("X-Superseded", "true");
    } catch (const HttpError& e) {
      if (e.status == 503) res.set_header("Retry-After", "1");
      send_error(res, e.status, e.what(), e.field);
    } catch (const std::invalid_argument& e) {
      send_error(res, 400, e.what(), field_of(e.what()));
    } catch (const IoError& e) {
      send_error(res, 422, e.what(), "");
    } catch (const std::exception& e) {
      send_error(res, 500, e.what(), "");
    }
  };
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

// The media type of a Content-Type value, lower case, parameters dropped.
std::string media_type(const std::string& content_type) {
  std::string m = content_type.substr(0, content_type.find(';'));
  const auto b = m.find_first_not_of(" \t"), e = m.find_last_not_of(" \t");
  return b == std::string::npos ? "" : lower(m.substr(b, e - b + 1));
}

// A JSON route's body: application/json only (a charset parameter is fine),
// so a page elsewhere cannot post it as a cross-site "simple" request
// (text/plain, form types); nesting bounded before a tree is built
// (render/json_text.h); errors in the service's words.
json parse_body(const httplib::Request& req) {
  if (media_type(req.get_header_value("Content-Type")) != "application/json")
    throw HttpError(415, "Content-Type: the request body must be sent as application/json", "Content-Type");
  json j;
  try {
    j = parse_json(req.body, "body");
  } catch (const std::invalid_argument& e) {
    throw HttpError(400, e.what(), "body");
  }
  if (!j.is_object()) throw HttpError(400, "body: must be a JSON object", "body");
  return j;
}

void only_keys(const json& j, const std::string& path, std::initializer_list<const char*> allowed) {
  for (const auto& item : j.items()) {
    const std::string& key = item.key();
    if (std::none_of(allowed.begin(), allowed.end(), [&](const char* a) { return key == a; }))
      throw HttpError(400, (path.empty() ? key : path + "." + key) + ": unknown key",
                      path.empty() ? key : path + "." + key);
  }
}

std::string get_string(const json& j, const char* key, bool required) {
  if (!j.contains(key)) {
    if (required) throw HttpError(400, std::string(key) + ": required", key);
    return "";
  }
  if (!j[key].is_string()) throw HttpError(400, std::string(key) + ": must be a string", key);
  return j[key].get<std::string>();
}

double get_number(const json& j, const std::string& path) {
  if (!j.is_number() || !std::isfinite(j.get<double>()))
    throw HttpError(400, path + ": must be a finite number", path);
  return j.get<double>();
}

json mat_json(const Mat4& m) {
  json rows = json::array();
  for (int r = 0; r < 4; ++r) rows.push_back({m(r, 0), m(r, 1), m(r, 2), m(r, 3)});
  return rows;
}

json cache_json(const CacheCounters& c) {
  return {{"hits", c.hits},       {"misses", c.misses}, {"evictions", c.evictions},
          {"insertions", c.insertions}, {"bytes", c.bytes}, {"entries", c.entries},
          {"budget_bytes", c.budget}};
}

std::string quote_etag(std::uint64_t h) {
  std::string tag(1, '"');
  tag += hex64(h);
  tag += '"';
  return tag;
}

// True (and a 304 sent) when the client already holds this ETag.
bool not_modified(const httplib::Request& req, httplib::Response& res, const std::string& etag) {
  res.set_header("ETag", etag);
  if (!req.has_header("If-None-Match")) return false;
  const std::string inm = req.get_header_value("If-None-Match");
  if (inm != etag && inm != "*" && inm.find(etag) == std::string::npos) return false;
  res.status = 304;
  return true;
}

// ---------------------------------------------------------------------------
// Stored renders: everything re-compositing needs, under the render id.

struct RenderEntry {
  bool projection = false;            // a /v1/projections image: png only
  std::string id, volume, quality;
  Scene scene;                        // as rendered (interactive: half size)
  std::shared_ptr<const Grid> grid;   // the volume's, shared with the store
  LayerFrame frame;                   // the depth layers (render/layers.h)
  std::vector<std::uint8_t> png;      // Compositor over the frame, no changes
  std::string etag;
  int png_level = 6;
  double shell_ms = 0, composite_ms = 0, encode_ms = 0;
  int shells_built = 0;               // 0 when every shell came from the cache
  // The render's compositor, over the scene's field (cut faces): its kept
  // stages make a run of composites of this render (a slider dragged)
  // cheaper than the first (render/composite.h).
  std::unique_ptr<Filter> filter;
  std::unique_ptr<Field> field;
  std::unique_ptr<Compositor> compositor;

  std::int64_t bytes() const {
    std::int64_t b = static_cast<std::int64_t>(png.size() + sizeof(*this) + Compositor::kept_bytes_bound(frame));
    for (const LayerBuffers& t : frame.tissues)
      b += static_cast<std::int64_t>((t.depth.size() + t.normal.size() + t.known_lo.size() + t.known_hi.size()) *
                                         sizeof(float) +
                                     t.count.size());
    return b;
  }
};
using RenderPtr = std::shared_ptr<const RenderEntry>;
using ShellPtr = std::shared_ptr<const Shell>;

struct Superseded : std::runtime_error {
  Superseded() : std::runtime_error("superseded by a newer request of the same client") {}
};

struct Metrics {
  std::atomic<std::int64_t> requests{0}, renders{0}, composites{0}, rays{0}, shells_built{0};
  std::atomic<std::int64_t> timeouts{0}, disconnects{0}, projections{0};
  std::mutex mutex;
  double render_ms_total = 0, render_ms_max = 0, composite_ms_total = 0;
};

// The loader pool's settings; files only from inside the data folder.
VolumeStore::Options volume_store_options(const ServerConfig& c) {
  VolumeStore::Options o;
  o.workers = c.load_workers;
  o.timeout_s = c.load_timeout_s;
  o.max_loaded = c.max_volumes;
  o.budget_bytes = c.volume_cache_bytes < 0 ? default_volume_budget() : static_cast<std::uint64_t>(c.volume_cache_bytes);
  if (c.data) o.root = std::make_shared<const InputRoot>(*c.data);
  return o;
}

}  // namespace

// ---------------------------------------------------------------------------

struct Server::Impl {
  explicit Impl(ServerConfig c)
      : config(std::move(c)),
        volumes(volume_store_options(config)),
        render_cache(config.render_cache_bytes),
        shell_cache(config.shell_cache_bytes),
        http(guard_limits(config)),
        queue(config.render_workers, config.max_queue) {
    // A volume whose source changed: nothing made from it is served again.
    volumes.on_gone([this](const std::string& id) { drop_volume(id); });
  }
  // The caches go before the store: no loader may reach them meanwhile.
  ~Impl() { volumes.on_gone({}); }

  static GuardLimits guard_limits(const ServerConfig& c) {
    GuardLimits g;
    g.max_body_bytes = c.max_body_bytes;
    g.header_timeout_s = c.header_timeout_s;
    g.body_timeout_s = c.body_timeout_s;
    g.idle_timeout_s = c.idle_timeout_s;
    g.write_timeout_s = c.write_timeout_s;
    g.max_connections = c.max_connections;
    g.max_connections_per_client = c.max_connections_per_client;
    g.workers = c.http_threads;
    return g;
  }

  ServerConfig config;
  VolumeStore volumes;
  LruCache<RenderPtr> render_cache;
  LruCache<ShellPtr> shell_cache;
  Metrics metrics;
  GuardedServer http;
  std::thread thread;
  int bound_port = -1;
  // Draining (Server::drain): new requests are refused; `abandon` tells
  // requests still waiting for the pool to give up.
  std::atomic<bool> draining{false}, abandon{false};
  std::mutex flight_mutex;
  std::condition_variable flight_cv;
  int in_flight = 0;
  RenderQueue queue;  // last: destroyed first, while everything it uses lives

  // Each route pattern's methods, for 405 with Allow.
  std::map<std::string, std::vector<std::string>> route_methods;

  void routes();
  void route(const char* method, const std::string& pattern, httplib::Server::Handler h);
  void refuse_other_methods();
  bool authorised(const httplib::Request& req, httplib::Response& res) const;
  bool host_allowed(const std::string& host) const;
  bool same_site(const httplib::Request& req, httplib::Response& res) const;


  // Runs `job` on the render pool and waits for it (bounded): 503 when the
  // queue is full, the wait times out or the server drains, 204 when
  // superseded. When the client (req) disconnects while the job is still
  // pending, the job is dropped; a running one finishes (and is cached),
  // but nobody waits for it.
  template <class T>
  T run_on_pool(const httplib::Request* req, const std::string& client, std::function<T()> job);

  // check: stat its source first (false only right after a check of the same request).
  VolumeSnapshot ready_volume(const std::string& id, bool check = true);
  void drop_volume(const std::string& id);
  void send_added(const std::string& id, httplib::Response& res);
  HttpError too_many_loading() const {
    return HttpError(503, "volume: " + std::to_string(config.max_volumes) +
                              " volumes (max_volumes) are loading at once; retry later", "volume");
  }
  std::vector<ShellPtr> shells_for(const std::string& volume, const Grid& grid, const Scene& scene,
                                   int* built, double* build_ms);
  RenderPtr render(const httplib::Request* req, const std::string& volume, Scene scene,
                   const std::string& quality, const std::string& client, bool* cache_hit);
  RenderPtr stored(const std::string& id);

  void get_volumes(const httplib::Request&, httplib::Response&);
  void get_volume(const httplib::Request&, httplib::Response&);
  void post_volume(const httplib::Request&, httplib::Response&);
  void post_orthanc_volume(const json& orthanc, httplib::Response& res);
  void post_dicomweb_volume(const json& dicomweb, httplib::Response& res);
  void post_render(const httplib::Request&, httplib::Response&);
  void get_render(const httplib::Request&, httplib::Response&);
  void get_render_png(const httplib::Request&, httplib::Response&);
  void get_depth_exr(const httplib::Request&, httplib::Response&);
  void get_depth_pixel(const httplib::Request&, httplib::Response&);
  void post_composite(const httplib::Request&, httplib::Response&);
  void post_shell(const httplib::Request&, httplib::Response&);
  void post_projection(const httplib::Request&, httplib::Response&);
  void get_metrics(const httplib::Request&, httplib::Response&);
};

template <class T>
T Server::Impl::run_on_pool(const httplib::Request* req, const std::string& client, std::function<T()> job) {
  auto promise = std::make_shared<std::promise<T>>();
  std::future<T> result = promise->get_future();
  const std::uint64_t ticket = queue.submit(
      client,
      [promise, job = std::move(job)] {
        try {
          promise->set_value(job());
        } catch (...) {
          promise->set_exception(std::current_exception());
        }
      },
      [promise] { promise->set_exception(std::make_exception_ptr(Superseded())); });
  if (ticket == 0) throw HttpError(503, "the render queue is full; retry later", "");
  // Wait in slices, watching the client's connection and the drain.
  const int fd = req ? GuardedServer::connection_socket() : -1;
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(config.render_timeout_s));
  while (result.wait_for(std::chrono::milliseconds(20)) != std::future_status::ready) {
    if (peer_closed(fd)) {
      ++metrics.disconnects;
      queue.cancel(ticket);  // no-op once it runs
      throw HttpError(499, "the client closed the connection", "");
    }
    if (abandon) {
      queue.cancel(ticket);
      throw HttpError(503, "the server is shutting down", "");
    }
    if (Clock::now() >= deadline) {
      ++metrics.timeouts;
      queue.cancel(ticket);
      throw HttpError(503, "the render did not finish within render_timeout_s", "");
    }
  }
  try {
    return result.get();
  } catch (const Superseded&) {
    // Dropped from the queue: by a newer request of the client, or by a drain.
    if (abandon) throw HttpError(503, "the server is shutting down", "");
    throw SupersededAnswer();
  }
}

// Health checks need no token.
constexpr const char* kHealthPath = "/v1/health";

bool Server::Impl::authorised(const httplib::Request& req, httplib::Response& res) const {
  if (config.token.empty() || req.path.rfind("/v1", 0) != 0 || req.path == kHealthPath) return true;
  // "Bearer" is case-insensitive (RFC 7235 2.1), then one or more spaces.
  const std::string got = req.get_header_value("Authorization");
  std::string token;
  if (got.size() > 7 && lower(got.substr(0, 7)) == "bearer ")
    token = got.substr(std::min(got.find_first_not_of(' ', 7), got.size()));
  // Compare every byte, whatever the first difference.
  const std::string& want = config.token;
  unsigned diff = token.size() == want.size() ? 0u : 1u;
  for (std::size_t i = 0; i < std::min(token.size(), want.size()); ++i)
    diff |= static_cast<unsigned char>(token[i] ^ want[i]);
  if (diff == 0) return true;
  res.set_header("WWW-Authenticate", "Bearer");
  send_error(res, 401, "a bearer token is required (Authorization: Bearer <token>)", "Authorization");
  return false;
}

// DNS rebinding: a page whose name is made to resolve to this address
// reaches the service with its own name in Host. IP literals cannot be
// rebound, so Host must be one (any: the service may be bound to all
// addresses), localhost, the bind address or a name of allowed_hosts; the
// port is not compared.
bool Server::Impl::host_allowed(const std::string& host) const {
  std::string name = host;
  if (!name.empty() && name[0] == '[') {
    name = name.substr(1, name.find(']') == std::string::npos ? std::string::npos : name.find(']') - 1);
    in6_addr a6{};
    return inet_pton(AF_INET6, name.c_str(), &a6) == 1;
  }
  name = lower(name.substr(0, name.find(':')));
  in_addr a4{};
  if (inet_pton(AF_INET, name.c_str(), &a4) == 1) return true;
  if (name == "localhost" || name == lower(config.bind)) return true;
  return std::any_of(config.allowed_hosts.begin(), config.allowed_hosts.end(),
                     [&](const std::string& h) { return lower(h) == name; });
}

// Host as above; an Origin, when the client sends one, must be the server's
// own ("http://" + Host) or one of allowed_origins (answered with
// Access-Control-Allow-Origin, and its CORS preflight 204). 403 otherwise.
bool Server::Impl::same_site(const httplib::Request& req, httplib::Response& res) const {
  if (req.path == kHealthPath) return true;
  if (!req.has_header("Host")) {
    if (req.version == "HTTP/1.0") return true;
    send_error(res, 400, "Host: required", "Host");
    return false;
  }
  const std::string host = req.get_header_value("Host");
  if (!host_allowed(host)) {
    send_error(res, 403, "Host: " + host + " is not a name of this server (allowed_hosts)", "Host");
    return false;
  }
  if (!req.has_header("Origin")) return true;
  const std::string origin = req.get_header_value("Origin");
  if (lower(origin) == "http://" + lower(host)) return true;
  if (std::find(config.allowed_origins.begin(), config.allowed_origins.end(), origin) !=
      config.allowed_origins.end()) {
    res.set_header("Access-Control-Allow-Origin", origin);
    res.set_header("Vary", "Origin");
    return true;
  }
  send_error(res, 403, "Origin: " + origin + " may not use this server (allowed_origins)", "Origin");
  return false;
}

// ---------------------------------------------------------------------------
// Volumes

json volume_summary(const VolumeSnapshot& v) {
  json j{{"id", v.id},       {"name", v.name},         {"source", v.source},
         {"status", to_string(v.state)}, {"progress", v.progress}, {"stage", v.stage}};
  if (v.state == LoadState::Failed || v.state == LoadState::Gone) j["error"] = v.error;
  if (v.state == LoadState::Loading && v.bytes_total > 0)
    j["bytes"] = {{"read", v.bytes_read}, {"total", v.bytes_total}, {"per_second", v.bytes_per_second}};
  if (v.state == LoadState::Ready) j["memory_bytes"] = v.bytes;
  return j;
}

void Server::Impl::get_volumes(const httplib::Request&, httplib::Response& res) {
  json list = json::array();
  for (const VolumeSnapshot& v : volumes.list()) list.push_back(volume_summary(v));
  send_json(res, list);
}

void Server::Impl::get_volume(const httplib::Request& req, httplib::Response& res) {
  const std::string id = req.matches[1];
  if (const std::string gone = volumes.verify(id); !gone.empty()) throw HttpError(410, gone, "id");
  if (!volumes.request_load(id)) throw too_many_loading();
  VolumeSnapshot v;
  if (!volumes.find(id, &v)) throw HttpError(404, "no volume with id \"" + id + "\"", "id");
  json j = volume_summary(v);
  if (v.info) {
    const VolumeInfo& info = *v.info;
    j["dims"] = info.dims;
    j["spacing"] = {info.spacing.x, info.spacing.y, info.spacing.z};
    j["affine"] = mat_json(info.affine);
    j["modality"] = info.modality;
    j["description"] = info.description;
    j["sample_type"] = info.sample_type;
    j["warnings"] = info.warnings;
    j["default_iso"] = info.default_iso;
    j["histogram"] = {{"min", info.histogram.min}, {"max", info.histogram.max},
                      {"bins", info.histogram.bins}};
    if (info.has_window) j["window"] = {{"center", info.window_center}, {"width", info.window_width}};
  }
  send_json(res, j);
}

void Server::Impl::post_volume(const httplib::Request& req, httplib::Response& res) {
  const json j = parse_body(req);
  only_keys(j, "", {"path", "orthanc", "dicomweb"});
  if (j.contains("orthanc") + j.contains("path") + j.contains("dicomweb") > 1)
    throw HttpError(400, "body: give one of \"path\", \"orthanc\" and \"dicomweb\"", "body");
  if (j.contains("orthanc")) return post_orthanc_volume(j["orthanc"], res);
  if (j.contains("dicomweb")) return post_dicomweb_volume(j["dicomweb"], res);
  const std::string rel = get_string(j, "path", true);
  if (!config.data) throw HttpError(403, "path: the server has no data folder (--data)", "path");
  std::filesystem::path resolved;
  switch (confine(*config.data, rel, &resolved)) {
    case PathCheck::Invalid:
      throw HttpError(400, "path: must be a relative path inside the data folder", "path");
    case PathCheck::Outside:
      throw HttpError(403, "path: leads outside the data folder", "path");
    case PathCheck::Missing:
      throw HttpError(404, "path: no such file or folder in the data folder", "path");
    case PathCheck::Ok:
      break;
  }
  // One id per file, however the path was spelled.
  const fs::path root = fs::weakly_canonical(*config.data);
  const std::string id = volumes.add_file(resolved, resolved.lexically_relative(root).generic_string());
  send_added(id, res);
}

// The answer to a POST /v1/volumes: the volume's summary, 200 when ready,
// 202 while it loads, 503 when max_volumes volumes are all still loading
// (nothing queued: it loads when asked again).
void Server::Impl::send_added(const std::string& id, httplib::Response& res) {
  VolumeSnapshot v;
  volumes.find(id, &v);
  if (v.state == LoadState::Unloaded && !volumes.request_load(id)) throw too_many_loading();
  volumes.find(id, &v);
  send_json(res, volume_summary(v), v.state == LoadState::Ready ? 200 : 202);
}

// {"orthanc": {"url": ..., "series": UID}}: only from the configured server.
void Server::Impl::post_orthanc_volume(const json& o, httplib::Response& res) {
  if (!o.is_object()) throw HttpError(400, "orthanc: must be an object", "orthanc");
  only_keys(o, "orthanc", {"url", "series"});
  if (config.orthanc.empty())
    throw HttpError(403, "orthanc: the server has no Orthanc source (--orthanc)", "orthanc");
  std::string url = config.orthanc;
  while (url.size() > 1 && url.back() == '/') url.pop_back();
  if (o.contains("url")) {
    std::string asked = get_string(o, "url", false);
    while (asked.size() > 1 && asked.back() == '/') asked.pop_back();
    if (asked != url) throw HttpError(403, "orthanc.url: only the configured Orthanc server", "orthanc.url");
  }
  if (!o.contains("series") || !o["series"].is_string() || o["series"].get<std::string>().empty())
    throw HttpError(400, "orthanc.series: a SeriesInstanceUID is required", "orthanc.series");
  const std::string uid = o["series"];
  // The id keys on the series' instances and LastUpdate as Orthanc says now
  // (none when it cannot be asked: the load then reports why).
  std::string state;
  try {
    state = orthanc_series_state(url, uid);
  } catch (const IoError&) {
  }
  const std::string id = "o-" + hex64(fnv1a(url + "\n" + uid + "\n" + state)).substr(0, 12);
  const std::string key = "orthanc\n" + url + "\n" + uid;
  const std::string got = volumes.add_source(
      id, "Orthanc series " + uid, "orthanc",
      [url, uid, state](Progress* p) { return load_orthanc_series(url, uid, p, state); }, key, state);
  send_added(got, res);
}

std::string without_trailing_slash(std::string url) {
  while (url.size() > 1 && url.back() == '/') url.pop_back();
  return url;
}

// {"dicomweb": {"url": ..., "study": UID, "series": UID}}: WADO-RS, only
// from the configured DICOMweb root (or the Orthanc server's /dicom-web).
void Server::Impl::post_dicomweb_volume(const json& d, httplib::Response& res) {
  if (!d.is_object()) throw HttpError(400, "dicomweb: must be an object", "dicomweb");
  only_keys(d, "dicomweb", {"url", "study", "series"});
  std::string root = config.dicomweb;
  if (root.empty() && !config.orthanc.empty()) root = without_trailing_slash(config.orthanc) + "/dicom-web";
  if (root.empty())
    throw HttpError(403, "dicomweb: the server has no DICOMweb source (--dicomweb or --orthanc)", "dicomweb");
  root = without_trailing_slash(root);
  if (d.contains("url") && without_trailing_slash(get_string(d, "url", false)) != root)
    throw HttpError(403, "dicomweb.url: only the configured DICOMweb server", "dicomweb.url");
  std::string uids[2];
  const char* keys[2] = {"study", "series"};
  for (int k = 0; k < 2; ++k) {
    const std::string field = std::string("dicomweb.") + keys[k];
    if (!d.contains(keys[k]) || !d[keys[k]].is_string() || d[keys[k]].get<std::string>().empty())
      throw HttpError(400, field + ": a UID is required", field);
    uids[k] = d[keys[k]];
    if (uids[k].size() > 64 || uids[k].find_first_not_of("0123456789.") != std::string::npos)
      throw HttpError(400, field + ": not a DICOM UID (digits and dots, at most 64)", field);
  }
  const std::string study = uids[0], series = uids[1];
  // The id keys on the SOP Instance UIDs and the ETag / Last-Modified of a
  // QIDO-RS answer (none when the server does not answer QIDO-RS).
  std::string state;
  try {
    state = dicomweb_series_state(root, study, series);
  } catch (const IoError&) {
  }
  const std::string id = "w-" + hex64(fnv1a(root + "\n" + study + "\n" + series + "\n" + state)).substr(0, 12);
  const std::string key = "dicomweb\n" + root + "\n" + study + "\n" + series;
  const std::string got = volumes.add_source(id, "DICOMweb series " + series, "dicomweb", [root, study, series](Progress* p) {
    return load_dicomweb_series(root, study, series, p);
  }, key, state);
  send_added(got, res);
}

// Renders, frames, projections and shells of a volume whose source changed.
void Server::Impl::drop_volume(const std::string& id) {
  render_cache.erase_if([&](const std::string&, const RenderPtr& e) { return e->volume == id; });
  const std::string prefix = id + "\n";
  shell_cache.erase_if([&](const std::string& key, const ShellPtr&) { return key.rfind(prefix, 0) == 0; });
}

// The volume, Ready and with its source unchanged (a stat of its files).
VolumeSnapshot Server::Impl::ready_volume(const std::string& id, bool check) {
  if (const std::string gone = check ? volumes.verify(id) : ""; !gone.empty())
    throw HttpError(410, "volume: " + gone, "volume");
  VolumeSnapshot v;
  if (!volumes.find(id, &v)) throw HttpError(404, "volume: no volume with id \"" + id + "\"", "volume");
  if (v.state == LoadState::Gone) throw HttpError(410, "volume: " + v.error, "volume");
  if (v.state == LoadState::Unloaded && !volumes.request_load(id)) throw too_many_loading();
  if (v.state == LoadState::Failed) throw HttpError(422, "volume: failed to load: " + v.error, "volume");
  if (v.state != LoadState::Ready)
    throw HttpError(409, "volume: still loading (GET /v1/volumes/" + id + " reports progress)", "volume");
  return v;
}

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
                                               int* built, double* build_ms) {
  std::vector<ShellPtr> out;
  if (!LayerRenderer::uses_shells(scene)) return out;
  std::unique_ptr<Filter> filter;
  for (const Tissue& t : scene.tissues) {
    const std::vector<float> isos = LayerRenderer::shell_isos(t);
    const std::string key = shell_slot(volume, shell_key(volume, isos, scene.filter));
    ShellPtr shell;
    if (!shell_cache.get(key, &shell)) {
      if (!filter) filter = make_filter(scene.filter);
      shell = std::make_shared<const Shell>(Shell::build_inclusive(grid, *filter, isos));
      ++metrics.shells_built;
      ++*built;
      *build_ms += shell->stats().build_ms;
      shell_cache.put(key, shell, shell->stats().bytes);
    }
    out.push_back(std::move(shell));
  }
  return out;
}

// A field for the compositor's cut faces, when a plane draws one.
struct CutFaceField {
  CutFaceField(const Grid& grid, const Scene& scene) {
    for (const CutPlane& p : scene.cut_planes)
      if (p.face != CutFace::None) {
        filter = make_filter(scene.filter);
        field = std::make_unique<Field>(grid, *filter);
        break;
      }
  }
  std::unique_ptr<Filter> filter;
  std::unique_ptr<Field> field;
};

// ---------------------------------------------------------------------------
// Renders: depth layers by LayerRenderer, the image by Compositor (Bosma
// 2000, ch. 8.4 to 8.7), the frame kept for re-compositing.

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
  return run_on_pool<RenderPtr>(req, client, [=, this]() -> RenderPtr {
    auto e = std::make_shared<RenderEntry>();
    e->id = id;
    e->volume = volume;
    e->quality = quality;
    e->scene = scene;
    e->grid = grid;
    e->png_level = png_level(quality);
    std::vector<ShellPtr> shells = shells_for(volume, *grid, scene, &e->shells_built, &e->shell_ms);
    const LayerRenderer renderer(*grid, scene, std::move(shells));
    e->frame = renderer.render(threads);
    e->filter = make_filter(scene.filter);
    e->field = std::make_unique<Field>(*grid, *e->filter);
    e->compositor = std::make_unique<Compositor>(e->field.get());
    CompositeStats cs;
    const Image8 image = e->compositor->composite(e->frame, scene, &cs);
    e->composite_ms = cs.composite_ms;
    const auto t0 = Clock::now();
    e->png = encode_png(image, e->png_level);
    e->encode_ms = ms_since(t0);
    e->etag = quote_etag(fnv1a(e->png.data(), e->png.size()));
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

void send_png(const httplib::Request& req, httplib::Response& res, const RenderEntry& e,
              const std::vector<std::uint8_t>& png, const std::string& etag) {
  res.set_header("X-Render-Id", e.id);
  res.set_header("Cache-Control", "private, no-cache");
  if (not_modified(req, res, etag)) return;
  res.set_content(std::string(png.begin(), png.end()), "image/png");
}

void Server::Impl::post_render(const httplib::Request& req, httplib::Response& res) {
  const json body = parse_body(req);
  const VolumeSnapshot v = ready_volume(get_string(body, "volume", true));
  const RenderRequest r = parse_render_request(body, v, config);
  bool hit = false;
  const RenderPtr e = render(&req, r.volume, r.scene, r.quality, r.client, &hit);
  res.set_header("X-Cache", hit ? "hit" : "miss");
  res.set_header("X-Render-Ms", std::to_string(e->frame.stats.render_ms));
  send_png(req, res, *e, e->png, e->etag);
}

RenderPtr Server::Impl::stored(const std::string& id) {
  RenderPtr e;
  if (!render_cache.peek(id, &e) || e->projection)
    throw HttpError(404, "no stored render with id " + id + " (never made, or evicted)", "id");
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
                    {"composite_ms", e->composite_ms},
                    {"encode_ms", e->encode_ms}}}});
}

void Server::Impl::get_render_png(const httplib::Request& req, httplib::Response& res) {
  const RenderPtr e = stored(req.matches[1]);
  send_png(req, res, *e, e->png, e->etag);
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
  const Scene scene = changed_scene(e->scene, body);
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
      int built = 0;
      double build_ms = 0;
      const LayerRenderer renderer(*e->grid, e->scene, shells_for(e->volume, *e->grid, e->scene, &built, &build_ms));
      const std::int64_t n = renderer.update(&frame, scene, threads);
      metrics.rays += n;
      const CutFaceField faces(*e->grid, scene);
      return std::make_pair(Compositor(faces.field.get()).composite(frame, scene), n);
    });
    image = std::move(img);
    rays = cast;
  }
  const std::vector<std::uint8_t> png = encode_png(image, png_level(quality));
  const double ms = ms_since(t0);
  ++metrics.composites;
  {
    std::lock_guard lock(metrics.mutex);
    metrics.composite_ms_total += ms;
  }
  res.set_header("X-Rays-Cast", std::to_string(rays));
  res.set_header("X-Composite-Ms", std::to_string(ms));
  send_png(req, res, *e, png, quote_etag(fnv1a(png.data(), png.size())));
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
    return shells_for(volume, *grid, s, &built, &ms).at(0);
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
    const int threads = config.render_threads;
    e = run_on_pool<RenderPtr>(&req, "", [=, this]() -> RenderPtr {
      auto entry = std::make_shared<RenderEntry>();
      entry->projection = true;
      entry->id = id;
      entry->volume = volume;
      entry->quality = quality;
      const ProjectionResult r = project(*grid, spec, threads);
      entry->composite_ms = r.stats.ms;
      entry->png = encode_png(to_grey(r, *spec.window), png_level(quality));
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

json http_json(const GuardCounters& c) {
  return {{"connections_open", c.connections_open},   {"connections_total", c.connections_total},
          {"connections_refused", c.connections_refused}, {"timeouts", c.timeouts},
          {"refusals", c.refusals},                   {"workers_busy", c.workers_busy}};
}

void Server::Impl::get_metrics(const httplib::Request&, httplib::Response& res) {
  const QueueCounters q = queue.counters();
  int loaded = 0, loading = 0;
  std::uint64_t volume_bytes = 0;
  json per_volume = json::object();
  for (const VolumeSnapshot& v : volumes.list()) {
    loaded += v.state == LoadState::Ready;
    loading += v.state == LoadState::Loading;
    volume_bytes += v.bytes;
    if (v.bytes) per_volume[v.id] = v.bytes;
  }
  json j{{"requests_total", metrics.requests.load()},
         {"renders_total", metrics.renders.load()},
         {"composites_total", metrics.composites.load()},
         {"rays_cast_total", metrics.rays.load()},
         {"shells_built_total", metrics.shells_built.load()},
         {"render_timeouts_total", metrics.timeouts.load()},
         {"disconnects_total", metrics.disconnects.load()},
         {"projections_total", metrics.projections.load()},
         {"draining", draining.load()},
         {"http", http_json(http.counters())},
         {"volumes", {{"ready", loaded}, {"loading", loading}, {"max_volumes", config.max_volumes},
                      {"bytes", volume_bytes}, {"budget_bytes", volumes.budget_bytes()}, {"bytes_by_id", per_volume}}},
         {"render_cache", cache_json(render_cache.counters())},
         {"shell_cache", cache_json(shell_cache.counters())},
         {"queue",
          {{"pending", q.pending},
           {"running", q.running},
           {"completed", q.completed},
           {"superseded", q.superseded},
           {"rejected", q.rejected},
           {"cancelled", q.cancelled},
           {"max_pending", config.max_queue}}}};
  {
    std::lock_guard lock(metrics.mutex);
    j["render_ms_total"] = metrics.render_ms_total;
    j["render_ms_max"] = metrics.render_ms_max;
    j["composite_ms_total"] = metrics.composite_ms_total;
  }
  send_json(res, j);
}

// ---------------------------------------------------------------------------

void Server::Impl::routes() {
  using Method = void (Impl::*)(const httplib::Request&, httplib::Response&);
  auto bind = [this](Method m) {
    return guarded([this, m](const httplib::Request& q, httplib::Response& r) {
      // Counted in flight while it runs, for Server::drain.
      struct InFlight {
        Impl& im;
        explicit InFlight(Impl& i) : im(i) {
          std::lock_guard lock(im.flight_mutex);
          ++im.in_flight;
        }
        ~InFlight() {
          std::lock_guard lock(im.flight_mutex);
          --im.in_flight;
          im.flight_cv.notify_all();
        }
      } counted(*this);
      (this->*m)(q, r);
      if (draining) r.set_header("Connection", "close");
    });
  };
  const std::string id = "([0-9a-f]{16})";
  route("GET", "/v1/volumes", bind(&Impl::get_volumes));
  route("GET", R"(/v1/volumes/([A-Za-z0-9_.\-]+))", bind(&Impl::get_volume));
  route("POST", "/v1/volumes", bind(&Impl::post_volume));
  route("POST", "/v1/renders", bind(&Impl::post_render));
  route("GET", "/v1/renders/" + id, bind(&Impl::get_render));
  route("GET", "/v1/renders/" + id + "/image.png", bind(&Impl::get_render_png));
  route("GET", "/v1/renders/" + id + "/depth.exr", bind(&Impl::get_depth_exr));
  route("GET", "/v1/renders/" + id + "/depth", bind(&Impl::get_depth_pixel));
  route("POST", "/v1/renders/" + id + "/composite", bind(&Impl::post_composite));
  route("POST", "/v1/shells", bind(&Impl::post_shell));
  route("POST", "/v1/projections", bind(&Impl::post_projection));
  route("GET", "/v1/metrics", bind(&Impl::get_metrics));
  // Health: no token, no worker (answered even when every worker is busy).
  route("GET", kHealthPath, [](const httplib::Request&, httplib::Response& res) {
    send_json(res, {{"status", "ok"}});
  });
  http.set_priority_path(kHealthPath);
  // The viewer's static files, from the binary.
  for (const WebAsset& a : web_assets()) {
    const std::string body(reinterpret_cast<const char*>(a.data), a.size);
    const std::string mime = a.mime;
    auto serve = [body, mime](const httplib::Request&, httplib::Response& res) {
      res.set_content(body, mime);
    };
    route("GET", "/" + std::string(a.name), serve);
    if (std::string(a.name) == "index.html") route("GET", "/", serve);
  }
  refuse_other_methods();
}

void Server::Impl::route(const char* method, const std::string& pattern, httplib::Server::Handler h) {
  if (std::string(method) == "GET") http.Get(pattern, std::move(h));
  else http.Post(pattern, std::move(h));
  route_methods[pattern].push_back(method);
}

// A known path asked with another method: 405 with Allow. Registered after
// every route, as httplib's handlers of the other methods (httplib matches
// the patterns; HEAD goes to the GET handlers).
void Server::Impl::refuse_other_methods() {
  using Register = httplib::Server& (httplib::Server::*)(const std::string&, httplib::Server::Handler);
  const std::pair<const char*, Register> all[] = {
      {"GET", &httplib::Server::Get},       {"POST", &httplib::Server::Post},    {"PUT", &httplib::Server::Put},
      {"PATCH", &httplib::Server::Patch},   {"DELETE", &httplib::Server::Delete}, {"OPTIONS", &httplib::Server::Options}};
  for (const auto& [pattern, methods] : route_methods) {
    std::string allow;
    for (const std::string& m : methods) allow += (allow.empty() ? "" : ", ") + m + (m == "GET" ? ", HEAD" : "");
    for (const auto& [method, add] : all) {
      if (std::find(methods.begin(), methods.end(), method) != methods.end()) continue;
      (http.*add)(pattern, [allow](const httplib::Request& req, httplib::Response& res) {
        res.set_header("Allow", allow);
        send_error(res, 405, req.method + " is not allowed on " + req.path + " (Allow: " + allow + ")", "method");
      });
    }
  }
}

Server::Server(ServerConfig config) {
  validate(config);
  impl_ = std::make_unique<Impl>(std::move(config));
  Impl& im = *impl_;
  if (im.config.phantoms)
    for (const PhantomInfo& p : phantom_list()) im.volumes.add_phantom(p.name);
  im.http.set_pre_routing_handler([&im](const httplib::Request& req, httplib::Response& res) {
    ++im.metrics.requests;
    if (im.draining) {  // a new request on a kept-alive connection
      res.set_header("Connection", "close");
      res.set_header("Retry-After", "1");
      send_error(res, 503, "the server is shutting down", "");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (!im.same_site(req, res) || !im.authorised(req, res)) return httplib::Server::HandlerResponse::Handled;
    // The CORS preflight of an allowed origin (same_site set its header).
    if (req.method == "OPTIONS" && res.has_header("Access-Control-Allow-Origin")) {
      res.status = 204;
      res.set_header("Access-Control-Allow-Methods", "GET, POST");
      res.set_header("Access-Control-Allow-Headers", "Authorization, Content-Type");
      res.set_header("Access-Control-Max-Age", "600");
      return httplib::Server::HandlerResponse::Handled;
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });
  // Refusals httplib makes itself (413, 404 of unknown paths) get a JSON body too.
  im.http.set_error_handler(httplib::Server::HandlerWithResponse([](const httplib::Request& req, httplib::Response& res) {
    if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;
    if (res.status == 413) send_error(res, 413, "the request body is too large (max_body_bytes)", "body");
    else if (res.status == 404) send_error(res, 404, "no such resource: " + req.path, "");
    else send_error(res, res.status, "HTTP error " + std::to_string(res.status), "");
    return httplib::Server::HandlerResponse::Handled;
  }));
  im.routes();
}

Server::~Server() { stop(); }

int Server::drain(double timeout_s) {
  Impl& im = *impl_;
  int in_flight = 0;
  {
    std::lock_guard lock(im.flight_mutex);
    in_flight = im.in_flight;
  }
  im.draining = true;
  im.http.stop();  // closes the listening socket; running handlers go on
  {
    std::unique_lock lock(im.flight_mutex);
    const auto limit = std::chrono::duration<double>(std::max(0.0, timeout_s));
    if (!im.flight_cv.wait_for(lock, limit, [&] { return im.in_flight == 0; })) {
      // Past the timeout: pending renders are dropped and their requests,
      // like those still waiting for a running render, answered 503.
      im.abandon = true;
      lock.unlock();
      im.queue.cancel_all();
    }
  }
  stop();
  return in_flight;
}

std::shared_ptr<void> Server::hold_render_workers() {
  Impl& im = *impl_;
  struct Gate {
    std::mutex m;
    std::condition_variable cv;
    int holding = 0;
    bool open = false;
  };
  auto gate = std::make_shared<Gate>();
  for (int i = 0; i < im.config.render_workers; ++i) {
    const auto ticket = im.queue.submit(
        "",
        [gate] {
          std::unique_lock lock(gate->m);
          ++gate->holding;
          gate->cv.notify_all();
          gate->cv.wait(lock, [&] { return gate->open; });
        },
        [] {});
    if (ticket == 0) throw std::runtime_error("hold_render_workers: the render queue is full");
  }
  {
    std::unique_lock lock(gate->m);
    gate->cv.wait(lock, [&] { return gate->holding == im.config.render_workers; });
  }
  return std::shared_ptr<void>(nullptr, [gate](void*) {
    std::lock_guard lock(gate->m);
    gate->open = true;
    gate->cv.notify_all();
  });
}

void Server::start() {
  Impl& im = *impl_;
  if (im.thread.joinable()) throw std::runtime_error("the server is already running");
  if (im.config.port == 0) {
    im.bound_port = im.http.bind_to_any_port(im.config.bind);
  } else {
    im.bound_port = im.http.bind_to_port(im.config.bind, im.config.port) ? im.config.port : -1;
  }
  if (im.bound_port <= 0)
    throw std::runtime_error("cannot listen on " + im.config.bind + ":" + std::to_string(im.config.port));
  im.http.widen_backlog();
  im.thread = std::thread([&im] { im.http.listen_after_bind(); });
  // httplib has no wait_until_ready: poll, bounded.
  for (int i = 0; i < 500 && !im.http.is_running(); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  if (!im.http.is_running()) {
    stop();
    throw std::runtime_error("the HTTP server did not start");
  }
}

void Server::stop() {
  if (!impl_) return;
  impl_->http.stop();
  if (impl_->thread.joinable()) impl_->thread.join();
}

bool Server::running() const { return impl_->http.is_running(); }
int Server::port() const { return impl_->bound_port; }

std::string Server::url() const {
  const std::string& host = impl_->config.bind;
  const bool any = host == "0.0.0.0" || host == "::";
  const std::string shown = any ? "127.0.0.1" : (host.find(':') != std::string::npos ? "[" + host + "]" : host);
  return "http://" + shown + ":" + std::to_string(port()) + "/";
}

}  // namespace isocast::server
