// The service's state (Server::Impl) shared by the files of its routes:
// server.cpp (lifecycle, access, the route table), routes_volumes.cpp,
// routes_renders.cpp (renders, frames, depth, composites), routes_shells.cpp,
// routes_projections.cpp, routes_metrics.cpp. Private to server/.
#pragma once

#include <httplib.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "render/composite.h"
#include "render/field.h"
#include "render/filter.h"
#include "render/layers.h"
#include "render/pipeline.h"
#include "render/shell.h"
#include "server/access_log.h"
#include "server/connection.h"
#include "server/cors.h"
#include "server/http_guard.h"
#include "server/lru_cache.h"
#include "server/render_queue.h"
#include "server/respond.h"
#include "server/series_list.h"
#include "server/server.h"
#include "server/volume_store.h"

namespace isocast::server {

// ---------------------------------------------------------------------------
// Stored renders: everything re-compositing needs, under the render id.

struct RenderEntry {
  bool projection = false;            // a /v1/projections image: png only
  std::string id, volume, quality;
  Scene scene;                        // as rendered (interactive: half size)
  bool monochrome1 = false;           // the volume's: new cut planes' MPR grey inverted
  std::shared_ptr<const Grid> grid;   // the volume's, shared with the store
  // The volume's pipeline (render/pipeline.h), shared with the store: its
  // re-casts go through it, and it outlives an unload of the volume.
  std::shared_ptr<Pipeline> pipeline;
  LayerFrame frame;                   // the depth layers (render/layers.h)
  std::vector<std::uint8_t> png;      // Compositor over the frame, no changes
  std::string etag;
  std::vector<std::uint8_t> jpeg;     // the same image as JPEG (server/frame_codec.h); not for projections
  std::string jpeg_etag;
  int png_level = 6;
  double shell_ms = 0, composite_ms = 0, encode_ms = 0;
  // The pipeline's share of this render: preparing the filter (0 when it
  // was ready) and the scene's layer set-up (the iso change).
  double prepare_ms = 0, layers_setup_ms = 0;
  int shells_built = 0;               // 0 when every shell came from the cache (or none was needed)
  // The scene's prepared filter and field (cut faces), and the render's
  // compositor over it: its kept stages make a run of composites of this
  // render (a slider dragged) cheaper than the first (render/composite.h).
  std::shared_ptr<const Pipeline::Prepared> prepared;
  std::unique_ptr<Compositor> compositor;

  std::int64_t bytes() const {
    std::int64_t b = static_cast<std::int64_t>(png.size() + jpeg.size() + sizeof(*this) + Compositor::kept_bytes_bound(frame));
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

// Per route pattern: a histogram of the handler's time (GET /metrics).
struct RouteLatency {
  static constexpr double kBoundsS[] = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30};
  static constexpr std::size_t kBuckets = sizeof(kBoundsS) / sizeof(kBoundsS[0]);
  struct Histogram {
    std::int64_t buckets[kBuckets] = {};  // cumulative: samples <= each bound
    std::int64_t count = 0;
    double sum = 0;
  };
  void record(const std::string& route, double seconds);
  std::mutex mutex;
  std::map<std::string, Histogram> routes;
};

struct Metrics {
  std::atomic<std::int64_t> requests{0}, renders{0}, composites{0}, rays{0}, shells_built{0};
  std::atomic<std::int64_t> timeouts{0}, disconnects{0}, projections{0};
  std::mutex mutex;
  double render_ms_total = 0, render_ms_max = 0, composite_ms_total = 0;
};


// The loader pool's settings; files only from inside the data folder (server.cpp).
VolumeStore::Options volume_store_options(const ServerConfig& c);

// "http://x/" -> "http://x" (routes_volumes.cpp).
std::string without_trailing_slash(std::string url);

// PNG level of a quality: "interactive" 1, "still" 6 (routes_renders.cpp).
int png_level(const std::string& quality);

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

  // cors_origins and their older name, allowed_origins.
  static std::vector<std::string> cors_origins(const ServerConfig& c) {
    std::vector<std::string> o = c.cors_origins;
    o.insert(o.end(), c.allowed_origins.begin(), c.allowed_origins.end());
    return o;
  }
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
  AccessLog access_log{config.access_log};  // before http, which writes to it
  Clock::time_point started = Clock::now();  // GET /v1/health's uptime_s
  Cors cors{cors_origins(config)};
  // Files open only inside it (null without --data).
  std::shared_ptr<const InputRoot> data_root =
      config.data ? std::make_shared<const InputRoot>(*config.data) : nullptr;
  VolumeStore volumes;
  LruCache<RenderPtr> render_cache;
  LruCache<ShellPtr> shell_cache;
  Metrics metrics;
  RouteLatency latency;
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
  // The shells of a scene's tissues for `filter` (the scene's), from the
  // shell cache or built and cached.
  std::vector<ShellPtr> shells_for(const std::string& volume, const Grid& grid, const Scene& scene,
                                   const Filter& filter, int* built, double* build_ms);
  // The layer renderer of a scene through the volume's pipeline, its cell
  // shells (a filter other than trilinear) from the shell cache.
  std::unique_ptr<LayerRenderer> layers_for(Pipeline& pipeline, const std::string& volume, const Scene& scene,
                                            RenderEntry* stats);
  RenderPtr render(const httplib::Request* req, const std::string& volume, Scene scene,
                   const std::string& quality, const std::string& client, bool* cache_hit);
  RenderPtr stored(const std::string& id);

  std::filesystem::path confined(const std::string& rel, const std::string& field) const;
  std::vector<NumberedSeries> series_of(const std::filesystem::path& resolved,
                                        std::vector<std::string>* unreadable = nullptr) const;
  LoadChoice load_choice(const json& body, const std::filesystem::path& resolved) const;
  void get_series(const httplib::Request&, httplib::Response&);
  std::string dicomweb_root(const std::string& field) const;
  void get_studies(const httplib::Request&, httplib::Response&);
  void get_study_series(const httplib::Request&, httplib::Response&);
  void get_volumes(const httplib::Request&, httplib::Response&);
  void get_volume(const httplib::Request&, httplib::Response&);
  void post_volume(const httplib::Request&, httplib::Response&);
  void post_orthanc_volume(const json& orthanc, httplib::Response& res);
  void post_dicomweb_volume(const json& dicomweb, httplib::Response& res);
  void post_render(const httplib::Request&, httplib::Response&);
  void get_render(const httplib::Request&, httplib::Response&);
  void get_render_png(const httplib::Request&, httplib::Response&);
  void get_render_jpeg(const httplib::Request&, httplib::Response&);
  void get_depth_exr(const httplib::Request&, httplib::Response&);
  void get_depth_pixel(const httplib::Request&, httplib::Response&);
  void post_composite(const httplib::Request&, httplib::Response&);
  void post_shell(const httplib::Request&, httplib::Response&);
  void post_projection(const httplib::Request&, httplib::Response&);
  void get_value(const httplib::Request&, httplib::Response&);
  void get_metrics(const httplib::Request&, httplib::Response&);
  void get_health(const httplib::Request&, httplib::Response&);
  void web_routes();
  void get_openapi(const httplib::Request&, httplib::Response&);
  json metrics_json();
  void get_prometheus(const httplib::Request&, httplib::Response&);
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

}  // namespace isocast::server
