// The service's answers and request parsing shared by every route
// (server/server.cpp and the routes_*.cpp files): JSON errors naming their
// field, strict body parsing, ETags.
#pragma once

#include <httplib.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

#include "core/geometry.h"
#include "server/lru_cache.h"

namespace isocast::server {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0);

// ---------------------------------------------------------------------------
// Errors: every refusal is {"error": message, "field": name or null}.

struct HttpError : std::runtime_error {
  HttpError(int s, const std::string& msg, std::string f = "", std::string c = "")
      : std::runtime_error(msg), status(s), field(std::move(f)), code(std::move(c)) {}
  int status;
  std::string field, code;  // code: a machine-readable reason ("render_unknown"), sent when set
};

// A superseded request is not a failure: answered 204 with X-Superseded.
struct SupersededAnswer {};

// Strings from the request (paths, keys) may be invalid UTF-8: replaced
// by U+FFFD rather than failing the answer.
void send_json(httplib::Response& res, const json& j, int status = 200);

void send_error(httplib::Response& res, int status, const std::string& msg, const std::string& field,
                const std::string& code = "");

// The field a parser named at the start of its message ("camera.fov_deg: ...").
std::string field_of(const std::string& message);

using Handler = std::function<void(const httplib::Request&, httplib::Response&)>;

// Turns exceptions into JSON errors: HttpError as given, invalid_argument a
// 400 naming its field, IoError a 422, anything else a 500.
Handler guarded(Handler h);

std::string lower(std::string s);

// The media type of a Content-Type value, lower case, parameters dropped.
std::string media_type(const std::string& content_type);

// A JSON route's body: application/json only (a charset parameter is fine),
// so a page elsewhere cannot post it as a cross-site "simple" request
// (text/plain, form types); nesting bounded before a tree is built
// (render/json_text.h); errors in the service's words.
json parse_body(const httplib::Request& req);

void only_keys(const json& j, const std::string& path, std::initializer_list<const char*> allowed);

std::string get_string(const json& j, const char* key, bool required);

double get_number(const json& j, const std::string& path);

json mat_json(const Mat4& m);

json cache_json(const CacheCounters& c);

std::string quote_etag(std::uint64_t h);

// True (and a 304 sent) when the client already holds this ETag.
bool not_modified(const httplib::Request& req, httplib::Response& res, const std::string& etag);

}  // namespace isocast::server
