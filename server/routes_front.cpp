// GET /v1/health (the balancer's check: status, version, uptime) and the
// viewer's static files with strong ETags.
#include <httplib.h>

#include <string>

#include "server/server_impl.h"
#include "server/web_assets.h"

#ifndef ISOCAST_VERSION
#error "ISOCAST_VERSION: the CMake project version (server/CMakeLists.txt)"
#endif

namespace isocast::server {

void Server::Impl::get_health(const httplib::Request&, httplib::Response& res) {
  const double uptime_s = ms_since(started) / 1000;
  const std::string node =
      config.node_name.empty() ? config.bind + ":" + std::to_string(bound_port) : config.node_name;
  send_json(res, {{"status", "ok"},
                  {"version", ISOCAST_VERSION},
                  {"uptime_s", static_cast<double>(static_cast<long long>(uptime_s * 1000)) / 1000},
                  {"node", node}});
}

// Each file under its name (index.html also at /), with a strong ETag of
// its bytes and Cache-Control: no-cache, so a browser revalidates (304)
// and a new build's files are never taken from a stale cache.
void Server::Impl::web_routes() {
  for (const WebAsset& a : web_assets()) {
    const std::string body(reinterpret_cast<const char*>(a.data), a.size);
    const std::string mime = a.mime, etag = quote_etag(fnv1a(body));
    auto serve = [body, mime, etag](const httplib::Request& req, httplib::Response& res) {
      res.set_header("Cache-Control", "no-cache");
      if (not_modified(req, res, etag)) return;
      res.set_content(body, mime);
    };
    route("GET", "/" + std::string(a.name), serve);
    if (std::string(a.name) == "index.html") route("GET", "/", serve);
  }
}

}  // namespace isocast::server
