#include "server/config.h"

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "io/error.h"

namespace isocast::server {
namespace {

using nlohmann::json;

[[noreturn]] void fail(const std::string& origin, const std::string& key, const std::string& what) {
  throw std::invalid_argument(origin + ": " + key + ": " + what);
}

std::int64_t integer(const json& v, const std::string& origin, const std::string& key,
                     std::int64_t lo, std::int64_t hi) {
  if (!v.is_number_integer()) fail(origin, key, "must be an integer");
  const auto x = v.get<std::int64_t>();
  if (x < lo || x > hi)
    fail(origin, key, "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return x;
}

std::string text(const json& v, const std::string& origin, const std::string& key) {
  if (!v.is_string()) fail(origin, key, "must be a string");
  return v.get<std::string>();
}

}  // namespace

void apply_config_json(const std::string& input, ServerConfig* c, const std::string& origin) {
  json j;
  try {
    j = json::parse(input);
  } catch (const json::parse_error& e) {
    throw std::invalid_argument(origin + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) throw std::invalid_argument(origin + ": must be a JSON object");
  constexpr std::int64_t kTiB = 1ll << 40;
  for (const auto& [key, v] : j.items()) {
    if (key == "bind") c->bind = text(v, origin, key);
    else if (key == "port") c->port = static_cast<int>(integer(v, origin, key, 0, 65535));
    else if (key == "data") c->data = std::filesystem::path(text(v, origin, key));
    else if (key == "token") c->token = text(v, origin, key);
    else if (key == "orthanc") c->orthanc = text(v, origin, key);
    else if (key == "dicomweb") c->dicomweb = text(v, origin, key);
    else if (key == "phantoms") {
      if (!v.is_boolean()) fail(origin, key, "must be true or false");
      c->phantoms = v.get<bool>();
    } else if (key == "render_cache_mb") c->render_cache_bytes = integer(v, origin, key, 0, kTiB >> 20) << 20;
    else if (key == "shell_cache_mb") c->shell_cache_bytes = integer(v, origin, key, 0, kTiB >> 20) << 20;
    else if (key == "max_body_bytes") c->max_body_bytes = integer(v, origin, key, 1, kTiB);
    else if (key == "max_image") c->max_image = static_cast<int>(integer(v, origin, key, 1, 4096));
    else if (key == "max_tissues") c->max_tissues = static_cast<int>(integer(v, origin, key, 1, 64));
    else if (key == "max_queue") c->max_queue = static_cast<int>(integer(v, origin, key, 1, 4096));
    else if (key == "render_workers") c->render_workers = static_cast<int>(integer(v, origin, key, 1, 64));
    else if (key == "render_threads") c->render_threads = static_cast<int>(integer(v, origin, key, 0, 1024));
    else if (key == "http_threads") c->http_threads = static_cast<int>(integer(v, origin, key, 1, 1024));
    else if (key == "render_timeout_s") {
      if (!v.is_number() || !(v.get<double>() > 0 && v.get<double>() <= 3600))
        fail(origin, key, "must be a number in (0, 3600]");
      c->render_timeout_s = v.get<double>();
    } else if (key == "drain_timeout_s") {
      if (!v.is_number() || !(v.get<double>() >= 0 && v.get<double>() <= 3600))
        fail(origin, key, "must be a number in [0, 3600]");
      c->drain_timeout_s = v.get<double>();
    } else if (key == "load_workers") c->load_workers = static_cast<int>(integer(v, origin, key, 1, 64));
    else if (key == "load_timeout_s") {
      if (!v.is_number() || !(v.get<double>() > 0 && v.get<double>() <= 86400))
        fail(origin, key, "must be a number in (0, 86400]");
      c->load_timeout_s = v.get<double>();
    } else fail(origin, key, "unknown key");
  }
}

void apply_config_file(const std::filesystem::path& file, ServerConfig* config) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw IoError(file.string(), "cannot open the configuration file");
  std::ostringstream s;
  s << in.rdbuf();
  apply_config_json(s.str(), config, file.string());
}

void validate(const ServerConfig& c) {
  if (c.port < 0 || c.port > 65535) throw std::invalid_argument("port: must be in [0, 65535]");
  if (c.bind.empty()) throw std::invalid_argument("bind: must not be empty");
  if (c.max_image < 1 || c.max_image > 4096) throw std::invalid_argument("max_image: must be in [1, 4096]");
  if (!c.orthanc.empty() && c.orthanc.rfind("http://", 0) != 0 && c.orthanc.rfind("https://", 0) != 0)
    throw std::invalid_argument("orthanc: must be an http:// or https:// URL");
  if (!c.dicomweb.empty() && c.dicomweb.rfind("http://", 0) != 0 && c.dicomweb.rfind("https://", 0) != 0)
    throw std::invalid_argument("dicomweb: must be an http:// or https:// URL");
  if (c.data && !std::filesystem::is_directory(*c.data))
    throw IoError(c.data->string(), "the data folder does not exist or is not a folder");
}

}  // namespace isocast::server
