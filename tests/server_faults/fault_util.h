// Helpers of the load and fault tests: the service in-process or as an
// `isocast serve` child process, HTTP clients on loopback, raw sockets that
// hang up, folder snapshots, and bounded waits.
#pragma once

#include <httplib.h>
#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "server/server.h"

namespace isocast::faults {

using nlohmann::json;
namespace fs = std::filesystem;

// A client for 127.0.0.1:port with bounded connect/read/write timeouts.
std::unique_ptr<httplib::Client> make_client(int port, int read_timeout_s = 120);

// POST of a JSON body.
httplib::Result post_json(httplib::Client& client, const std::string& path, const json& body,
                          const httplib::Headers& headers = {});

// GET /v1/metrics (a null json when the server does not answer).
json metrics(int port);
// A counter of /v1/metrics, e.g. counter(m, "queue", "pending"); -1 when
// the key is missing.
std::int64_t counter(const json& m, const std::string& group, const std::string& key);
std::int64_t counter(const json& m, const std::string& key);

// A started in-process service on a free loopback port serving the files of
// `data` only (no phantoms, one render thread; `tweak`, when given, changes
// the configuration further). Delete it to stop it.
server::Server* start_data_server(const fs::path& data,
                                  const std::function<void(server::ServerConfig&)>& tweak = {});

// Polls `done` every 5 ms until it holds or `seconds` pass.
bool wait_until(const std::function<bool()>& done, double seconds);

// Polls GET /v1/volumes/{id} until its status is neither "unloaded" nor
// "loading"; returns the last answer (null on timeout).
json wait_loaded(int port, const std::string& id, double seconds);

// Connects to 127.0.0.1:port, sends a complete HTTP/1.1 POST of `body` to
// `path` and returns the socket (still open; -1 on failure). close() it to
// hang up without reading the answer.
int send_request(int port, const std::string& path, const std::string& body);
// True when a TCP connection to 127.0.0.1:port is refused (nobody listens).
bool connection_refused(int port);

// Every file and folder under `dir` with its size and modification time.
struct FileState {
  std::uintmax_t size = 0;
  fs::file_time_type mtime;
  bool operator==(const FileState&) const = default;
};
using Snapshot = std::map<std::string, FileState>;
Snapshot snapshot(const fs::path& dir);

// Width and height from a PNG's IHDR chunk; {-1, -1} when `bytes` is not a PNG.
std::pair<int, int> png_size(const std::string& bytes);

// A child process with its stdout on a pipe. The destructor kills
// (SIGKILL) and reaps it if it is still running.
class Child {
 public:
  // Starts `exe` with `args` in folder `cwd`, with `env` added to this
  // process's environment ("NAME=value" entries). Throws on failure.
  Child(const fs::path& exe, const std::vector<std::string>& args, const fs::path& cwd,
        const std::vector<std::string>& env = {});
  ~Child();
  Child(const Child&) = delete;
  Child& operator=(const Child&) = delete;

  pid_t pid() const { return pid_; }
  // The next line of stdout (without '\n'); false at end of output or
  // after `seconds`.
  bool read_line(std::string* line, double seconds);
  // Sends `sig` to the child.
  void signal(int sig) const;
  // Waits at most `seconds` for the child to exit; true (with its wait
  // status) when it did.
  bool wait_exit(double seconds, int* status);

 private:
  pid_t pid_ = -1;
  int out_ = -1;
  std::string buffer_;
  bool reaped_ = false;
};

}  // namespace isocast::faults
