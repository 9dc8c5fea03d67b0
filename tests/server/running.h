// The service in-process for the tests: a running Server on 127.0.0.1 (any
// free port) and an httplib client for it.
#pragma once

#include <gtest/gtest.h>
#include <httplib.h>

#include <chrono>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "server/config.h"
#include "server/server.h"

namespace isocast::server {

// A running server plus a client for it.
struct Running {
  explicit Running(ServerConfig c) : server(std::move(c)) {
    server.start();
    client = std::make_unique<httplib::Client>("127.0.0.1", server.port());
    client->set_read_timeout(120, 0);
  }
  // Polls the volume until it is ready (bounded: 180 s, for the sanitizer
  // builds, where a real series loads many times slower).
  nlohmann::json wait_ready(const std::string& id) {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(180);
    while (std::chrono::steady_clock::now() < deadline) {
      auto r = client->Get("/v1/volumes/" + id);
      if (!r) break;
      nlohmann::json j = nlohmann::json::parse(r->body);
      if (j["status"] != "loading" && j["status"] != "unloaded") return j;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    ADD_FAILURE() << "volume " << id << " never loaded";
    return {};
  }
  nlohmann::json metrics() { return nlohmann::json::parse(client->Get("/v1/metrics")->body); }
  httplib::Result post(const std::string& path, const nlohmann::json& body, const httplib::Headers& h = {}) {
    return client->Post(path.c_str(), h, body.dump(), "application/json");
  }
  Server server;
  std::unique_ptr<httplib::Client> client;
};

inline ServerConfig test_config() {
  ServerConfig c;
  c.port = 0;
  c.max_body_bytes = 64 * 1024;
  // No access log on stderr: a failure's message stays readable among the
  // output (front_test checks the log with a file of its own).
  c.access_log = "off";
  return c;
}

// A suite sharing one running server (default configuration, phantoms
// listed) with the cone phantom loaded.
class PhantomServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    running = new Running(test_config());
    running->wait_ready("cone");
  }
  static void TearDownTestSuite() {
    delete running;
    running = nullptr;
  }
  static inline Running* running = nullptr;
};

}  // namespace isocast::server
