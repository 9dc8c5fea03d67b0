// Cross-origin requests (CORS, the Fetch standard) only from the configured
// origins (`cors_origins`; none by default). An allowed origin's answers
// carry Access-Control-Allow-Origin and expose the service's headers
// (X-Render-Id and the like: without them a viewer served elsewhere cannot
// read which render it got); its preflight OPTIONS is answered 204 with the
// route's methods and the request headers the service reads. Another
// origin gets no CORS header at all (the Host/Origin check of server.cpp
// refuses it 403). With any origin configured, every answer says
// Vary: Origin, so a shared cache never hands one origin's answer to another.
#pragma once

#include <httplib.h>

#include <string>
#include <vector>

namespace isocast::server {

class Cors {
 public:
  explicit Cors(std::vector<std::string> origins) : origins_(std::move(origins)) {}
  bool enabled() const { return !origins_.empty(); }
  // Exact match, as browsers send it (scheme://host[:port]).
  bool allowed(const std::string& origin) const;
  // On every answer while enabled.
  void vary(httplib::Response& res) const;
  // An allowed origin's answer: Access-Control-Allow-Origin and -Expose-Headers.
  void allow(httplib::Response& res, const std::string& origin) const;
  // OPTIONS with Access-Control-Request-Method from an allowed origin.
  static bool is_preflight(const httplib::Request& req);
  // 204 with the methods of the path's route (`allow`: "GET, HEAD, POST").
  void preflight(httplib::Response& res, const std::string& allow) const;

  static constexpr const char* kExposed =
      "X-Render-Id, X-Cache, X-Render-Ms, X-Composite-Ms, X-Rays-Cast, X-Projection-Ms, X-Superseded, "
      "X-Request-Id, X-Isocast-Node, ETag, Retry-After";
  static constexpr const char* kRequestHeaders = "Authorization, Content-Type, Accept, If-None-Match, X-Request-Id";

 private:
  std::vector<std::string> origins_;
};

}  // namespace isocast::server
