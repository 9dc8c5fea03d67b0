#include "server/cors.h"

#include <algorithm>

namespace isocast::server {

bool Cors::allowed(const std::string& origin) const {
  return std::find(origins_.begin(), origins_.end(), origin) != origins_.end();
}

void Cors::vary(httplib::Response& res) const {
  if (enabled()) res.set_header("Vary", "Origin");
}

void Cors::allow(httplib::Response& res, const std::string& origin) const {
  res.set_header("Access-Control-Allow-Origin", origin);
  res.set_header("Access-Control-Expose-Headers", kExposed);
}

bool Cors::is_preflight(const httplib::Request& req) {
  return req.method == "OPTIONS" && req.has_header("Origin") && req.has_header("Access-Control-Request-Method");
}

void Cors::preflight(httplib::Response& res, const std::string& allow) const {
  res.status = 204;
  res.set_header("Access-Control-Allow-Methods", allow);
  res.set_header("Access-Control-Allow-Headers", kRequestHeaders);
  res.set_header("Access-Control-Max-Age", "600");
}

}  // namespace isocast::server
