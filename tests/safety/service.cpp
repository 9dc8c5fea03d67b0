#include "tests/safety/service.h"

#include <gtest/gtest.h>

#include <chrono>
#include <fstream>
#include <thread>

#include "tests/common/testing.h"

namespace isocast::safety {

using nlohmann::json;

TestService::TestService(const std::filesystem::path& data,
                         const std::function<void(server::ServerConfig&)>& adjust) {
  server::ServerConfig c;
  c.port = 0;
  c.access_log = "off";  // quiet output: a failure stays readable
  c.phantoms = false;
  c.data = data;
  if (adjust) adjust(c);
  server_ = std::make_unique<server::Server>(c);
  server_->start();
  client_ = std::make_unique<httplib::Client>("127.0.0.1", server_->port());
  client_->set_read_timeout(120, 0);
}

httplib::Result TestService::post(const std::string& path, const json& body) {
  return client_->Post(path.c_str(), body.dump(), "application/json");
}

json TestService::get_json(const std::string& path) {
  const auto r = client_->Get(path.c_str());
  if (!r) {
    ADD_FAILURE() << "GET " << path << ": no answer";
    return {};
  }
  json j = json::parse(r->body, nullptr, false);
  if (j.is_discarded()) ADD_FAILURE() << "GET " << path << ": " << r->status << " " << r->body;
  return j;
}

std::string TestService::load(const std::string& relative) {
  const auto r = post("/v1/volumes", {{"path", relative}});
  if (!r || (r->status != 200 && r->status != 202)) {
    ADD_FAILURE() << "POST /v1/volumes " << relative << ": " << (r ? r->body : "no answer");
    return "";
  }
  const std::string id = json::parse(r->body).at("id");
  for (int i = 0; i < 1200; ++i) {
    const json v = get_json("/v1/volumes/" + id);
    if (v.value("status", "") == "ready") return id;
    if (v.value("status", "") == "failed") {
      ADD_FAILURE() << relative << " failed to load: " << v.dump();
      return "";
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(25));
  }
  ADD_FAILURE() << relative << " never loaded";
  return "";
}

std::string TestService::get(const std::string& path) {
  const auto r = client_->Get(path.c_str());
  if (!r || r->status != 200) {
    ADD_FAILURE() << "GET " << path << ": " << (r ? std::to_string(r->status) + " " + r->body : "no answer");
    return "";
  }
  return r->body;
}

std::filesystem::path TestService::save(const std::string& body, const std::string& name) {
  const auto path = testing::scratch_dir("answer-" + std::to_string(decoded_++)) / name;
  std::ofstream(path, std::ios::binary) << body;
  return path;
}

Image8 TestService::png(const std::string& body) { return read_png(save(body, "answer.png")); }

std::vector<float> TestService::exr(const std::string& body, int* width, int* height) {
  return read_depth_exr(save(body, "answer.exr"), width, height);
}

}  // namespace isocast::safety
