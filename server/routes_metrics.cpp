// Metrics: GET /v1/metrics.

#include "server/server_impl.h"
#include "server/openapi.h"

#include <httplib.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>


namespace isocast::server {

json http_json(const GuardCounters& c) {
  return {{"connections_open", c.connections_open},   {"connections_total", c.connections_total},
          {"connections_refused", c.connections_refused}, {"timeouts", c.timeouts},
          {"refusals", c.refusals},                   {"workers_busy", c.workers_busy}};
}

void Server::Impl::get_metrics(const httplib::Request&, httplib::Response& res) {
  const QueueCounters q = queue.counters();
  int loaded = 0, loading = 0;
  for (const VolumeSnapshot& v : volumes.list()) {
    loaded += v.state == LoadState::Ready;
    loading += v.state == LoadState::Loading;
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
         {"volumes", {{"ready", loaded}, {"loading", loading}, {"max_volumes", config.max_volumes}}},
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

void Server::Impl::get_openapi(const httplib::Request&, httplib::Response& res) {
  res.set_content(openapi_json(), "application/json");
}

}  // namespace isocast::server
