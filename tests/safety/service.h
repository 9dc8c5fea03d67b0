// The service in-process on loopback (port 0: the server binds and reports
// its own port, no window for another process to take it), over a data
// folder, with JSON requests that always say Content-Type application/json.
#pragma once

#include <httplib.h>

#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/image_io.h"
#include "server/config.h"
#include "server/server.h"

namespace isocast::safety {

class TestService {
 public:
  // Serves `data` (phantoms off); `adjust` may change the configuration.
  explicit TestService(const std::filesystem::path& data,
                       const std::function<void(server::ServerConfig&)>& adjust = {});
  // POST /v1/volumes {"path": relative}; the id from the answer once GET
  // /v1/volumes/{id} says "ready" (bounded wait); "" (and a test failure)
  // when it does not.
  std::string load(const std::string& relative);
  httplib::Result post(const std::string& path, const nlohmann::json& body);
  nlohmann::json get_json(const std::string& path);
  // The body of a 200 answer ("" and a test failure otherwise).
  std::string get(const std::string& path);
  // Decode a PNG / depth EXR answer (through a file in the running test's
  // scratch folder).
  Image8 png(const std::string& body);
  std::vector<float> exr(const std::string& body, int* width, int* height);
  httplib::Client& client() { return *client_; }
  int port() const { return server_->port(); }

 private:
  std::unique_ptr<server::Server> server_;
  std::unique_ptr<httplib::Client> client_;
  std::filesystem::path save(const std::string& body, const std::string& name);
  int decoded_ = 0;
};

}  // namespace isocast::safety
