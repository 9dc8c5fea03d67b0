#include "server/respond.h"

#include <algorithm>
#include <cctype>
#include <cmath>

#include "io/error.h"
#include "render/json_text.h"

namespace isocast::server {

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// Strings from the request (paths, keys) may be invalid UTF-8: replaced
// by U+FFFD rather than failing the answer.
void send_json(httplib::Response& res, const json& j, int status) {
  res.status = status;
  res.set_content(j.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

void send_error(httplib::Response& res, int status, const std::string& msg, const std::string& field,
                const std::string& code) {
  json j{{"error", msg}, {"field", field.empty() ? json(nullptr) : json(field)}};
  if (!code.empty()) j["code"] = code;
  send_json(res, j, status);
}

// The field a parser named at the start of its message ("camera.fov_deg: ...").
std::string field_of(const std::string& message) {
  const auto colon = message.find(": ");
  if (colon == std::string::npos || colon == 0) return "";
  const std::string head = message.substr(0, colon);
  if (head.find(' ') != std::string::npos) return "";
  return head;
}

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
      send_error(res, e.status, e.what(), e.field, e.code);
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

}  // namespace isocast::server
