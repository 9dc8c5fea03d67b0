// `isocast serve`: the lifecycle (start, drain, stop), access (token, Host,
// Origin) and the route table. The routes live by resource in
// routes_volumes.cpp, routes_renders.cpp, routes_shells.cpp,
// routes_projections.cpp and routes_metrics.cpp over the state of
// server_impl.h; errors and JSON helpers in respond.h.
#include "server/server.h"

#include <httplib.h>

#include <arpa/inet.h>

#include <algorithm>
#include <chrono>
#include <mutex>
#include <stdexcept>
#include <thread>

#include "samples/phantoms.h"
#include "server/openapi.h"
#include "server/server_impl.h"

namespace isocast::server {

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

// Health checks need no token.
constexpr const char* kHealthPath = "/v1/health";
// Prometheus's text format: the /v1/metrics counters, per-route latency; token as /v1.
constexpr const char* kPrometheusPath = "/metrics";

bool Server::Impl::authorised(const httplib::Request& req, httplib::Response& res) const {
  if (config.token.empty() || (req.path.rfind("/v1", 0) != 0 && req.path != kPrometheusPath) ||
      req.path == kHealthPath)
    return true;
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
// own ("http://" + Host) or one of cors_origins (answered with CORS headers,
// server/cors.h, and its preflight 204). 403 otherwise.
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
  if (cors.allowed(origin)) {
    cors.allow(res, origin);
    return true;
  }
  send_error(res, 403, "Origin: " + origin + " may not use this server (cors_origins)", "Origin");
  return false;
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
  route("GET", "/v1/series", bind(&Impl::get_series));
  route("GET", "/v1/studies", bind(&Impl::get_studies));
  route("GET", R"(/v1/studies/([0-9.]+)/series)", bind(&Impl::get_study_series));
  route("GET", "/v1/volumes", bind(&Impl::get_volumes));
  route("GET", R"(/v1/volumes/([A-Za-z0-9_.\-]+))", bind(&Impl::get_volume));
  route("POST", "/v1/volumes", bind(&Impl::post_volume));
  route("GET", R"(/v1/volumes/([A-Za-z0-9_.\-]+)/value)", bind(&Impl::get_value));
  route("POST", "/v1/renders", bind(&Impl::post_render));
  route("GET", "/v1/renders/" + id, bind(&Impl::get_render));
  route("GET", "/v1/renders/" + id + "/image.png", bind(&Impl::get_render_png));
  route("GET", "/v1/renders/" + id + "/image.jpg", bind(&Impl::get_render_jpeg));
  route("GET", "/v1/renders/" + id + "/depth.exr", bind(&Impl::get_depth_exr));
  route("GET", "/v1/renders/" + id + "/depth", bind(&Impl::get_depth_pixel));
  route("POST", "/v1/renders/" + id + "/composite", bind(&Impl::post_composite));
  route("POST", "/v1/shells", bind(&Impl::post_shell));
  route("POST", "/v1/projections", bind(&Impl::post_projection));
  route("GET", "/v1/metrics", bind(&Impl::get_metrics));
  route("GET", "/v1/openapi.json", bind(&Impl::get_openapi));
  route("GET", kPrometheusPath, bind(&Impl::get_prometheus));
  // Health: no token, no worker (answered even when every worker is busy).
  route("GET", kHealthPath, guarded([this](const httplib::Request& q, httplib::Response& r) { get_health(q, r); }));
  http.set_priority_path(kHealthPath);
  // The viewer's static files, from the binary, with ETags (routes_front.cpp).
  web_routes();
  refuse_other_methods();
}

void Server::Impl::route(const char* method, const std::string& pattern, httplib::Server::Handler handler) {
  // Timed per pattern for GET /metrics (the handlers are guarded: they do not throw).
  auto h = [this, pattern, handler = std::move(handler)](const httplib::Request& req, httplib::Response& res) {
    const auto t0 = Clock::now();
    handler(req, res);
    latency.record(pattern, ms_since(t0) / 1000);
  };
  if (std::string(method) == "GET") http.Get(pattern, std::move(h));
  else http.Post(pattern, std::move(h));
  route_methods[pattern].push_back(method);
}

// A known path asked with another method: 405 with Allow (OPTIONS: the CORS
// preflight of an allowed origin is answered 204 instead). Registered after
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
      (http.*add)(pattern, [this, allow](const httplib::Request& req, httplib::Response& res) {
        // The CORS preflight of an allowed origin (same_site set its headers).
        if (Cors::is_preflight(req) && res.has_header("Access-Control-Allow-Origin"))
          return cors.preflight(res, allow);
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
  im.http.set_access_log(&im.access_log);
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
    im.cors.vary(res);
    if (!im.same_site(req, res)) return httplib::Server::HandlerResponse::Handled;
    // The CORS preflight of an allowed origin (same_site set its headers)
    // goes to the route's OPTIONS handler (refuse_other_methods) without
    // the token: browsers send preflights without it.
    if (Cors::is_preflight(req) && res.has_header("Access-Control-Allow-Origin"))
      return httplib::Server::HandlerResponse::Unhandled;
    if (!im.authorised(req, res)) return httplib::Server::HandlerResponse::Handled;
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
  im.http.set_node_name(im.config.node_name.empty() ? im.config.bind + ":" + std::to_string(im.bound_port)
                                                    : im.config.node_name);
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

std::vector<std::pair<std::string, std::string>> Server::api_routes() const {
  std::vector<std::pair<std::string, std::string>> out;
  for (const auto& [pattern, methods] : impl_->route_methods)
    if (pattern.rfind("/v1/", 0) == 0)
      for (const std::string& m : methods) out.emplace_back(m, pattern);
  return out;
}

bool Server::running() const { return impl_->http.is_running(); }
int Server::port() const { return impl_->bound_port; }
std::int64_t Server::open_connections() const {
  const GuardCounters c = impl_->http.counters();
  return c.connections_open + c.connection_threads;
}

std::string Server::url() const {
  const std::string& host = impl_->config.bind;
  const bool any = host == "0.0.0.0" || host == "::";
  const std::string shown = any ? "127.0.0.1" : (host.find(':') != std::string::npos ? "[" + host + "]" : host);
  return "http://" + shown + ":" + std::to_string(port()) + "/";
}

}  // namespace isocast::server
