// Metrics: GET /v1/metrics (JSON) and GET /metrics (the same counters in
// Prometheus's text format, plus per-route latency histograms).

#include "server/server_impl.h"
#include "server/openapi.h"

#include <httplib.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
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

void Server::Impl::get_metrics(const httplib::Request&, httplib::Response& res) { send_json(res, metrics_json()); }

json Server::Impl::metrics_json() {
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
                      {"bytes", volume_bytes}, {"reserved_bytes", volumes.reserved_bytes()},
                      {"budget_bytes", volumes.budget_bytes()}, {"bytes_by_id", per_volume}}},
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
  return j;
}

void RouteLatency::record(const std::string& route, double seconds) {
  std::lock_guard lock(mutex);
  Histogram& h = routes[route];
  for (std::size_t b = 0; b < kBuckets; ++b)
    if (seconds <= kBoundsS[b]) ++h.buckets[b];
  ++h.count;
  h.sum += seconds;
}

namespace {

// A label value in the text format: backslash, quote and newline escaped.
std::string label(const std::string& v) {
  std::string out;
  for (char c : v) {
    if (c == '\\' || c == '"') out += '\\';
    if (c == '\n') {
      out += "\\n";
      continue;
    }
    out += c;
  }
  return out;
}

// Every number (and boolean, as 0/1) of the metrics JSON as one sample,
// its name the key path joined by '_'.
void flatten(const json& j, const std::string& name, std::string* out) {
  if (j.is_object()) {
    for (const auto& [k, v] : j.items()) flatten(v, name + "_" + k, out);
    return;
  }
  if (!j.is_number() && !j.is_boolean()) return;
  const bool counter = name.size() > 6 && name.compare(name.size() - 6, 6, "_total") == 0;
  *out += "# TYPE " + name + (counter ? " counter\n" : " gauge\n");
  *out += name + " " + (j.is_boolean() ? std::string(j.get<bool>() ? "1" : "0") : j.dump()) + "\n";
}

}  // namespace

// GET /metrics: Prometheus text format 0.0.4.
void Server::Impl::get_prometheus(const httplib::Request&, httplib::Response& res) {
  std::string out;
  flatten(metrics_json(), "isocast", &out);
  out += "# HELP isocast_request_duration_seconds Time in the route's handler.\n";
  out += "# TYPE isocast_request_duration_seconds histogram\n";
  std::lock_guard lock(latency.mutex);
  for (const auto& [route, h] : latency.routes) {
    const std::string r = "route=\"" + label(route) + "\"";
    for (std::size_t b = 0; b < RouteLatency::kBuckets; ++b)
    {
      char le[32];
      std::snprintf(le, sizeof le, "%g", RouteLatency::kBoundsS[b]);
      out += "isocast_request_duration_seconds_bucket{" + r + ",le=\"" + le + "\"} " + std::to_string(h.buckets[b]) +
             "\n";
    }
    out += "isocast_request_duration_seconds_bucket{" + r + ",le=\"+Inf\"} " + std::to_string(h.count) + "\n";
    out += "isocast_request_duration_seconds_sum{" + r + "} " + json(h.sum).dump() + "\n";
    out += "isocast_request_duration_seconds_count{" + r + "} " + std::to_string(h.count) + "\n";
  }
  res.set_content(out, "text/plain; version=0.0.4");
}

void Server::Impl::get_openapi(const httplib::Request&, httplib::Response& res) {
  res.set_content(openapi_json(), "application/json");
}

}  // namespace isocast::server
