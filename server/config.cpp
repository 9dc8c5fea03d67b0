#include "server/config.h"

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "io/error.h"
#include "render/json_text.h"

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

double seconds(const json& v, const std::string& origin, const std::string& key, int lo, int hi) {
  if (!v.is_number() || !(v.get<double>() > lo && v.get<double>() <= hi))
    fail(origin, key, "must be a number in (" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v.get<double>();
}

std::vector<std::string> texts(const json& v, const std::string& origin, const std::string& key) {
  if (!v.is_array()) fail(origin, key, "must be an array of strings");
  std::vector<std::string> out;
  for (const json& e : v) out.push_back(text(e, origin, key));
  return out;
}

}  // namespace

void apply_config_json(const std::string& input, ServerConfig* c, const std::string& origin) {
  const json j = parse_json(input, origin);
  if (!j.is_object()) throw std::invalid_argument(origin + ": must be a JSON object");
  constexpr std::int64_t kTiB = 1ll << 40;
  for (const auto& [key, v] : j.items()) {
    if (key == "bind") c->bind = text(v, origin, key);
    else if (key == "port") c->port = static_cast<int>(integer(v, origin, key, 0, 65535));
    else if (key == "data") c->data = std::filesystem::path(text(v, origin, key));
    else if (key == "token") c->token = text(v, origin, key);
    else if (key == "token_file") c->token_file = text(v, origin, key);
    else if (key == "orthanc") c->orthanc = text(v, origin, key);
    else if (key == "dicomweb") c->dicomweb = text(v, origin, key);
    else if (key == "node_name") c->node_name = text(v, origin, key);
    else if (key == "access_log") c->access_log = text(v, origin, key);
    else if (key == "cors_origins") c->cors_origins = texts(v, origin, key);
    else if (key == "source_token") c->source_auth.token = text(v, origin, key);
    else if (key == "source_user") c->source_auth.user = text(v, origin, key);
    else if (key == "source_password") c->source_auth.password = text(v, origin, key);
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
    else if (key == "render_timeout_s") c->render_timeout_s = seconds(v, origin, key, 0, 3600);
    else if (key == "drain_timeout_s") {
      if (!v.is_number() || !(v.get<double>() >= 0 && v.get<double>() <= 3600))
        fail(origin, key, "must be a number in [0, 3600]");
      c->drain_timeout_s = v.get<double>();
    } else if (key == "header_timeout_s") c->header_timeout_s = seconds(v, origin, key, 0, 3600);
    else if (key == "body_timeout_s") c->body_timeout_s = seconds(v, origin, key, 0, 3600);
    else if (key == "idle_timeout_s") c->idle_timeout_s = seconds(v, origin, key, 0, 3600);
    else if (key == "write_timeout_s") c->write_timeout_s = seconds(v, origin, key, 0, 3600);
    else if (key == "max_connections") c->max_connections = static_cast<int>(integer(v, origin, key, 1, 512));
    else if (key == "max_connections_per_client")
      c->max_connections_per_client = static_cast<int>(integer(v, origin, key, 1, 512));
    else if (key == "allowed_origins") c->allowed_origins = texts(v, origin, key);
    else if (key == "allowed_hosts") c->allowed_hosts = texts(v, origin, key);
    else if (key == "load_workers") c->load_workers = static_cast<int>(integer(v, origin, key, 1, 64));
    else if (key == "max_volumes") c->max_volumes = static_cast<int>(integer(v, origin, key, 1, 4096));
    else if (key == "volume_cache_mb") c->volume_cache_bytes = integer(v, origin, key, 0, kTiB >> 20) << 20;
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

void load_token(ServerConfig* config) {
  if (config->token_file.empty()) return;
  std::ifstream in(config->token_file, std::ios::binary);
  if (!in) throw IoError(config->token_file.string(), "cannot open the token file");
  std::ostringstream s;
  s << in.rdbuf();
  std::string token = s.str();
  const auto b = token.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) throw std::invalid_argument("token_file: " + config->token_file.string() + " is empty");
  token = token.substr(b, token.find_last_not_of(" \t\r\n") - b + 1);
  config->token = token;
}

void load_source_auth(ServerConfig* config) {
  SourceAuth& a = config->source_auth;
  if (const char* t = std::getenv("ISOCAST_SOURCE_TOKEN"); t && *t) {
    a = SourceAuth{};
    a.token = t;
  }
  if (const char* u = std::getenv("ISOCAST_SOURCE_USER"); u && *u) {
    a.token.clear();
    a.user = u;
    const char* p = std::getenv("ISOCAST_SOURCE_PASSWORD");
    a.password = p ? p : "";
  }
  if (!a.token.empty() && !a.user.empty())
    throw std::invalid_argument("source_token: give a token or source_user and source_password, not both");
  if (!a.user.empty() && a.password.empty())
    throw std::invalid_argument("source_password: required with source_user");
  if (a.user.find(':') != std::string::npos) throw std::invalid_argument("source_user: must not contain ':'");
}

void validate(const ServerConfig& c) {
  if (c.port < 0 || c.port > 65535) throw std::invalid_argument("port: must be in [0, 65535]");
  if (c.bind.empty()) throw std::invalid_argument("bind: must not be empty");
  if (c.max_image < 1 || c.max_image > 4096) throw std::invalid_argument("max_image: must be in [1, 4096]");
  if (!c.orthanc.empty() && c.orthanc.rfind("http://", 0) != 0 && c.orthanc.rfind("https://", 0) != 0)
    throw std::invalid_argument("orthanc: must be an http:// or https:// URL");
  if (!c.dicomweb.empty() && c.dicomweb.rfind("http://", 0) != 0 && c.dicomweb.rfind("https://", 0) != 0)
    throw std::invalid_argument("dicomweb: must be an http:// or https:// URL");
  for (const double t : {c.header_timeout_s, c.body_timeout_s, c.idle_timeout_s, c.write_timeout_s})
    if (!(t > 0 && t <= 3600)) throw std::invalid_argument("header/body/idle/write_timeout_s: must be in (0, 3600]");
  if (c.max_connections < 1 || c.max_connections > 512)
    throw std::invalid_argument("max_connections: must be in [1, 512]");
  if (c.max_connections_per_client < 1 || c.max_connections_per_client > 512)
    throw std::invalid_argument("max_connections_per_client: must be in [1, 512]");
  if (c.http_threads < 1) throw std::invalid_argument("http_threads: must be at least 1");
  for (const std::string& o : c.allowed_origins)
    if (o.rfind("http://", 0) != 0 && o.rfind("https://", 0) != 0)
      throw std::invalid_argument("allowed_origins: " + o + " is not an http:// or https:// origin");
  for (const std::string& o : c.cors_origins)
    if ((o.rfind("http://", 0) != 0 && o.rfind("https://", 0) != 0) || o.find_first_of("/", o.find("//") + 2) != std::string::npos)
      throw std::invalid_argument("cors_origins: " + o + " is not an origin (http:// or https://, host and port, no path)");
  if (c.access_log.empty()) throw std::invalid_argument("access_log: must be \"-\" (stderr), \"off\" or a file");
  if (c.data && c.access_log != "-" && c.access_log != "off") {
    // The data folder is never written: the log may not lie beneath it.
    std::error_code e1, e2;
    const auto root = std::filesystem::weakly_canonical(*c.data, e1);
    const auto file = std::filesystem::weakly_canonical(c.access_log, e2);
    if (!e1 && !e2 && std::mismatch(root.begin(), root.end(), file.begin(), file.end()).first == root.end())
      throw std::invalid_argument("access_log: " + c.access_log + " lies inside the data folder, which is never written");
  }
  if (c.token.find_first_of(" \t\r\n") != std::string::npos)
    throw std::invalid_argument("token: must not contain white space");
  if (c.node_name.size() > 64 || std::any_of(c.node_name.begin(), c.node_name.end(), [](char ch) {
        return ch < 0x21 || ch > 0x7e;
      }))
    throw std::invalid_argument("node_name: at most 64 printable ASCII characters without spaces");
  if (c.data && !std::filesystem::is_directory(*c.data))
    throw IoError(c.data->string(), "the data folder does not exist or is not a folder");
}

}  // namespace isocast::server
