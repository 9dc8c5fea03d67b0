// The service's configuration: command-line options and/or a JSON file
// (server/README.md documents every key).
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace isocast::server {

// Credentials towards the Orthanc / DICOMweb source: a bearer token, or
// basic credentials (never from the command line: `ps` shows arguments).
struct SourceAuth {
  std::string token, user, password;
};

struct ServerConfig {
  std::string bind = "127.0.0.1";          // loopback unless told otherwise
  int port = 8080;                          // 0: any free port
  std::optional<std::filesystem::path> data;  // volumes only from here
  std::string token;                        // non-empty: bearer token required on /v1
  std::filesystem::path token_file;         // the token read from this file (load_token)
  std::string orthanc;                      // "http://host:port": the one Orthanc server to load from
  std::string dicomweb;                     // the one DICOMweb root (default: orthanc + "/dicom-web")
  SourceAuth source_auth;                   // source_token or source_user/source_password
  bool phantoms = true;                     // list the built-in phantoms
  std::int64_t render_cache_bytes = 512ll << 20;
  std::int64_t shell_cache_bytes = 256ll << 20;
  std::int64_t max_body_bytes = 1ll << 20;  // larger request bodies: 413
  int max_image = 4096;                     // width and height at most this
  int max_tissues = 8;
  int max_queue = 8;                        // pending renders past this: 503
  int render_workers = 1;                   // render jobs at once
  int render_threads = 0;                   // TBB threads per render (0: all)
  int http_threads = 8;
  double render_timeout_s = 60;             // a request waits this long, then 503
  double drain_timeout_s = 10;              // SIGTERM/SIGINT: in-flight requests get this long
  // The HTTP front (server/http_guard.h).
  double header_timeout_s = 10;             // a request's line and headers, from its first byte
  double body_timeout_s = 30;               // its body, after the headers
  double idle_timeout_s = 5;                // a kept-alive connection waits this long for a request
  double write_timeout_s = 30;              // to write one answer
  // At most 512: cpp-httplib 0.11.4 select()s, so sockets stay below FD_SETSIZE.
  int max_connections = 128;                // open connections; past this: 503 and close
  int max_connections_per_client = 16;      // open connections from one address
  // Origins (scheme://host:port) whose requests are accepted besides the
  // server's own; Host names accepted besides IP literals and localhost.
  std::vector<std::string> allowed_origins;
  std::vector<std::string> allowed_hosts;
  int load_workers = 2;                     // volume loads at once
  int max_volumes = 16;                     // loading or loaded at once; past it the least recently used is unloaded
  std::int64_t volume_cache_bytes = -1;     // volume_cache_mb: budget of the ready volumes (-1: half the RAM, 0: none)
  double load_timeout_s = 300;              // a load running longer ends failed, its thread replaced
  std::string node_name;                    // X-Isocast-Node on every answer ("": bind:port)
  // One line per answer (server/access_log.h): "-" stderr, "off" none, else
  // a file appended to (never inside the data folder).
  std::string access_log = "-";
  // Origins (scheme://host:port) allowed cross-origin (CORS, server/cors.h);
  // allowed_origins above is the older name of the same list.
  std::vector<std::string> cors_origins;
};

// Applies the keys of a JSON object over `config` (strict: unknown keys,
// wrong types and out-of-range values throw std::invalid_argument naming
// the key). `origin` names the file in messages.
void apply_config_json(const std::string& text, ServerConfig* config, const std::string& origin);
// Reads FILE.json and applies it; IoError when the file cannot be read.
void apply_config_file(const std::filesystem::path& file, ServerConfig* config);
// When config->token_file is set, reads the token from it (surrounding
// whitespace dropped); IoError when it cannot be read, std::invalid_argument
// when it is empty.
void load_token(ServerConfig* config);
// The source's credentials from $ISOCAST_SOURCE_TOKEN, $ISOCAST_SOURCE_USER
// and $ISOCAST_SOURCE_PASSWORD, over the file's source_* keys: a token and
// user given together, or a user without a password, is
// std::invalid_argument.
void load_source_auth(ServerConfig* config);
// Range checks of the whole configuration (std::invalid_argument).
void validate(const ServerConfig& config);

}  // namespace isocast::server
