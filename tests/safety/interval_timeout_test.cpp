// Through the service: an interval tissue (iso_high, Bosma 2000 ch. 8.3)
// rendered, its first crossing where the field enters the interval, and
// its re-composites (colour, opacity, a cut plane that needs re-casting)
// byte for byte the fresh render of the changed scene; and the
// render_timeout_s path (503, counted, the service still answering).
#include <gtest/gtest.h>

#include <cmath>
#include <thread>
#include <nlohmann/json.hpp>

#include "io/load.h"
#include "tests/common/testing.h"
#include "tests/safety/laterality.h"
#include "tests/safety/service.h"

namespace isocast::safety {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

// The laterality phantom on an axial 2 mm grid centred on the origin: each
// ball is 1000 HU inside, with a linear ramp 3 mm wide across its surface
// (500 at radius 7 mm), so the interval [300, 700] is the ramp's middle.
void write_markers(const fs::path& file) {
  const std::int64_t n = 48;
  const double h = 2, o = -h * (n - 1) / 2;
  save_volume(laterality_volume({n, n, n}, Mat4::from_columns({h, 0, 0}, {0, h, 0}, {0, 0, h}, {o, o, o})), file);
}

json camera_json() {
  return {{"projection", "perspective"}, {"position", {90, -160, 70}}, {"look_at", {8, 0, 8}},
          {"up", {0, 0, 1}}, {"fov_deg", 30}};
}

json interval_scene(const std::string& volume) {
  return {{"volume", volume},
          {"width", 64},
          {"height", 56},
          {"layers", 3},
          {"camera", camera_json()},
          {"tissues",
           {{{"iso", 300}, {"iso_high", 700}, {"color", {0.9, 0.7, 0.5}}, {"opacity", 0.5}},
            {{"iso", 900}, {"color", {0.3, 0.5, 1.0}}}}}};
}

class IntervalTissue : public ::testing::Test {
 protected:
  void SetUp() override {
    data_ = testing::scratch_dir("data");
    write_markers(data_ / "markers.nii.gz");
    service_ = std::make_unique<TestService>(data_);
    id_ = service_->load("markers.nii.gz");
    ASSERT_FALSE(id_.empty());
  }
  // POSTs a render; its PNG body and render id.
  std::pair<std::string, std::string> render(const json& scene) {
    const auto r = service_->post("/v1/renders", scene);
    if (!r || r->status != 200) {
      ADD_FAILURE() << (r ? r->body : "no answer");
      return {};
    }
    return {r->body, r->get_header_value("X-Render-Id")};
  }
  fs::path data_;
  std::unique_ptr<TestService> service_;
  std::string id_;
};

// The interval's first crossing from outside is where F rises through its
// lower end, 300: the same depth as a plain iso-300 tissue, to within the
// renderers' epsilon on either side.
TEST_F(IntervalTissue, FirstCrossingIsWhereTheFieldEntersTheInterval) {
  json interval = interval_scene(id_), plain = interval;
  interval["tissues"] = {{{"iso", 300}, {"iso_high", 700}}};
  plain["tissues"] = {{{"iso", 300}}};
  for (json* s : {&interval, &plain}) (*s)["accuracy"] = {{"epsilon_mm", 0.001}};
  const auto a = render(interval), b = render(plain);
  int w = 0, h = 0;
  const std::vector<float> da = service_->exr(service_->get("/v1/renders/" + a.second + "/depth.exr"), &w, &h);
  const std::vector<float> db = service_->exr(service_->get("/v1/renders/" + b.second + "/depth.exr"), &w, &h);
  ASSERT_EQ(da.size(), db.size());
  int hits = 0;
  for (std::size_t p = 0; p < da.size(); ++p) {
    if (!std::isfinite(db[p])) {
      EXPECT_FALSE(std::isfinite(da[p])) << p;
      continue;
    }
    ++hits;
    EXPECT_NEAR(da[p], db[p], 2 * 0.001 + 1e-5 * db[p]) << p;
  }
  EXPECT_GT(hits, 150);  // three balls of radius ~7.6 mm in view
  // The interval has more crossings than its lower iso alone: leaving
  // [300, 700] at 700 inside each ball. The metadata counts kept hits.
  const json ma = service_->get_json("/v1/renders/" + a.second), mb = service_->get_json("/v1/renders/" + b.second);
  EXPECT_GT(ma["stats"]["hits"].get<std::int64_t>(), mb["stats"]["hits"].get<std::int64_t>() + hits / 2)
      << ma.dump() << " vs " << mb.dump();
}

// Each re-composite of the interval scene equals, byte for byte, the fresh
// render of the scene with the same changes.
TEST_F(IntervalTissue, RecompositesEqualFreshRenders) {
  const json scene = interval_scene(id_);
  const auto first = render(scene);
  ASSERT_FALSE(first.second.empty());
  const json plane = {{"point", {30, 0, 0}}, {"normal", {1, 0, 0}}, {"face", "flat"}};
  const std::vector<std::pair<std::string, json>> changes = {
      {"colour and opacity", {{"tissues", {{{"color", {0.2, 0.9, 0.3}}, {"opacity", 0.8}}}}}},
      {"hidden interval", {{"tissues", {{{"visible", false}}}}}},
      {"cut plane through the left marker", {{"cut_planes", {plane}}}},
  };
  for (const auto& [what, change] : changes) {
    SCOPED_TRACE(what);
    const auto c = service_->post("/v1/renders/" + first.second + "/composite", change);
    ASSERT_TRUE(c && c->status == 200) << (c ? c->body : "no answer");
    json fresh = scene;
    if (change.contains("tissues"))
      for (const auto& [k, v] : change["tissues"][0].items()) fresh["tissues"][0][k] = v;
    if (change.contains("cut_planes")) fresh["cut_planes"] = change["cut_planes"];
    const auto f = render(fresh);
    EXPECT_EQ(c->body, f.first) << "composite of " << what << " differs from a fresh render";
    EXPECT_NE(c->body, first.first) << what << " changed nothing";
    if (what == "cut plane through the left marker") {
      EXPECT_GT(std::stoll(c->get_header_value("X-Rays-Cast")), 0);
    } else {
      EXPECT_EQ(c->get_header_value("X-Rays-Cast"), "0");
    }
  }
}

// Renders that cannot finish within render_timeout_s are answered 503
// naming the limit and counted; one still pending when its time is up is
// dropped from the queue, not run later; the service answers on.
TEST(RenderTimeout, SlowRendersAre503AndAPendingOneIsDropped) {
  const fs::path data = testing::scratch_dir("data");
  write_markers(data / "markers.nii.gz");
  TestService service(data, [](server::ServerConfig& c) {
    c.render_timeout_s = 0.02;
    c.render_workers = 1;
    c.render_threads = 1;
  });
  const std::string id = service.load("markers.nii.gz");
  ASSERT_FALSE(id.empty());
  // 600 x 600 pixels of three layers of two tissues on one thread: about
  // a second of work here (64 x 56 takes some 5 ms), far past 20 ms. Two
  // of them at once (different sizes: two renders): one runs, the other
  // waits behind it on the one worker.
  json slow = interval_scene(id), other = slow;
  slow["width"] = slow["height"] = 600;
  other["width"] = other["height"] = 580;
  const json before = service.get_json("/v1/metrics");
  // (status, body) of a render posted on a client of its own.
  auto post = [&](const json& scene) {
    httplib::Client c("127.0.0.1", service.port());
    c.set_read_timeout(60, 0);
    const auto r = c.Post("/v1/renders", scene.dump(), "application/json");
    return r ? std::make_pair(r->status, r->body) : std::make_pair(-1, std::string("no answer"));
  };
  std::pair<int, std::string> second;
  std::thread t([&] { second = post(other); });
  const auto first = post(slow);
  t.join();
  for (const auto& [status, body] : {first, second}) {
    EXPECT_EQ(status, 503) << body;
    const json e = json::parse(body, nullptr, false);
    EXPECT_NE(e.value("error", "").find("render_timeout_s"), std::string::npos) << body;
  }
  const json after = service.get_json("/v1/metrics");
  EXPECT_EQ(after["render_timeouts_total"].get<int>(), before["render_timeouts_total"].get<int>() + 2);
  // At least the one behind the running render was dropped (both, when
  // neither had started within 20 ms).
  const int dropped = after["queue"]["cancelled"].get<int>() - before["queue"]["cancelled"].get<int>();
  EXPECT_GE(dropped, 1);
  EXPECT_LE(dropped, 2);
  // Still serving: a request that needs no render.
  EXPECT_EQ(service.get_json("/v1/volumes/" + id).value("status", ""), "ready");
}

}  // namespace
}  // namespace isocast::safety
