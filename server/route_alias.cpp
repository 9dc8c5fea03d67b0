#include "server/route_alias.h"

#include <algorithm>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "render/json_text.h"

namespace isocast::server {
namespace {

// A pointer to the front's string, not a std::string: a thread_local with a
// destructor registers a thread-exit handler, freed only as the detached
// connection thread exits, after its client has its answer (fuzz_http's
// leak check once caught a thread in between and reported the handler).
thread_local const std::string* t_path_volume = nullptr;
const std::string kNoVolume;

// The volume id as GET /v1/volumes/{id} matches it (server.cpp's route).
bool volume_id_char(char c) {
  return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '.' ||
         c == '-';
}

}  // namespace

RouteRewrite rewrite_volume_route(const std::string& method, const std::string& target, const std::string& body) {
  RouteRewrite r;
  r.target = target;
  static const std::string prefix = "/v1/volumes/";
  if (target.compare(0, prefix.size(), prefix) != 0) return r;
  const std::size_t q = target.find('?');
  const std::string path = target.substr(0, q), query = q == std::string::npos ? "" : target.substr(q);
  const std::size_t vid_end = std::min(path.find('/', prefix.size()), path.size());
  const std::string vid = path.substr(prefix.size(), vid_end - prefix.size());
  if (vid.empty() || vid == "." || vid == ".." ||
      !std::all_of(vid.begin(), vid.end(), volume_id_char))
    return r;  // not an id: left to answer 404
  const std::string rest = path.substr(vid_end);  // "/renders", "/renders/{rid}/composite", ...
  if (rest.empty()) {
    // GET /v1/volumes/{vid} is routed as it is; POST is the load of a
    // source that gives {vid}.
    if (method != "POST") return r;
    r.rewritten = true;
    r.volume = vid;
    r.target = "/v1/volumes" + query;
    return r;
  }
  bool body_names_volume = false;
  if (rest == "/renders" || rest == "/shells" || rest == "/projections") body_names_volume = true;
  else if (rest.compare(0, 9, "/renders/") != 0 || rest.size() == 9) return r;  // unknown: 404
  r.rewritten = true;
  r.volume = vid;
  r.target = "/v1" + rest + query;
  if (!body_names_volume || method != "POST") return r;
  // The body's "volume": checked, or inserted. Not a JSON object: handed on
  // unchanged, for the handler's own refusal (415, 400 naming "body").
  nlohmann::json j;
  try {
    j = parse_json(body, "body");
  } catch (const std::invalid_argument&) {
    return r;
  }
  if (!j.is_object()) return r;
  const auto it = j.find("volume");
  if (it == j.end()) {
    j["volume"] = vid;
    r.body = j.dump();
    r.body_changed = true;
  } else if (!it->is_string() || it->get<std::string>() != vid) {
    r.status = 400;
    r.field = "volume";
    r.error = "volume: the body names " + (it->is_string() ? "\"" + it->get<std::string>().substr(0, 80) + "\"" : std::string("a ") + it->type_name()) +
              ", the path /v1/volumes/" + vid + "/...; they must agree (or leave \"volume\" out of the body)";
  }
  return r;
}

const std::string& path_volume() { return t_path_volume ? *t_path_volume : kNoVolume; }
void set_path_volume(const std::string& volume) { t_path_volume = volume.empty() ? nullptr : &volume; }

bool path_volume_allows(const std::string& volume) { return !t_path_volume || *t_path_volume == volume; }

}  // namespace isocast::server
