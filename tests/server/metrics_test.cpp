// GET /metrics: the /v1/metrics counters in Prometheus's text format, and
// per-route latency histograms; behind the token like /v1.
#include <gtest/gtest.h>
#include <httplib.h>

#include <chrono>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;

// "name{labels} value" lines of the text format, by "name{labels}".
std::map<std::string, double> samples(const std::string& text) {
  std::map<std::string, double> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    const auto space = line.rfind(' ');
    out[line.substr(0, space)] = std::stod(line.substr(space + 1));
  }
  return out;
}

TEST(Prometheus, CountersAndPerRouteHistogramsBehindTheToken) {
  ServerConfig c = test_config();
  c.token = "s3cret";
  Running run(c);
  const httplib::Headers auth{{"Authorization", "Bearer s3cret"}};
  EXPECT_EQ(run.client->Get("/metrics")->status, 401);
  // Authorised polls until the cone is ready (at least 3 GETs of its route).
  int gets = 0;
  for (; gets < 600; ++gets) {
    auto v = run.client->Get("/v1/volumes/cone", auth);
    ASSERT_EQ(v->status, 200);
    if (gets >= 2 && json::parse(v->body)["status"] == "ready") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const json scene{{"volume", "cone"}, {"width", 16}, {"height", 16}};
  for (int i = 0; i < 2; ++i) ASSERT_EQ(run.post("/v1/renders", scene, auth)->status, 200);
  // A render's answer can leave before the queue counts it completed: the
  // Prometheus text, read between two JSON reads, lies between them.
  const json m = json::parse(run.client->Get("/v1/metrics", auth)->body);
  auto r = run.client->Get("/metrics", auth);
  const json m2 = json::parse(run.client->Get("/v1/metrics", auth)->body);
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Type"), "text/plain; version=0.0.4");
  const auto s = samples(r->body);
  EXPECT_EQ(s.at("isocast_renders_total"), m["renders_total"].get<double>());
  EXPECT_GE(s.at("isocast_queue_completed"), m["queue"]["completed"].get<double>());
  EXPECT_LE(s.at("isocast_queue_completed"), m2["queue"]["completed"].get<double>());
  EXPECT_EQ(s.at("isocast_draining"), 0);
  EXPECT_NE(r->body.find("# TYPE isocast_renders_total counter"), std::string::npos);
  // The renders route: 2 samples, cumulative buckets up to +Inf.
  const std::string route = "isocast_request_duration_seconds";
  EXPECT_EQ(s.at(route + "_count{route=\"/v1/renders\"}"), 2);
  EXPECT_EQ(s.at(route + "_bucket{route=\"/v1/renders\",le=\"+Inf\"}"), 2);
  double last = 0;
  for (const char* le : {"0.001", "0.0025", "0.005", "0.01", "0.025", "0.05", "0.1", "0.25", "0.5", "1", "2.5", "5", "10", "30"}) {
    const double n = s.at(route + "_bucket{route=\"/v1/renders\",le=\"" + std::string(le) + "\"}");
    EXPECT_GE(n, last) << le;
    last = n;
  }
  EXPECT_GT(s.at(route + "_sum{route=\"/v1/renders\"}"), 0);
  // The volume route's pattern, its backslash escaped; 3 authorised GETs at least.
  EXPECT_GE(s.at(route + "_count{route=\"/v1/volumes/([A-Za-z0-9_.\\\\-]+)\"}"), 3);
}

}  // namespace
}  // namespace isocast::server
