// Routing by URL alone (issue 17, server/route_alias.h): the volume id in
// the path, rewritten by the HTTP front to the unprefixed routes, which stay
// as they were; X-Isocast-Node on every answer; render_unknown.
#include <gtest/gtest.h>
#include <httplib.h>

#include <nlohmann/json.hpp>
#include <chrono>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>

#include "io/load.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/route_alias.h"
#include "server/server.h"
#include "tests/common/testing.h"

namespace isocast::server {
namespace {

using nlohmann::json;

TEST(RouteAlias, EveryPrefixedRouteMapsToItsUnprefixedRoute) {
  const std::string rid = "0123456789abcdef";
  const std::pair<std::string, std::string> table[] = {
      {"/v1/volumes/cone/renders/" + rid, "/v1/renders/" + rid},
      {"/v1/volumes/cone/renders/" + rid + "/image.png", "/v1/renders/" + rid + "/image.png"},
      {"/v1/volumes/cone/renders/" + rid + "/depth.exr?tissue=1", "/v1/renders/" + rid + "/depth.exr?tissue=1"},
      {"/v1/volumes/cone/renders/" + rid + "/depth?x=3&y=4", "/v1/renders/" + rid + "/depth?x=3&y=4"},
      {"/v1/volumes/cone/renders/" + rid + "/composite", "/v1/renders/" + rid + "/composite"},
  };
  for (const auto& [from, to] : table) {
    const RouteRewrite r = rewrite_volume_route("GET", from, "");
    EXPECT_TRUE(r.rewritten) << from;
    EXPECT_EQ(r.target, to);
    EXPECT_EQ(r.volume, "cone");
    EXPECT_FALSE(r.body_changed);
    EXPECT_EQ(r.status, 0);
  }
  for (const char* name : {"renders", "shells", "projections"}) {
    const RouteRewrite r = rewrite_volume_route("POST", std::string("/v1/volumes/f-a.b_c-9/") + name, R"({"iso": 1})");
    EXPECT_TRUE(r.rewritten);
    EXPECT_EQ(r.target, std::string("/v1/") + name);
    EXPECT_EQ(r.volume, "f-a.b_c-9");
    ASSERT_TRUE(r.body_changed);
    EXPECT_EQ(json::parse(r.body), json({{"iso", 1}, {"volume", "f-a.b_c-9"}}));
  }
}

TEST(RouteAlias, APostOfTheVolumesPathIsItsLoad) {
  const RouteRewrite r = rewrite_volume_route("POST", "/v1/volumes/f-cone.nii-0123456789ab?x=1", R"({"path": "a"})");
  EXPECT_TRUE(r.rewritten);
  EXPECT_EQ(r.target, "/v1/volumes?x=1");
  EXPECT_EQ(r.volume, "f-cone.nii-0123456789ab");
  EXPECT_FALSE(r.body_changed);  // a load's body names no volume
  EXPECT_EQ(r.status, 0);
  EXPECT_FALSE(rewrite_volume_route("GET", "/v1/volumes/cone", "").rewritten);
  EXPECT_FALSE(rewrite_volume_route("POST", "/v1/volumes/", "{}").rewritten);
}

TEST(RouteAlias, TheBodysVolumeMustAgreeWithThePath) {
  const RouteRewrite same = rewrite_volume_route("POST", "/v1/volumes/cone/renders", R"({"volume": "cone"})");
  EXPECT_TRUE(same.rewritten);
  EXPECT_FALSE(same.body_changed);  // handed on byte for byte
  EXPECT_EQ(same.status, 0);
  const RouteRewrite other = rewrite_volume_route("POST", "/v1/volumes/cone/shells", R"({"volume": "head"})");
  EXPECT_EQ(other.status, 400);
  EXPECT_EQ(other.field, "volume");
  EXPECT_NE(other.error.find("\"head\""), std::string::npos) << other.error;
  EXPECT_NE(other.error.find("/v1/volumes/cone/"), std::string::npos) << other.error;
  const RouteRewrite number = rewrite_volume_route("POST", "/v1/volumes/cone/projections", R"({"volume": 7})");
  EXPECT_EQ(number.status, 400);
  EXPECT_EQ(number.field, "volume");
  // Not a JSON object: left for the handler (400 naming "body").
  for (const char* body : {"", "[1]", "{", "\"cone\""}) {
    const RouteRewrite r = rewrite_volume_route("POST", "/v1/volumes/cone/renders", body);
    EXPECT_TRUE(r.rewritten);
    EXPECT_FALSE(r.body_changed) << body;
    EXPECT_EQ(r.status, 0) << body;
  }
}

TEST(RouteAlias, OtherTargetsAreLeftAlone) {
  for (const char* t : {"/v1/renders", "/v1/volumes", "/v1/volumes/cone", "/v1/volumes/cone?x=1", "/v1/volumes/cone/",
                        "/v1/volumes/cone/unknown", "/v1/volumes/cone/renders/", "/v1/volumes/c%2Fd/renders",
                        "/v1/volumes/../renders", "/v1/volumesx/cone/renders", "/"}) {
    const RouteRewrite r = rewrite_volume_route("GET", t, "{}");
    EXPECT_FALSE(r.rewritten) << t;
    EXPECT_EQ(r.target, t);
    EXPECT_EQ(r.status, 0);
  }
}

// One service in-process: the prefixed routes answer what the unprefixed
// ones answer, byte for byte.
struct Node {
  explicit Node(const std::string& name = "", const std::string& data = "") : server(config(name, data)) {
    server.start();
    client = std::make_unique<httplib::Client>("127.0.0.1", server.port());
    client->set_read_timeout(120, 0);
    for (int i = 0; i < 600; ++i) {  // the cone phantom, loaded (bounded)
      auto r = client->Get("/v1/volumes/cone");
      if (r && json::parse(r->body)["status"] == "ready") return;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "the cone never loaded";
  }
  static ServerConfig config(const std::string& name, const std::string& data) {
    ServerConfig c;
    if (!data.empty()) c.data = data;
    c.port = 0;
    c.access_log = "off";  // quiet output: a failure stays readable
    c.node_name = name;
    c.max_body_bytes = 4096;
    return c;
  }
  httplib::Result post(const std::string& path, const json& body) {
    return client->Post(path.c_str(), body.dump(), "application/json");
  }
  Server server;
  std::unique_ptr<httplib::Client> client;
};

const json kScene = {{"width", 24}, {"height", 20}, {"layers", 2}, {"tissues", {{{"iso", 0.5}}}}};

TEST(RouteAliasServer, PrefixedRoutesAnswerAsTheUnprefixedOnes) {
  Node node;
  const std::string me = "127.0.0.1:" + std::to_string(node.server.port());
  json with = kScene;
  with["volume"] = "cone";
  auto plain = node.post("/v1/renders", with);
  auto prefixed = node.post("/v1/volumes/cone/renders", kScene);  // "volume" inserted
  ASSERT_TRUE(plain && prefixed);
  ASSERT_EQ(plain->status, 200) << plain->body;
  ASSERT_EQ(prefixed->status, 200) << prefixed->body;
  EXPECT_EQ(prefixed->body, plain->body);
  const std::string rid = plain->get_header_value("X-Render-Id");
  EXPECT_EQ(prefixed->get_header_value("X-Render-Id"), rid);
  EXPECT_EQ(prefixed->get_header_value("X-Isocast-Node"), me);
  EXPECT_EQ(plain->get_header_value("X-Isocast-Node"), me);
  for (const std::string tail : {"", "/image.png", "/depth.exr", "/depth.exr?tissue=0", "/depth?x=12&y=10"}) {
    auto a = node.client->Get("/v1/renders/" + rid + tail), b = node.client->Get("/v1/volumes/cone/renders/" + rid + tail);
    ASSERT_TRUE(a && b);
    EXPECT_EQ(a->status, 200) << tail;
    EXPECT_EQ(b->status, 200) << tail;
    EXPECT_EQ(a->body, b->body) << tail;
  }
  const json red = {{"tissues", {{{"color", {1, 0, 0}}}}}};
  auto ca = node.post("/v1/renders/" + rid + "/composite", red);
  auto cb = node.post("/v1/volumes/cone/renders/" + rid + "/composite", red);
  ASSERT_TRUE(ca && cb);
  EXPECT_EQ(ca->status, 200);
  EXPECT_EQ(cb->body, ca->body);
  auto sa = node.post("/v1/shells", {{"volume", "cone"}, {"iso", 0.5}});
  auto sb = node.post("/v1/volumes/cone/shells", {{"iso", 0.5}});
  ASSERT_TRUE(sa && sb);
  EXPECT_EQ(sb->status, 200) << sb->body;
  EXPECT_EQ(json::parse(sb->body)["key"], json::parse(sa->body)["key"]);
  EXPECT_EQ(json::parse(sb->body)["cached"], true);  // the render built it
  const json mip = {{"mode", "mip"}, {"width", 16}, {"height", 16}};
  json mip_v = mip;
  mip_v["volume"] = "cone";
  auto pa = node.post("/v1/projections", mip_v), pb = node.post("/v1/volumes/cone/projections", mip);
  ASSERT_TRUE(pa && pb);
  EXPECT_EQ(pa->status, 200) << pa->body;
  EXPECT_EQ(pb->body, pa->body);
  EXPECT_EQ(pb->get_header_value("X-Cache"), "hit");
  // A wrong method on a prefixed route: the target's 405.
  auto get = node.client->Get("/v1/volumes/cone/renders");
  ASSERT_TRUE(get);
  EXPECT_EQ(get->status, 405);
  EXPECT_EQ(get->get_header_value("Allow"), "POST");
}

TEST(RouteAliasServer, MismatchesAndUnknownRendersAreRefusedWithTheNodesName) {
  Node node("node-a");
  json other = kScene;
  other["volume"] = "cube";
  auto bad = node.post("/v1/volumes/cone/renders", other);
  ASSERT_TRUE(bad);
  EXPECT_EQ(bad->status, 400);
  EXPECT_EQ(json::parse(bad->body)["field"], "volume");
  EXPECT_EQ(bad->get_header_value("X-Isocast-Node"), "node-a");  // a refusal of the front
  auto rendered = node.post("/v1/volumes/cone/renders", kScene);
  ASSERT_TRUE(rendered);
  ASSERT_EQ(rendered->status, 200);
  const std::string rid = rendered->get_header_value("X-Render-Id");
  // The render exists, but of the cone: unknown under another volume's path.
  const std::string paths[] = {"/v1/volumes/cube/renders/" + rid, "/v1/volumes/cube/renders/" + rid + "/depth.exr",
                               "/v1/renders/fedcba9876543210", "/v1/volumes/cone/renders/fedcba9876543210/image.png"};
  for (const std::string& path : paths) {
    auto r = node.client->Get(path);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 404) << path;
    const json j = json::parse(r->body);
    EXPECT_EQ(j["code"], "render_unknown") << path;
    EXPECT_EQ(j["field"], "id");
    EXPECT_EQ(r->get_header_value("X-Isocast-Node"), "node-a");
  }
  auto composite = node.post("/v1/volumes/cube/renders/" + rid + "/composite", json::object());
  ASSERT_TRUE(composite);
  EXPECT_EQ(composite->status, 404);
  EXPECT_EQ(json::parse(composite->body)["code"], "render_unknown");
  // Other refusals carry the name too: the front's 413, httplib's 404, health.
  auto big = node.client->Post("/v1/volumes/cone/renders", std::string(5000, ' '), "application/json");
  ASSERT_TRUE(big);
  EXPECT_EQ(big->status, 413);
  EXPECT_EQ(big->get_header_value("X-Isocast-Node"), "node-a");
  auto none = node.client->Get("/v1/volumes/cone/unknown");
  ASSERT_TRUE(none);
  EXPECT_EQ(none->status, 404);
  EXPECT_EQ(json::parse(none->body).count("code"), 0u);
  EXPECT_EQ(none->get_header_value("X-Isocast-Node"), "node-a");
  auto health = node.client->Get("/v1/health");
  ASSERT_TRUE(health);
  EXPECT_EQ(health->get_header_value("X-Isocast-Node"), "node-a");
}

// The load under the id's path: what a client does on the node a
// balancer picks for {vid} (it may not know the id yet).
TEST(RouteAliasServer, TheLoadUnderTheIdsPathLoadsOnlyWhatGivesThatId) {
  const std::filesystem::path data = testing::scratch_dir("route_alias_data");
  save_volume(make_phantom("cone"), data / "cone.nii");
  const auto before = std::filesystem::last_write_time(data / "cone.nii");
  Node first("a", data.string()), second("b", data.string());
  const json body = {{"path", "cone.nii"}};
  auto added = first.post("/v1/volumes", body);
  ASSERT_TRUE(added);
  ASSERT_TRUE(added->status == 200 || added->status == 202) << added->body;
  const std::string vid = json::parse(added->body)["id"];
  // The second node has never heard of it; the prefixed POST loads it there.
  auto unknown = second.client->Get("/v1/volumes/" + vid);
  ASSERT_TRUE(unknown);
  EXPECT_EQ(unknown->status, 404);
  auto load = second.post("/v1/volumes/" + vid, body);
  ASSERT_TRUE(load);
  EXPECT_TRUE(load->status == 200 || load->status == 202) << load->body;
  EXPECT_EQ(json::parse(load->body)["id"], vid);
  for (int i = 0; i < 600; ++i) {
    auto r = second.client->Get("/v1/volumes/" + vid);
    if (r && json::parse(r->body)["status"] == "ready") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  auto rendered = second.post("/v1/volumes/" + vid + "/renders", kScene);
  ASSERT_TRUE(rendered);
  EXPECT_EQ(rendered->status, 200) << rendered->body;
  // Another id in the path than the source gives: 409, not loaded.
  const std::string stale = "f-cone.nii-000000000000";
  auto moved = second.post("/v1/volumes/" + stale, body);
  ASSERT_TRUE(moved);
  EXPECT_EQ(moved->status, 409);
  const json j = json::parse(moved->body);
  EXPECT_EQ(j["code"], "volume_changed");
  EXPECT_EQ(j["field"], "volume");
  EXPECT_NE(j["error"].get<std::string>().find("/v1/volumes/" + vid), std::string::npos) << j["error"];
  auto phantom = first.post("/v1/volumes/cone", body);  // the phantom's id, a file's source
  ASSERT_TRUE(phantom);
  EXPECT_EQ(phantom->status, 409);
  EXPECT_EQ(std::filesystem::last_write_time(data / "cone.nii"), before);
}

TEST(RouteAliasServer, NodeNameIsChecked) {
  ServerConfig c;
  apply_config_json(R"({"node_name": "rack2-n7"})", &c, "test.json");
  EXPECT_EQ(c.node_name, "rack2-n7");
  EXPECT_THROW(apply_config_json(R"({"node_name": 7})", &c, "test.json"), std::invalid_argument);
  const std::string bads[] = {"a b", "a\r\nX-Evil: 1", std::string(65, 'n')};
  for (const std::string& bad : bads) {
    c.node_name = bad;
    EXPECT_THROW(validate(c), std::invalid_argument) << bad;
  }
}

}  // namespace
}  // namespace isocast::server
