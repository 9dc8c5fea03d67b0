// The rendering service in-process on 127.0.0.1 (any free port), driven with
// httplib::Client: every endpoint, the caches, the refusals.
#include <gtest/gtest.h>
#include <httplib.h>

#include <chrono>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "io/image_io.h"
#include "io/load.h"
#include "render/renderer.h"
#include "render/scene_json.h"
#include "render/shading.h"
#include "render/shell.h"
#include "samples/phantoms.h"
#include "server/composite.h"
#include "server/config.h"
#include "server/lru_cache.h"
#include "server/paths.h"
#include "server/render_queue.h"
#include "server/server.h"
#include "tests/common/testing.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

std::vector<std::uint8_t> bytes_of(const std::string& s) { return {s.begin(), s.end()}; }

fs::path write_file(const fs::path& p, const std::string& body) {
  std::ofstream(p, std::ios::binary) << body;
  return p;
}

// A running server plus a client for it.
struct Running {
  explicit Running(ServerConfig c) : server(std::move(c)) {
    server.start();
    client = std::make_unique<httplib::Client>("127.0.0.1", server.port());
    client->set_read_timeout(120, 0);
  }
  // Polls the volume until it is ready (bounded).
  json wait_ready(const std::string& id) {
    for (int i = 0; i < 600; ++i) {
      auto r = client->Get("/v1/volumes/" + id);
      if (!r) break;
      json j = json::parse(r->body);
      if (j["status"] != "loading" && j["status"] != "unloaded") return j;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    ADD_FAILURE() << "volume " << id << " never loaded";
    return {};
  }
  json metrics() { return json::parse(client->Get("/v1/metrics")->body); }
  httplib::Result post(const std::string& path, const json& body, const httplib::Headers& h = {}) {
    return client->Post(path.c_str(), h, body.dump(), "application/json");
  }
  Server server;
  std::unique_ptr<httplib::Client> client;
};

ServerConfig test_config() {
  ServerConfig c;
  c.port = 0;
  c.max_body_bytes = 64 * 1024;
  return c;
}

// The cone phantom (32^3, world = index) rendered in-process as the server
// should: default scene over the grid, then the request's fields.
struct Reference {
  Grid grid = Grid::from_volume(make_phantom("cone"));
  Scene scene(const json& fields) const {
    return parse_scene(fields.dump(), default_scene(grid, default_iso(grid)));
  }
};

const json kScene = {{"width", 48}, {"height", 40}, {"tissues", {{{"iso", 0.5}, {"color", {0.9, 0.8, 0.7}}}}}};

json with_volume(json scene, const std::string& volume = "cone") {
  scene["volume"] = volume;
  return scene;
}

class ServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    running = new Running(test_config());
    running->wait_ready("cone");
  }
  static void TearDownTestSuite() {
    delete running;
    running = nullptr;
  }
  static Running* running;
  Reference ref;
};
Running* ServerTest::running = nullptr;

TEST_F(ServerTest, ListsEveryPhantomWithAnId) {
  auto r = running->client->Get("/v1/volumes");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200);
  const json list = json::parse(r->body);
  ASSERT_TRUE(list.is_array());
  std::vector<std::string> ids;
  for (const json& v : list) ids.push_back(v.at("id"));
  for (const PhantomInfo& p : phantom_list())
    EXPECT_NE(std::find(ids.begin(), ids.end(), p.name), ids.end()) << p.name;
}

TEST_F(ServerTest, VolumeReportsGeometryAndHistogram) {
  const json v = running->wait_ready("cone");
  EXPECT_EQ(v["status"], "ready");
  EXPECT_EQ(v["progress"], 1.0);
  EXPECT_EQ(v["dims"], json({32, 32, 32}));
  EXPECT_EQ(v["spacing"], json({1.0, 1.0, 1.0}));
  EXPECT_EQ(v["affine"][0], json({1.0, 0.0, 0.0, 0.0}));
  std::int64_t total = 0;
  for (const json& b : v["histogram"]["bins"]) total += b.get<std::int64_t>();
  EXPECT_EQ(total, 32 * 32 * 32);
  EXPECT_EQ(v["histogram"]["min"].get<float>(), ref.grid.min_value());
  EXPECT_EQ(v["histogram"]["max"].get<float>(), ref.grid.max_value());
  EXPECT_EQ(running->client->Get("/v1/volumes/nope")->status, 404);
}

TEST_F(ServerTest, RenderAnswersThePngOfTheSceneWithItsId) {
  auto r = running->post("/v1/renders", with_volume(kScene));
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(r->get_header_value("Content-Type"), "image/png");
  const std::string id = r->get_header_value("X-Render-Id");
  ASSERT_EQ(id.size(), 16u);
  // Decodes to the scene's size.
  const fs::path png = write_file(testing::scratch_dir("server_png") / "r.png", r->body);
  const Image8 img = read_png(png);
  EXPECT_EQ(img.width, 48);
  EXPECT_EQ(img.height, 40);
  // The same bytes as rendering, shading and encoding (level 6) in-process.
  const Scene scene = ref.scene(kScene);
  const Renderer renderer(ref.grid, scene);
  EXPECT_EQ(bytes_of(r->body), encode_png(shade(renderer.render(), renderer), 6));
  // The metadata under the id.
  auto meta = running->client->Get("/v1/renders/" + id);
  ASSERT_EQ(meta->status, 200);
  const json m = json::parse(meta->body);
  EXPECT_EQ(m["id"], id);
  EXPECT_EQ(m["width"], 48);
  EXPECT_EQ(m["stats"]["rays"], 48 * 40);
  EXPECT_EQ(m["etag"], r->get_header_value("ETag"));
  EXPECT_EQ(running->client->Get("/v1/renders/0123456789abcdef")->status, 404);
  // The PNG again by id.
  auto again = running->client->Get("/v1/renders/" + id + "/image.png");
  EXPECT_EQ(again->body, r->body);
}

TEST_F(ServerTest, InteractiveQualityHalvesTheResolution) {
  json req = with_volume(kScene);
  req["quality"] = "interactive";
  req["client"] = "viewer-1";
  auto r = running->post("/v1/renders", req);
  ASSERT_EQ(r->status, 200) << r->body;
  const Image8 img = read_png(write_file(testing::scratch_dir("server_interactive") / "i.png", r->body));
  EXPECT_EQ(img.width, 24);
  EXPECT_EQ(img.height, 20);
  // The same view at half the pixels, encoded at level 1.
  Scene scene = ref.scene(kScene);
  scene.width = 24;
  scene.height = 20;
  const Renderer renderer(ref.grid, scene);
  EXPECT_EQ(bytes_of(r->body), encode_png(shade(renderer.render(), renderer), 1));
}

TEST_F(ServerTest, DepthExrIsTheRenderersDepthBitForBit) {
  const json scene = {{"width", 40}, {"height", 36},
                      {"camera", {{"projection", "perspective"}, {"position", {60, -40, 50}},
                                  {"look_at", {16, 16, 16}}, {"up", {0, 0, 1}}, {"fov_deg", 40}}},
                      {"tissues", {{{"iso", 0.3}}, {{"iso", 0.7}}}}};
  auto r = running->post("/v1/renders", with_volume(scene));
  ASSERT_EQ(r->status, 200) << r->body;
  const std::string id = r->get_header_value("X-Render-Id");
  auto exr = running->client->Get("/v1/renders/" + id + "/depth.exr");
  ASSERT_EQ(exr->status, 200);
  int w = 0, h = 0;
  const std::vector<float> got =
      read_depth_exr(write_file(testing::scratch_dir("server_exr") / "d.exr", exr->body), &w, &h);
  ASSERT_EQ(w, 40);
  ASSERT_EQ(h, 36);
  const Renderer renderer(ref.grid, ref.scene(scene));
  const Frame f = renderer.render();
  std::vector<float> want = f.tissues[0].depth;
  int finite = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    want[i] = std::min(want[i], f.tissues[1].depth[i]);
    finite += std::isfinite(want[i]);
  }
  EXPECT_GT(finite, 100);  // the cone is in view
  ASSERT_EQ(got.size(), want.size());
  EXPECT_EQ(std::memcmp(got.data(), want.data(), want.size() * sizeof(float)), 0);
  // One tissue's layer, and the depth at one pixel.
  auto one = running->client->Get("/v1/renders/" + id + "/depth.exr?tissue=1");
  const std::vector<float> layer =
      read_depth_exr(write_file(testing::scratch_dir("server_exr1") / "d.exr", one->body), &w, &h);
  EXPECT_EQ(std::memcmp(layer.data(), f.tissues[1].depth.data(), layer.size() * sizeof(float)), 0);
  for (std::size_t i = 0; i < want.size(); ++i) {
    if (!std::isfinite(want[i])) continue;
    const int x = static_cast<int>(i % 40), y = static_cast<int>(i / 40);
    auto p = running->client->Get("/v1/renders/" + id + "/depth?x=" + std::to_string(x) + "&y=" + std::to_string(y));
    ASSERT_EQ(p->status, 200);
    const json j = json::parse(p->body);
    EXPECT_EQ(j["depth_mm"].get<float>(), want[i]);
    const Ray ray = renderer.camera().ray(x, y);
    EXPECT_NEAR(j["point"][0].get<double>(), ray.origin.x + want[i] * ray.dir.x, 1e-9);
    break;
  }
  EXPECT_EQ(running->client->Get("/v1/renders/" + id + "/depth?x=40&y=0")->status, 400);
}

TEST_F(ServerTest, RepeatedRequestHitsTheCacheWithTheSameBytesAndEtag) {
  json req = with_volume(kScene);
  req["width"] = 44;  // a scene no other test renders
  auto first = running->post("/v1/renders", req);
  ASSERT_EQ(first->status, 200);
  EXPECT_EQ(first->get_header_value("X-Cache"), "miss");
  const json before = running->metrics();
  auto second = running->post("/v1/renders", req);
  ASSERT_EQ(second->status, 200);
  EXPECT_EQ(second->get_header_value("X-Cache"), "hit");
  EXPECT_EQ(second->body, first->body);
  const std::string etag = first->get_header_value("ETag");
  ASSERT_FALSE(etag.empty());
  EXPECT_EQ(second->get_header_value("ETag"), etag);
  EXPECT_EQ(second->get_header_value("X-Render-Id"), first->get_header_value("X-Render-Id"));
  const json after = running->metrics();
  EXPECT_EQ(after["render_cache"]["hits"].get<int>(), before["render_cache"]["hits"].get<int>() + 1);
  EXPECT_EQ(after["rays_cast_total"], before["rays_cast_total"]);
  EXPECT_EQ(after["renders_total"], before["renders_total"]);
  // If-None-Match: 304, no body.
  auto cond = running->post("/v1/renders", req, {{"If-None-Match", etag}});
  EXPECT_EQ(cond->status, 304);
  EXPECT_TRUE(cond->body.empty());
  const std::string id = first->get_header_value("X-Render-Id");
  EXPECT_EQ(running->client->Get(("/v1/renders/" + id + "/image.png").c_str(), {{"If-None-Match", etag}})->status, 304);
}

TEST_F(ServerTest, CompositeCastsNoRay) {
  auto r = running->post("/v1/renders", with_volume(kScene));
  ASSERT_EQ(r->status, 200);
  const std::string id = r->get_header_value("X-Render-Id");
  const json before = running->metrics();
  // No changes: the render's own image.
  auto same = running->post("/v1/renders/" + id + "/composite", json::object());
  ASSERT_EQ(same->status, 200) << same->body;
  EXPECT_EQ(same->body, r->body);
  // A pure red tissue under a light from the upper right.
  const json look = {{"tissues", {{{"color", {1, 0, 0}}}}}, {"light", {1, 1, 1}}, {"phong", {{"specular", 0}}}};
  auto red = running->post("/v1/renders/" + id + "/composite", look);
  ASSERT_EQ(red->status, 200) << red->body;
  EXPECT_EQ(red->get_header_value("X-Render-Id"), id);
  EXPECT_NE(red->body, r->body);
  const Image8 img = read_png(write_file(testing::scratch_dir("server_composite") / "c.png", red->body));
  int lit = 0;
  for (std::size_t p = 0; p < img.pixels.size(); p += 3) {
    EXPECT_EQ(img.pixels[p + 1], 0);  // no specular, no green, no blue
    EXPECT_EQ(img.pixels[p + 2], 0);
    lit += img.pixels[p] > 0;
  }
  EXPECT_GT(lit, 100);
  // Hidden tissue: black.
  auto hidden = running->post("/v1/renders/" + id + "/composite", {{"tissues", {{{"visible", false}}}}});
  const Image8 black = read_png(write_file(testing::scratch_dir("server_hidden") / "h.png", hidden->body));
  EXPECT_TRUE(std::all_of(black.pixels.begin(), black.pixels.end(), [](std::uint8_t v) { return v == 0; }));
  const json after = running->metrics();
  EXPECT_EQ(after["rays_cast_total"], before["rays_cast_total"]);
  EXPECT_EQ(after["composites_total"].get<int>(), before["composites_total"].get<int>() + 3);
  // Unknown key and wrong tissue count: 400 naming them.
  auto bad = running->post("/v1/renders/" + id + "/composite", {{"lihgt", {0, 0, 1}}});
  EXPECT_EQ(bad->status, 400);
  EXPECT_EQ(json::parse(bad->body)["field"], "lihgt");
  auto count = running->post("/v1/renders/" + id + "/composite", {{"tissues", json::array()}});
  EXPECT_EQ(json::parse(count->body)["field"], "tissues");
}

TEST_F(ServerTest, RefusalsNameTheField) {
  auto expect = [&](const json& body, int status, const std::string& field) {
    auto r = running->post("/v1/renders", body);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, status) << body.dump() << " -> " << r->body;
    const json e = json::parse(r->body);
    EXPECT_TRUE(e["error"].is_string());
    EXPECT_EQ(e["field"], field) << e.dump();
  };
  json unknown = with_volume(kScene);
  unknown["colour"] = 1;
  expect(unknown, 400, "colour");
  json fov = with_volume(kScene);
  fov["camera"] = {{"projection", "perspective"}, {"fov_deg", 200}};
  expect(fov, 400, "camera.fov_deg");
  json tissue = with_volume(kScene);
  tissue["tissues"][0]["isovalue"] = 3;
  expect(tissue, 400, "tissues[0].isovalue");
  json wide = with_volume(kScene);
  wide["width"] = 4097;
  expect(wide, 400, "width");
  json many = with_volume(kScene);
  many["tissues"] = json::array();
  for (int i = 0; i < 9; ++i) many["tissues"].push_back({{"iso", 0.1 * (i + 1)}});
  expect(many, 400, "tissues");
  json quality = with_volume(kScene);
  quality["quality"] = "best";
  expect(quality, 400, "quality");
  expect(with_volume(kScene, "missing"), 404, "volume");
  expect(kScene, 400, "volume");
  auto malformed = running->client->Post("/v1/renders", "{\"volume\": ", "application/json");
  EXPECT_EQ(malformed->status, 400);
  EXPECT_EQ(json::parse(malformed->body)["field"], "body");
}

TEST_F(ServerTest, OversizedBodyIs413) {
  const std::string big(100 * 1024, ' ');
  auto r = running->client->Post("/v1/renders", "{\"volume\": \"cone\"}" + big, "application/json");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 413);
  EXPECT_EQ(json::parse(r->body)["field"], "body");
}

TEST_F(ServerTest, ShellIsBuiltOnceThenReused) {
  const json req = {{"volume", "cone"}, {"iso", 0.25}, {"filter", "trilinear"}};
  const json before = running->metrics();
  auto a = running->post("/v1/shells", req);
  ASSERT_EQ(a->status, 200) << a->body;
  auto b = running->post("/v1/shells", req);
  const json ja = json::parse(a->body), jb = json::parse(b->body);
  EXPECT_FALSE(ja["cached"].get<bool>());
  EXPECT_TRUE(jb["cached"].get<bool>());
  const Shell shell = Shell::build(ref.grid, *make_filter("trilinear"), {0.25f});
  EXPECT_EQ(ja["cells"], 31 * 31 * 31);
  EXPECT_EQ(ja["cells_in_shell"], shell.stats().cells_in_shell);
  EXPECT_EQ(jb["cells_in_shell"], shell.stats().cells_in_shell);
  EXPECT_EQ(ja["bytes"], shell.stats().bytes);
  const json after = running->metrics();
  EXPECT_EQ(after["shell_cache"]["hits"].get<int>(), before["shell_cache"]["hits"].get<int>() + 1);
  EXPECT_EQ(after["shell_cache"]["bytes"].get<std::int64_t>(),
            before["shell_cache"]["bytes"].get<std::int64_t>() + shell.stats().bytes);
  // A wider filter is another key.
  auto c = running->post("/v1/shells", {{"volume", "cone"}, {"iso", 0.25}, {"filter", "catmull-rom"}});
  EXPECT_FALSE(json::parse(c->body)["cached"].get<bool>());
  auto bad = running->post("/v1/shells", {{"volume", "cone"}, {"iso", 0.25}, {"filter", "nope"}});
  EXPECT_EQ(bad->status, 400);
  EXPECT_EQ(json::parse(bad->body)["field"], "filter");
}

TEST_F(ServerTest, ServesTheViewer) {
  auto page = running->client->Get("/");
  ASSERT_EQ(page->status, 200);
  EXPECT_NE(page->get_header_value("Content-Type").find("text/html"), std::string::npos);
  EXPECT_NE(page->body.find("viewer.js"), std::string::npos);
  auto js = running->client->Get("/viewer.js");
  ASSERT_EQ(js->status, 200);
  EXPECT_NE(js->body.find("window.isocastViewer"), std::string::npos);
  auto missing = running->client->Get("/nothing-here");
  EXPECT_EQ(missing->status, 404);
  EXPECT_TRUE(json::parse(missing->body)["error"].is_string());
}

// ---------------------------------------------------------------------------

TEST(ServerData, ConfinesPathsToTheDataFolder) {
  const fs::path root = testing::scratch_dir("server_data");
  const fs::path data = root / "data", outside = root / "outside";
  fs::create_directories(data / "sub");
  fs::create_directories(outside);
  const Volume cone = make_phantom("cone");
  save_volume(cone, data / "sub" / "cone.nii");
  save_volume(cone, outside / "secret.nii");
  fs::create_symlink(outside / "secret.nii", data / "link.nii");
  fs::create_directory_symlink(outside, data / "dirlink");
  ServerConfig c = test_config();
  c.phantoms = false;
  c.data = data;
  Running run(c);
  auto status = [&](const std::string& path) {
    auto r = run.post("/v1/volumes", {{"path", path}});
    EXPECT_EQ(json::parse(r->body)["field"].is_null() ? "" : json::parse(r->body)["field"].get<std::string>(),
              r->status >= 400 ? "path" : "");
    return r->status;
  };
  EXPECT_EQ(status("../outside/secret.nii"), 403);
  EXPECT_EQ(status("sub/../../outside/secret.nii"), 403);
  EXPECT_EQ(status("link.nii"), 403);
  EXPECT_EQ(status("dirlink/secret.nii"), 403);
  EXPECT_EQ(status((outside / "secret.nii").string()), 400);
  EXPECT_EQ(status("sub/none.nii"), 404);
  auto ok = run.post("/v1/volumes", {{"path", "sub/cone.nii"}});
  ASSERT_TRUE(ok->status == 202 || ok->status == 200) << ok->body;  // 200 when already loaded
  const std::string id = json::parse(ok->body)["id"];
  const json v = run.wait_ready(id);
  EXPECT_EQ(v["status"], "ready");
  EXPECT_EQ(v["dims"], json({32, 32, 32}));
  // The same path again: the same id; nothing was written into data/.
  EXPECT_EQ(json::parse(run.post("/v1/volumes", {{"path", "sub/./cone.nii"}})->body)["id"], id);
  std::vector<fs::path> files;
  for (const auto& e : fs::recursive_directory_iterator(data)) files.push_back(e.path());
  EXPECT_EQ(files.size(), 4u);  // sub, sub/cone.nii, link.nii, dirlink
  // Unknown keys are refused, and Orthanc is not available in this build.
  auto unknown = run.post("/v1/volumes", {{"file", "x"}});
  EXPECT_EQ(unknown->status, 400);
  EXPECT_EQ(json::parse(unknown->body)["field"], "file");
}

TEST(ServerData, NoDataFolderRefusesPaths) {
  ServerConfig c = test_config();
  Running run(c);
  auto r = run.post("/v1/volumes", {{"path", "a.nii"}});
  EXPECT_EQ(r->status, 403);
}

TEST(ServerAuth, BearerTokenRequiredOnTheApi) {
  ServerConfig c = test_config();
  c.token = "s3cret-token";
  Running run(c);
  auto none = run.client->Get("/v1/volumes");
  EXPECT_EQ(none->status, 401);
  EXPECT_EQ(json::parse(none->body)["field"], "Authorization");
  EXPECT_EQ(run.client->Get("/v1/metrics", {{"Authorization", "Bearer wrong-token!"}})->status, 401);
  EXPECT_EQ(run.client->Get("/v1/volumes", {{"Authorization", "Bearer s3cret-token"}})->status, 200);
  EXPECT_EQ(run.post("/v1/renders", with_volume(kScene))->status, 401);
  // The viewer page carries no data; it reads the token from its URL.
  EXPECT_EQ(run.client->Get("/")->status, 200);
}

TEST(ServerConfigJson, StrictKeysAndRanges) {
  ServerConfig c;
  apply_config_json(R"({"port": 0, "bind": "127.0.0.1", "render_cache_mb": 3, "max_queue": 2})", &c, "cfg.json");
  EXPECT_EQ(c.port, 0);
  EXPECT_EQ(c.render_cache_bytes, 3 << 20);
  EXPECT_EQ(c.max_queue, 2);
  try {
    apply_config_json(R"({"prot": 1})", &c, "cfg.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("cfg.json: prot: unknown key"), std::string::npos);
  }
  EXPECT_THROW(apply_config_json(R"({"max_image": 5000})", &c, "x"), std::invalid_argument);
  EXPECT_THROW(apply_config_json(R"({"port": "80"})", &c, "x"), std::invalid_argument);
  EXPECT_THROW(apply_config_json("[1]", &c, "x"), std::invalid_argument);
}

TEST(ServerPaths, Confine) {
  const fs::path root = testing::scratch_dir("server_paths");
  fs::create_directories(root / "d");
  write_file(root / "d" / "f", "x");
  fs::path out;
  EXPECT_EQ(confine(root / "d", "f", &out), PathCheck::Ok);
  EXPECT_EQ(out, fs::weakly_canonical(root / "d" / "f"));
  EXPECT_EQ(confine(root / "d" / "", "f", &out), PathCheck::Ok);
  EXPECT_EQ(confine(root / "d", "", &out), PathCheck::Invalid);
  EXPECT_EQ(confine(root / "d", "/etc/passwd", &out), PathCheck::Invalid);
  EXPECT_EQ(confine(root / "d", "..", &out), PathCheck::Outside);
  EXPECT_EQ(confine(root / "d", "../d2/f", &out), PathCheck::Outside);
  EXPECT_EQ(confine(root / "d", "g", &out), PathCheck::Missing);
}

TEST(ServerCache, EvictsLeastRecentlyUsedByBytes) {
  LruCache<int> cache(100);
  cache.put("a", 1, 40);
  cache.put("b", 2, 40);
  int v = 0;
  EXPECT_TRUE(cache.get("a", &v));  // a is now the most recent
  EXPECT_EQ(v, 1);
  cache.put("c", 3, 40);  // 120 > 100: b goes
  EXPECT_FALSE(cache.get("b", &v));
  EXPECT_TRUE(cache.get("c", &v));
  cache.put("huge", 4, 101);  // larger than the budget: not kept
  EXPECT_FALSE(cache.get("huge", &v));
  const CacheCounters c = cache.counters();
  EXPECT_EQ(c.hits, 2);
  EXPECT_EQ(c.misses, 2);
  EXPECT_EQ(c.evictions, 1);
  EXPECT_EQ(c.bytes, 80);
  EXPECT_EQ(c.entries, 2);
}

TEST(ServerQueue, LatestWinsAndBoundedQueue) {
  RenderQueue queue(1, 2);
  std::mutex m;
  std::condition_variable cv;
  bool started = false, release = false;
  std::vector<std::string> ran, cancelled;
  auto job = [&](const std::string& name) {
    return std::make_pair(
        std::function<void()>([&, name] {
          std::lock_guard lock(m);
          ran.push_back(name);
        }),
        std::function<void()>([&, name] {
          std::lock_guard lock(m);
          cancelled.push_back(name);
        }));
  };
  // Occupy the only worker until released.
  ASSERT_TRUE(queue.submit("", [&] {
    std::unique_lock lock(m);
    started = true;
    cv.notify_all();
    cv.wait(lock, [&] { return release; });
  }, [] {}));
  {
    std::unique_lock lock(m);
    cv.wait(lock, [&] { return started; });
  }
  auto [a1, a1c] = job("a1");
  auto [a2, a2c] = job("a2");
  auto [b1, b1c] = job("b1");
  auto [c1, c1c] = job("c1");
  EXPECT_TRUE(queue.submit("a", a1, a1c));
  EXPECT_TRUE(queue.submit("a", a2, a2c));  // supersedes a1
  EXPECT_TRUE(queue.submit("b", b1, b1c));
  EXPECT_FALSE(queue.submit("c", c1, c1c));  // two pending: full
  QueueCounters q = queue.counters();
  EXPECT_EQ(q.pending, 2);
  EXPECT_EQ(q.superseded, 1);
  EXPECT_EQ(q.rejected, 1);
  {
    std::lock_guard lock(m);
    release = true;
  }
  cv.notify_all();
  for (int i = 0; i < 1000 && queue.counters().completed < 3; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  std::lock_guard lock(m);
  EXPECT_EQ(ran, (std::vector<std::string>{"a2", "b1"}));
  EXPECT_EQ(cancelled, (std::vector<std::string>{"a1"}));
}

TEST(ServerComposite, DefaultsReproduceShadeExactly) {
  const Grid grid = Grid::from_volume(make_phantom("cone"));
  Scene scene = default_scene(grid, 0.5f);
  scene.width = 50;
  scene.height = 30;
  scene.camera.projection = Projection::Perspective;
  scene.camera.position = {70, 60, -20};
  scene.camera.look_at = {16, 16, 16};
  scene.camera.up = {0, 0, 1};
  Tissue outer, inner;
  outer.iso = 0.3f;
  outer.color = {0.2, 0.6, 1.0};
  inner.iso = 0.8f;
  inner.color = {1.0, 0.5, 0.2};
  scene.tissues = {outer, inner};
  const Renderer renderer(grid, scene);
  const Frame frame = renderer.render();
  const Image8 want = shade(frame, renderer);
  const Image8 got = composite(frame, scene, default_composite(scene));
  EXPECT_EQ(got.pixels, want.pixels);
  // A light from the camera's position, given explicitly as camera-space
  // +z, equals the head light for an orthographic camera.
  Scene ortho = scene;
  ortho.camera.projection = Projection::Orthographic;
  ortho.camera.height_mm = 60;
  const Renderer r2(grid, ortho);
  const Frame f2 = r2.render();
  CompositeParams p = default_composite(ortho);
  p.light = std::array<double, 3>{0, 0, 1};
  const Image8 lit = composite(f2, ortho, p);
  const Image8 head = shade(f2, r2);
  int max_diff = 0;
  for (std::size_t i = 0; i < lit.pixels.size(); ++i)
    max_diff = std::max(max_diff, std::abs(int(lit.pixels[i]) - int(head.pixels[i])));
  EXPECT_LE(max_diff, 1);  // rounding of two algebraically equal forms
}

}  // namespace
}  // namespace isocast::server
