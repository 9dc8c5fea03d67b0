// `isocast serve`: JSON over HTTP (cpp-httplib), versioned under /v1, plus
// the web viewer at /. Rendering runs on its own worker pool; shells and
// renders are cached by content within a memory budget (server/README.md).
#pragma once

#include <cstdint>

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "server/config.h"

namespace isocast::server {

class Server {
 public:
  // Validates the configuration (std::invalid_argument / IoError).
  explicit Server(ServerConfig config);
  ~Server();  // stops serving and finishes running renders
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // Binds config.bind:config.port (0: any free port), then serves on a
  // background thread; returns once listening. Throws std::runtime_error
  // when the address cannot be bound.
  void start();
  // Stops listening and waits for the serving thread.
  void stop();
  // Graceful stop (SIGTERM): stops accepting connections and refuses new
  // requests on open ones (503, Connection: close), lets the requests in
  // flight answer for at most timeout_s seconds, then drops pending renders
  // (their requests, and those still waiting, answered 503) and stops.
  // Returns how many requests were in flight when it began.
  int drain(double timeout_s);
  // For tests: occupies every render worker until the returned handle is
  // released (jobs queue up meanwhile). Returns once all are held.
  std::shared_ptr<void> hold_render_workers();
  // The (method, pattern) of every /v1 route (patterns as httplib matches
  // them), for the OpenAPI document's test.
  std::vector<std::pair<std::string, std::string>> api_routes() const;
  bool running() const;
  int port() const;
  // Connections the HTTP front holds now, and connection threads not yet
  // ended (a test's or harness's wait for quiet).
  std::int64_t open_connections() const;
  // The viewer's address, e.g. "http://127.0.0.1:8080/".
  std::string url() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace isocast::server
