// GET /v1/openapi.json against the route table: the same (method, path)
// pairs, each path parameter's pattern the route's, every $ref resolving.
#include <gtest/gtest.h>
#include <httplib.h>

#include <functional>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <utility>

#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;

// "#/components/parameters/render" -> that node, or nullptr.
const json* resolve(const json& doc, const std::string& ref) {
  if (ref.rfind("#/", 0) != 0) return nullptr;
  const json* node = &doc;
  std::size_t at = 2;
  while (at <= ref.size()) {
    std::size_t next = ref.find('/', at);
    if (next == std::string::npos) next = ref.size();
    const std::string key = ref.substr(at, next - at);
    if (!node->is_object() || !node->contains(key)) return nullptr;
    node = &(*node)[key];
    at = next + 1;
  }
  return node;
}

TEST(OpenApi, DocumentsEveryRouteAndNothingElse) {
  ServerConfig c = test_config();
  c.phantoms = false;
  Running run(c);
  auto r = run.client->Get("/v1/openapi.json");
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Type"), "application/json");
  const json doc = json::parse(r->body);
  EXPECT_EQ(doc["openapi"], "3.0.3");
  // Every $ref resolves.
  std::function<void(const json&)> refs = [&](const json& n) {
    if (n.is_object()) {
      if (n.contains("$ref")) {
        EXPECT_NE(resolve(doc, n["$ref"].get<std::string>()), nullptr) << n["$ref"];
      }
      for (const auto& item : n.items()) refs(item.value());
    } else if (n.is_array()) {
      for (const json& x : n) refs(x);
    }
  };
  refs(doc);
  // The document's (method, path) as the route patterns they stand for.
  std::set<std::pair<std::string, std::string>> documented;
  for (const auto& [path, item] : doc["paths"].items()) {
    for (const auto& [method, op] : item.items()) {
      std::string upper = method;
      for (char& ch : upper) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
      std::string pattern;
      for (std::size_t i = 0; i < path.size();) {
        if (path[i] != '{') {
          pattern += path[i++];
          continue;
        }
        const std::size_t close = path.find('}', i);
        ASSERT_NE(close, std::string::npos) << path;
        const std::string name = path.substr(i + 1, close - i - 1);
        std::string regex;
        for (const json& p : op.value("parameters", json::array())) {
          const json* param = p.contains("$ref") ? resolve(doc, p["$ref"]) : &p;
          ASSERT_NE(param, nullptr);
          if ((*param)["in"] == "path" && (*param)["name"] == name) regex = (*param)["schema"]["pattern"];
        }
        EXPECT_FALSE(regex.empty()) << method << " " << path << ": no pattern for {" << name << "}";
        pattern += "(" + regex + ")";
        i = close + 1;
      }
      documented.emplace(upper, pattern);
      EXPECT_TRUE(op.contains("responses")) << method << " " << path;
    }
  }
  std::set<std::pair<std::string, std::string>> routed;
  for (const auto& mp : run.server.api_routes()) routed.insert(mp);
  EXPECT_EQ(documented, routed);
  EXPECT_GE(routed.size(), 18u);
}

}  // namespace
}  // namespace isocast::server
