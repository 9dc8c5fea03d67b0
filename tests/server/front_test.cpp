// The HTTP front's answers to every request (issue 15): the access log and
// X-Request-Id, GET /v1/health, the viewer's ETags, CORS for configured
// origins only.
#include <gtest/gtest.h>
#include <httplib.h>
#include <stdlib.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <map>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "io/error.h"
#include "server/access_log.h"
#include "server/cors.h"
#include "server/lru_cache.h"
#include "server/respond.h"
#include "server/web_assets.h"
#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

struct TempFolder {
  TempFolder() {
    std::string templ = (fs::temp_directory_path() / "isocast-front-XXXXXX").string();
    if (!mkdtemp(templ.data())) throw std::runtime_error("mkdtemp");
    path = templ;
  }
  ~TempFolder() { fs::remove_all(path); }
  fs::path path;
};

std::vector<std::string> lines_of(const fs::path& p) {
  std::ifstream in(p);
  std::vector<std::string> out;
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

// The log line is written once the answer is: wait for `n` lines (bounded).
std::vector<std::string> wait_lines(const fs::path& p, std::size_t n) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  std::vector<std::string> l = lines_of(p);
  while (l.size() < n && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
    l = lines_of(p);
  }
  return l;
}

TEST(AccessLog, TargetsKeepQueryKeysAndDropTheirValues) {
  EXPECT_EQ(loggable_target("/v1/volumes"), "/v1/volumes");
  EXPECT_EQ(loggable_target("/v1/studies?PatientID=12345&StudyDate=20200101-"), "/v1/studies?PatientID&StudyDate");
  EXPECT_EQ(loggable_target("/v1/renders/0123456789abcdef/depth?x=3&y=4&tissue"),
            "/v1/renders/0123456789abcdef/depth?x&y&tissue");
  EXPECT_EQ(loggable_target("/a?=v&&k="), "/a?&&k");
  // One request, one line: spaces, quotes, control and non-ASCII bytes encoded.
  EXPECT_EQ(loggable_target("/a b\"\\\n\x01\xc3\xa9?k\r=v"), "/a%20b%22%5C%0A%01%C3%A9?k%0D");
}

// A generated request id: 32 lower-case hex digits. (No std::regex in this
// file: GCC 12 warns -Wmaybe-uninitialized inside libstdc++'s <regex> in
// the ASan build.)
bool generated_id(const std::string& id) {
  return id.size() == 32 && id.find_first_not_of("0123456789abcdef") == std::string::npos;
}

bool digits(const std::string& s) { return !s.empty() && s.find_first_not_of("0123456789") == std::string::npos; }

// An access-log line, "TIME method=M path=P status=S bytes=B ms=X.YY id=I
// peer=127.0.0.1", as its fields (TIME under "time"); empty when it is not
// of that form.
std::map<std::string, std::string> log_fields(const std::string& line) {
  std::istringstream in(line);
  std::string time, word;
  in >> time;
  // 2026-12-18T04:33:03.719Z
  const bool time_ok = time.size() == 24 && time[4] == '-' && time[7] == '-' && time[10] == 'T' && time[13] == ':' &&
                       time[16] == ':' && time[19] == '.' && time[23] == 'Z';
  if (!time_ok) return {};
  std::map<std::string, std::string> f{{"time", time}};
  const char* keys[] = {"method", "path", "status", "bytes", "ms", "id", "peer"};
  for (const char* k : keys) {
    if (!(in >> word) || word.rfind(std::string(k) + "=", 0) != 0) return {};
    f[k] = word.substr(std::strlen(k) + 1);
  }
  if (in >> word) return {};
  const std::string& ms = f["ms"];
  const std::size_t dot = ms.find('.');
  if (!digits(f["status"]) || !digits(f["bytes"]) || dot == std::string::npos || !digits(ms.substr(0, dot)) ||
      ms.size() - dot != 3 || !digits(ms.substr(dot + 1)) || f["peer"] != "127.0.0.1")
    return {};
  return f;
}

TEST(AccessLog, RequestIdsAreTheClientsWhenSaneElseNew) {
  EXPECT_EQ(request_id("abc-123_x.y:z+/=@"), "abc-123_x.y:z+/=@");
  for (const std::string& bad : {std::string(""), std::string("a b"), std::string("x\"y"), std::string(129, 'a'),
                                std::string("\xc3\xa9")}) {
    const std::string id = request_id(bad);
    EXPECT_TRUE(generated_id(id)) << id;
  }
  EXPECT_EQ(request_id(std::string(128, 'a')), std::string(128, 'a'));
  EXPECT_NE(request_id(""), request_id(""));
}

TEST(AccessLog, OneLinePerAnswerWithoutQueryValuesBodiesOrTokens) {
  TempFolder tmp;
  const fs::path log = tmp.path / "access.log";
  ServerConfig c = test_config();
  c.phantoms = false;
  c.token = "tok-SECRET-1";
  c.access_log = log.string();
  Running run(c);
  const httplib::Headers auth{{"Authorization", "Bearer tok-SECRET-1"}};
  // 1: the client's id kept, answered and logged.
  auto h = run.client->Get("/v1/health", {{"X-Request-Id", "lb-7f3a:42"}});
  ASSERT_EQ(h->status, 200);
  EXPECT_EQ(h->get_header_value("X-Request-Id"), "lb-7f3a:42");
  // 2: a query value (a patient id) with an insane id: a new one.
  auto s = run.client->Get("/v1/studies?PatientID=SECRET-PID&limit=5",
                           httplib::Headers{{"Authorization", "Bearer tok-SECRET-1"}, {"X-Request-Id", "bad id"}});
  ASSERT_EQ(s->status, 403);  // no DICOMweb source
  const std::string new_id = s->get_header_value("X-Request-Id");
  EXPECT_TRUE(generated_id(new_id)) << new_id;
  // 3: a body that is never logged; 4: a refusal without the token.
  auto p = run.client->Post("/v1/renders", auth, R"({"volume": "SECRET-BODY"})", "application/json");
  ASSERT_EQ(p->status, 404);
  auto u = run.client->Get("/v1/volumes");
  ASSERT_EQ(u->status, 401);
  // 5: refused by the front itself (body past max_body_bytes), before httplib.
  auto big = run.client->Post("/v1/renders", auth, std::string(c.max_body_bytes + 1, ' '), "application/json");
  ASSERT_TRUE(big);
  EXPECT_EQ(big->status, 413);
  EXPECT_TRUE(generated_id(big->get_header_value("X-Request-Id")));

  const std::vector<std::string> lines = wait_lines(log, 5);
  ASSERT_EQ(lines.size(), 5u);
  struct Want {
    std::string method, path;
    int status;
    std::size_t bytes;
    std::string id;
  };
  const Want want[] = {{"GET", "/v1/health", 200, h->body.size(), "lb-7f3a:42"},
                       {"GET", "/v1/studies?PatientID&limit", 403, s->body.size(), new_id},
                       {"POST", "/v1/renders", 404, p->body.size(), p->get_header_value("X-Request-Id")},
                       {"GET", "/v1/volumes", 401, u->body.size(), u->get_header_value("X-Request-Id")},
                       {"POST", "/v1/renders", 413, big->body.size(), big->get_header_value("X-Request-Id")}};
  // Found by id, not by position: a line is written once its answer is
  // sent, so the client's next request can be logged by another thread
  // before the previous one's line is.
  for (std::size_t i = 0; i < 5; ++i) {
    const auto at = std::find_if(lines.begin(), lines.end(), [&](const std::string& l) {
      return l.find(" id=" + want[i].id + " ") != std::string::npos;
    });
    ASSERT_NE(at, lines.end()) << "no line with id " << want[i].id;
    const std::string& text = *at;
    const std::map<std::string, std::string> m = log_fields(text);
    ASSERT_FALSE(m.empty()) << "not an access-log line: " << text;
    EXPECT_EQ(m.at("method"), want[i].method) << text;
    EXPECT_EQ(m.at("path"), want[i].path) << text;
    EXPECT_EQ(std::stoi(m.at("status")), want[i].status) << text;
    EXPECT_EQ(std::stoul(m.at("bytes")), want[i].bytes) << text;
    EXPECT_EQ(m.at("id"), want[i].id) << text;
    EXPECT_EQ(text.find("SECRET"), std::string::npos) << text;
  }
  EXPECT_NE(want[2].id, want[3].id);
}

TEST(AccessLog, RefusedInsideTheDataFolderAndUnopenableFiles) {
  TempFolder tmp;
  ServerConfig c = test_config();
  c.data = tmp.path;
  c.access_log = (tmp.path / "sub" / "access.log").string();
  EXPECT_THROW(validate(c), std::invalid_argument);
  c.access_log = (tmp.path / ".." / fs::path(tmp.path).filename() / "a.log").string();
  EXPECT_THROW(validate(c), std::invalid_argument);
  EXPECT_FALSE(fs::exists(tmp.path / "a.log"));
  c.data.reset();
  c.access_log = (tmp.path / "missing-folder" / "a.log").string();
  EXPECT_THROW(Server{c}, IoError);
  EXPECT_FALSE(fs::exists(tmp.path / "missing-folder"));
  c.access_log = "";
  EXPECT_THROW(validate(c), std::invalid_argument);
  ServerConfig j;
  apply_config_json(R"({"access_log": "off", "cors_origins": ["https://viewer.example:8443"]})", &j, "t.json");
  EXPECT_EQ(j.access_log, "off");
  EXPECT_EQ(j.cors_origins, std::vector<std::string>{"https://viewer.example:8443"});
  EXPECT_EQ(ServerConfig{}.access_log, "-");
  EXPECT_THROW(apply_config_json(R"({"access_log": 1})", &j, "t.json"), std::invalid_argument);
  j.cors_origins = {"https://viewer.example/app"};
  EXPECT_THROW(validate(j), std::invalid_argument);
  j.cors_origins = {"viewer.example"};
  EXPECT_THROW(validate(j), std::invalid_argument);
}

TEST(Health, StatusVersionUptimeAndNode) {
  ServerConfig c = test_config();
  c.phantoms = false;
  c.node_name = "node-a";
  const auto before = std::chrono::steady_clock::now();
  Running run(c);
  auto a = run.client->Get("/v1/health");
  std::this_thread::sleep_for(std::chrono::milliseconds(60));
  auto b = run.client->Get("/v1/health");
  const double elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - before).count();
  ASSERT_EQ(a->status, 200);
  ASSERT_EQ(b->status, 200);
  const json ja = json::parse(a->body), jb = json::parse(b->body);
  EXPECT_EQ(ja["status"], "ok");
  EXPECT_EQ(ja["version"], ISOCAST_VERSION);
  EXPECT_EQ(ja["node"], "node-a");
  EXPECT_EQ(a->get_header_value("X-Isocast-Node"), "node-a");
  // Rounded to the millisecond; counted from the server's construction.
  EXPECT_GE(ja["uptime_s"].get<double>(), 0);
  EXPECT_GE(jb["uptime_s"].get<double>() - ja["uptime_s"].get<double>(), 0.060 - 0.001);
  EXPECT_LE(jb["uptime_s"].get<double>(), elapsed_s + 0.001);
}

TEST(WebAssets, StrongContentETagsRevalidatedWith304) {
  ServerConfig c = test_config();
  c.phantoms = false;
  Running run(c);
  ASSERT_FALSE(web_assets().empty());
  std::set<std::string> tags;
  for (const WebAsset& asset : web_assets()) {
    const std::string path = "/" + std::string(asset.name);
    const std::string bytes(reinterpret_cast<const char*>(asset.data), asset.size);
    auto r = run.client->Get(path);
    ASSERT_EQ(r->status, 200) << path;
    EXPECT_EQ(r->body, bytes) << path;
    const std::string etag = r->get_header_value("ETag");
    EXPECT_EQ(etag, quote_etag(fnv1a(bytes))) << path;  // strong: no W/
    EXPECT_EQ(r->get_header_value("Cache-Control"), "no-cache") << path;
    tags.insert(etag);
    auto same = run.client->Get(path, {{"If-None-Match", etag}});
    EXPECT_EQ(same->status, 304) << path;
    EXPECT_TRUE(same->body.empty());
    EXPECT_EQ(same->get_header_value("ETag"), etag);
    EXPECT_EQ(same->get_header_value("Cache-Control"), "no-cache");
    EXPECT_EQ(run.client->Get(path, {{"If-None-Match", "\"0000000000000000\""}})->status, 200) << path;
    if (std::string(asset.name) == "index.html") {
      auto root = run.client->Get("/");
      EXPECT_EQ(root->get_header_value("ETag"), etag);
      EXPECT_EQ(run.client->Get("/", {{"If-None-Match", etag}})->status, 304);
    }
  }
  EXPECT_EQ(tags.size(), web_assets().size());  // different files, different tags
}

TEST(Cors, OnlyConfiguredOriginsWithPreflightsBeforeTheToken) {
  ServerConfig c = test_config();
  c.phantoms = false;
  c.token = "tok";
  c.cors_origins = {"https://viewer.example"};
  Running run(c);
  const std::string viewer = "https://viewer.example";
  auto preflight = [&](const std::string& path, const std::string& origin, const std::string& method) {
    return run.client->Options(path.c_str(), {{"Origin", origin},
                                              {"Access-Control-Request-Method", method},
                                              {"Access-Control-Request-Headers", "authorization, content-type"}});
  };
  // No token on a preflight: answered with the route's methods.
  auto p = preflight("/v1/renders", viewer, "POST");
  ASSERT_EQ(p->status, 204);
  EXPECT_EQ(p->get_header_value("Access-Control-Allow-Origin"), viewer);
  EXPECT_EQ(p->get_header_value("Access-Control-Allow-Methods"), "POST");
  EXPECT_EQ(p->get_header_value("Access-Control-Allow-Headers"), Cors::kRequestHeaders);
  EXPECT_EQ(p->get_header_value("Vary"), "Origin");
  EXPECT_EQ(preflight("/v1/renders/0123456789abcdef/image.png", viewer, "GET")->get_header_value(
                "Access-Control-Allow-Methods"),
            "GET, HEAD");
  EXPECT_EQ(preflight("/v1/volumes", viewer, "POST")->get_header_value("Access-Control-Allow-Methods"),
            "GET, HEAD, POST");
  // The volume id in the path: the route it is rewritten to.
  auto prefixed = preflight("/v1/volumes/cone/renders/0123456789abcdef/composite", viewer, "POST");
  EXPECT_EQ(prefixed->status, 204);
  EXPECT_EQ(prefixed->get_header_value("Access-Control-Allow-Methods"), "POST");
  // Another origin: refused, no CORS header.
  auto other = preflight("/v1/renders", "https://attacker.example", "POST");
  EXPECT_EQ(other->status, 403);
  EXPECT_FALSE(other->has_header("Access-Control-Allow-Origin"));
  EXPECT_FALSE(other->has_header("Access-Control-Allow-Methods"));
  EXPECT_EQ(other->get_header_value("Vary"), "Origin");
  // An allowed origin's request: the token still needed; its headers exposed.
  auto no_token = run.client->Get("/v1/volumes", {{"Origin", viewer}});
  EXPECT_EQ(no_token->status, 401);
  auto ok = run.client->Get("/v1/volumes", {{"Origin", viewer}, {"Authorization", "Bearer tok"}});
  ASSERT_EQ(ok->status, 200);
  EXPECT_EQ(ok->get_header_value("Access-Control-Allow-Origin"), viewer);
  EXPECT_EQ(ok->get_header_value("Access-Control-Expose-Headers"), Cors::kExposed);
  EXPECT_NE(std::string(Cors::kExposed).find("X-Render-Id"), std::string::npos);
  // Same-site requests: no CORS header, still Vary.
  auto own = run.client->Get("/v1/volumes", {{"Authorization", "Bearer tok"}});
  EXPECT_FALSE(own->has_header("Access-Control-Allow-Origin"));
  EXPECT_EQ(own->get_header_value("Vary"), "Origin");
}

TEST(Cors, NoneByDefault) {
  ServerConfig c = test_config();
  c.phantoms = false;
  Running run(c);
  auto p = run.client->Options("/v1/renders", {{"Origin", "https://viewer.example"},
                                               {"Access-Control-Request-Method", "POST"}});
  EXPECT_EQ(p->status, 403);
  EXPECT_FALSE(p->has_header("Access-Control-Allow-Origin"));
  auto g = run.client->Get("/v1/volumes");
  EXPECT_EQ(g->status, 200);
  EXPECT_FALSE(g->has_header("Vary"));
  EXPECT_FALSE(g->has_header("Access-Control-Allow-Origin"));
}

}  // namespace
}  // namespace isocast::server
