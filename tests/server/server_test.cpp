// The rendering service in-process on 127.0.0.1 (any free port), driven with
// httplib::Client: every endpoint, the caches, the refusals.
#include <gtest/gtest.h>
#include <httplib.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <future>
#include <limits>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "io/image_io.h"
#include "io/load.h"
#include "render/composite.h"
#include "render/layers.h"
#include "render/projection.h"
#include "render/projection_json.h"
#include "render/range_tree.h"
#include "render/scene_json.h"
#include "render/shell.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/lru_cache.h"
#include "server/paths.h"
#include "server/render_queue.h"
#include "server/server.h"
#include "tests/server/running.h"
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

// The cone phantom (32^3, world = index) rendered in-process as the server
// should: default scene over the grid, then the request's fields.
struct Reference {
  Grid grid = Grid::from_volume(make_phantom("cone"));
  Scene scene(const json& fields) const {
    return parse_scene(fields.dump(), default_scene(grid, default_iso(grid)));
  }
  // The deferred pipeline in-process: layers, then the compositor (no cut
  // faces in these scenes, so no field).
  LayerFrame layers(const Scene& s) const { return LayerRenderer(grid, s).render(); }
  std::vector<std::uint8_t> png(const Scene& s, int level) const {
    return encode_png(Compositor().composite(layers(s), s), level);
  }
};

const json kScene = {{"width", 48}, {"height", 40}, {"tissues", {{{"iso", 0.5}, {"color", {0.9, 0.8, 0.7}}}}}};

json with_volume(json scene, const std::string& volume = "cone") {
  scene["volume"] = volume;
  return scene;
}

class ServerTest : public PhantomServerTest {
 protected:
  Reference ref;
};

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
  // The same bytes as layers + compositor + PNG level 6 in-process.
  EXPECT_EQ(bytes_of(r->body), ref.png(ref.scene(kScene), 6));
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
  EXPECT_EQ(bytes_of(r->body), ref.png(scene, 1));
}

TEST_F(ServerTest, DepthExrIsTheNearestKeptVisibleCrossingBitForBit) {
  // Two tissues, two layers, a cut plane through the cone: depth.exr is per
  // pixel the nearest first kept crossing of the visible tissues.
  const json scene = {{"width", 40}, {"height", 36}, {"layers", 2},
                      {"camera", {{"projection", "perspective"}, {"position", {60, -40, 50}},
                                  {"look_at", {16, 16, 16}}, {"up", {0, 0, 1}}, {"fov_deg", 40}}},
                      {"cut_planes", {{{"point", {16, 16, 20}}, {"normal", {0, 0, 1}}, {"face", "none"}}}},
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
  const Scene sc = ref.scene(scene);
  const LayerFrame f = ref.layers(sc);
  const std::size_t n = f.pixels();
  std::vector<float> want(n, std::numeric_limits<float>::infinity());
  const Camera camera(sc.camera, sc.width, sc.height);
  int finite = 0;
  for (std::size_t i = 0; i < n; ++i) {
    for (const LayerBuffers& b : f.tissues)
      if (b.count[i] > 0) want[i] = std::min(want[i], b.depth[i]);
    finite += std::isfinite(want[i]);
    // Every kept crossing lies on the kept side of the cut plane (z <= 20).
    const Ray ray = camera.ray(static_cast<int>(i % 40), static_cast<int>(i / 40));
    if (std::isfinite(want[i])) {
      EXPECT_LE(ray.origin.z + want[i] * ray.dir.z, 20 + 1e-3);
    }
  }
  EXPECT_GT(finite, 100);  // the cone is in view
  ASSERT_EQ(got.size(), want.size());
  EXPECT_EQ(std::memcmp(got.data(), want.data(), want.size() * sizeof(float)), 0);
  // One tissue's layer, and the depth at one pixel.
  auto one = running->client->Get("/v1/renders/" + id + "/depth.exr?tissue=1");
  const std::vector<float> layer =
      read_depth_exr(write_file(testing::scratch_dir("server_exr1") / "d.exr", one->body), &w, &h);
  for (std::size_t i = 0; i < n; ++i)
    EXPECT_EQ(layer[i], f.tissues[1].count[i] > 0 ? f.tissues[1].depth[i] : std::numeric_limits<float>::infinity());
  int checked = 0;
  for (std::size_t i = 0; i < n && checked < 3; ++i) {
    if (!std::isfinite(want[i])) continue;
    const int x = static_cast<int>(i % 40), y = static_cast<int>(i / 40);
    auto p = running->client->Get("/v1/renders/" + id + "/depth?x=" + std::to_string(x) + "&y=" + std::to_string(y));
    ASSERT_EQ(p->status, 200);
    const json j = json::parse(p->body);
    EXPECT_EQ(j["depth_mm"].get<float>(), want[i]);
    const int t = j["tissue"].get<int>();
    EXPECT_EQ(f.tissues[t].depth[i], want[i]);
    const Ray ray = camera.ray(x, y);
    EXPECT_NEAR(j["point"][0].get<double>(), ray.origin.x + want[i] * ray.dir.x, 1e-9);
    ++checked;
    i += 97;
  }
  EXPECT_EQ(checked, 3);
  // Nothing hit: nulls.
  const auto miss = std::find_if(want.begin(), want.end(), [](float d) { return !std::isfinite(d); }) - want.begin();
  ASSERT_LT(static_cast<std::size_t>(miss), n);
  const json corner = json::parse(running->client
                                      ->Get("/v1/renders/" + id + "/depth?x=" + std::to_string(miss % 40) +
                                            "&y=" + std::to_string(miss / 40))
                                      ->body);
  EXPECT_TRUE(corner["depth_mm"].is_null());
  EXPECT_TRUE(corner["point"].is_null());
  EXPECT_EQ(running->client->Get("/v1/renders/" + id + "/depth?x=40&y=0")->status, 400);
  EXPECT_EQ(running->client->Get("/v1/renders/" + id + "/depth.exr?tissue=2")->status, 400);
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

TEST_F(ServerTest, CompositeAppliesTheChangesWithoutCastingARay) {
  auto r = running->post("/v1/renders", with_volume(kScene));
  ASSERT_EQ(r->status, 200);
  const std::string id = r->get_header_value("X-Render-Id");
  const json before = running->metrics();
  // No changes: the render's own image, byte for byte.
  auto same = running->post("/v1/renders/" + id + "/composite", json::object());
  ASSERT_EQ(same->status, 200) << same->body;
  EXPECT_EQ(same->body, r->body);
  EXPECT_EQ(same->get_header_value("X-Rays-Cast"), "0");
  EXPECT_FALSE(same->get_header_value("X-Composite-Ms").empty());
  // A pure red tissue without specular under a directional light: the
  // changes JSON of `isocast composite --changes`, equal to the in-process
  // compositor over the same layers.
  const json look = {{"tissues", {{{"color", {1, 0, 0}}, {"shading", {{"specular", 0}}}}}},
                     {"light", {{"type", "directional"}, {"direction", {-1, -1, 1}}}}};
  auto red = running->post("/v1/renders/" + id + "/composite", look);
  ASSERT_EQ(red->status, 200) << red->body;
  EXPECT_EQ(red->get_header_value("X-Render-Id"), id);
  EXPECT_EQ(red->get_header_value("X-Rays-Cast"), "0");
  const Scene base = ref.scene(kScene);
  const Scene changed = apply_changes(base, look.dump());
  EXPECT_EQ(bytes_of(red->body), encode_png(Compositor().composite(ref.layers(base), changed), 6));
  const Image8 img = read_png(write_file(testing::scratch_dir("server_composite") / "c.png", red->body));
  ASSERT_EQ(img.channels, 4);
  int lit = 0;
  for (std::size_t p = 0; p < img.pixels.size(); p += 4) {
    EXPECT_EQ(img.pixels[p + 1], 0);  // no specular: no green, no blue
    EXPECT_EQ(img.pixels[p + 2], 0);
    lit += img.pixels[p] > 0;
  }
  EXPECT_GT(lit, 100);
  // Hidden tissue: transparent black everywhere.
  auto hidden = running->post("/v1/renders/" + id + "/composite", {{"tissues", {{{"visible", false}}}}});
  const Image8 black = read_png(write_file(testing::scratch_dir("server_hidden") / "h.png", hidden->body));
  EXPECT_TRUE(std::all_of(black.pixels.begin(), black.pixels.end(), [](std::uint8_t v) { return v == 0; }));
  // Half opacity: alpha 128 where the tissue is hit.
  auto half = running->post("/v1/renders/" + id + "/composite", {{"tissues", {{{"opacity", 0.5}}}}});
  const Image8 glass = read_png(write_file(testing::scratch_dir("server_half") / "o.png", half->body));
  int alpha_half = 0;
  for (std::size_t p = 3; p < glass.pixels.size(); p += 4) alpha_half += glass.pixels[p] == 128;
  EXPECT_EQ(alpha_half, lit);
  const json after = running->metrics();
  EXPECT_EQ(after["rays_cast_total"], before["rays_cast_total"]);
  EXPECT_EQ(after["composites_total"].get<int>(), before["composites_total"].get<int>() + 4);
  // Unknown keys, a bad value and too many tissues: 400 naming them.
  auto field = [&](const json& body) {
    auto b = running->post("/v1/renders/" + id + "/composite", body);
    EXPECT_EQ(b->status, 400) << body.dump();
    return json::parse(b->body)["field"];
  };
  EXPECT_EQ(field({{"lihgt", {{"type", "head"}}}}), "lihgt");
  EXPECT_EQ(field({{"tissues", {{{"opacity", 2}}}}}), "tissues[0].opacity");
  EXPECT_EQ(field({{"tissues", {json::object(), json::object()}}}), "tissues");
  EXPECT_EQ(field({{"light", {{"type", "sun"}}}}), "light.type");
  EXPECT_EQ(field({{"quality", "best"}}), "quality");
}

TEST_F(ServerTest, CompositeWithANewCutPlaneCastsOnlyTheMissingLayers) {
  const json scene = {{"width", 32}, {"height", 32}, {"layers", 1}, {"tissues", {{{"iso", 0.5}}}}};
  auto r = running->post("/v1/renders", with_volume(scene));
  ASSERT_EQ(r->status, 200) << r->body;
  const std::string id = r->get_header_value("X-Render-Id");
  // A plane removing the front half (towards the anterior camera, -y).
  const json cut = {{"cut_planes", {{{"point", {16, 16, 16}}, {"normal", {0, -1, 0}}, {"face", "flat"}}}}};
  const Scene base = ref.scene(scene), changed = apply_changes(base, cut.dump());
  LayerFrame frame = ref.layers(base);
  const std::size_t missing = missing_layers(frame, changed).size();
  ASSERT_GT(missing, 0u);
  const json before = running->metrics();
  auto c = running->post("/v1/renders/" + id + "/composite", cut);
  ASSERT_EQ(c->status, 200) << c->body;
  EXPECT_EQ(c->get_header_value("X-Rays-Cast"), std::to_string(missing));
  const json after = running->metrics();
  EXPECT_EQ(after["rays_cast_total"].get<std::int64_t>(),
            before["rays_cast_total"].get<std::int64_t>() + static_cast<std::int64_t>(missing));
  EXPECT_EQ(after["renders_total"], before["renders_total"]);
  // The image: the in-process re-cast of those pairs, composited with the
  // cut face (the field of the scene's filter).
  const LayerRenderer renderer(ref.grid, base);
  EXPECT_EQ(renderer.update(&frame, changed), static_cast<std::int64_t>(missing));
  const auto filter = make_filter(base.filter);
  const Field field(ref.grid, *filter);
  EXPECT_EQ(bytes_of(c->body), encode_png(Compositor(&field).composite(frame, changed), 6));
  // The stored render is unchanged: no changes still gives its PNG.
  EXPECT_EQ(running->post("/v1/renders/" + id + "/composite", json::object())->body, r->body);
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
  // A number beyond double is nlohmann's out_of_range, not a parse_error: still a 400.
  auto overflow = running->client->Post("/v1/renders", "{\"volume\": \"cone\", \"width\": 1e400}",
                                        "application/json");
  EXPECT_EQ(overflow->status, 400);
  EXPECT_EQ(json::parse(overflow->body)["field"], "body");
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
  // The shell renders use: inclusive of samples equal to iso.
  const Shell shell = Shell::build_inclusive(ref.grid, *make_filter("trilinear"), {0.25f});
  EXPECT_EQ(ja["cells"], 31 * 31 * 31);
  EXPECT_EQ(ja["cells_in_shell"], shell.stats().cells_in_shell);
  EXPECT_EQ(jb["cells_in_shell"], shell.stats().cells_in_shell);
  EXPECT_EQ(ja["bytes"], shell.stats().bytes);
  EXPECT_EQ(ja["key"], jb["key"]);
  const json after = running->metrics();
  EXPECT_EQ(after["shell_cache"]["hits"].get<int>(), before["shell_cache"]["hits"].get<int>() + 1);
  EXPECT_EQ(after["shells_built_total"].get<int>(), before["shells_built_total"].get<int>() + 1);
  EXPECT_EQ(after["shell_cache"]["bytes"].get<std::int64_t>(),
            before["shell_cache"]["bytes"].get<std::int64_t>() + shell.stats().bytes);
  // A render of that iso-value and filter uses the cached shell: none built.
  const json scene = {{"volume", "cone"}, {"width", 20}, {"height", 20}, {"tissues", {{{"iso", 0.25}}}}};
  auto rendered = running->post("/v1/renders", scene);
  ASSERT_EQ(rendered->status, 200) << rendered->body;
  EXPECT_EQ(running->metrics()["shells_built_total"], after["shells_built_total"]);
  // A wider filter and an interval are other keys.
  auto c = running->post("/v1/shells", {{"volume", "cone"}, {"iso", 0.25}, {"filter", "catmull-rom"}});
  EXPECT_FALSE(json::parse(c->body)["cached"].get<bool>());
  auto d = running->post("/v1/shells", {{"volume", "cone"}, {"iso", 0.25}, {"iso_high", 0.75}});
  ASSERT_EQ(d->status, 200) << d->body;
  EXPECT_FALSE(json::parse(d->body)["cached"].get<bool>());
  EXPECT_EQ(json::parse(d->body)["cells_in_shell"],
            Shell::build_inclusive(ref.grid, *make_filter("trilinear"), {0.25f, 0.75f}).stats().cells_in_shell);
  auto bad = running->post("/v1/shells", {{"volume", "cone"}, {"iso", 0.25}, {"filter", "nope"}});
  EXPECT_EQ(bad->status, 400);
  EXPECT_EQ(json::parse(bad->body)["field"], "filter");
  auto low = running->post("/v1/shells", {{"volume", "cone"}, {"iso", 0.25}, {"iso_high", 0.1}});
  EXPECT_EQ(json::parse(low->body)["field"], "iso_high");
}

TEST_F(ServerTest, ANewCameraOnTheSameVolumeAndIsoBuildsNoShell) {
  json scene = {{"volume", "cone"}, {"width", 24}, {"height", 24}, {"tissues", {{{"iso", 0.4}}, {{"iso", 0.6}}}}};
  auto first = running->post("/v1/renders", scene);
  ASSERT_EQ(first->status, 200) << first->body;
  const json after_first = running->metrics();
  scene["camera"] = {{"projection", "perspective"}, {"position", {-30, 50, 40}}, {"look_at", {16, 16, 16}},
                     {"up", {0, 0, 1}}, {"fov_deg", 35}};
  auto second = running->post("/v1/renders", scene);
  ASSERT_EQ(second->status, 200) << second->body;
  EXPECT_EQ(second->get_header_value("X-Cache"), "miss");
  EXPECT_NE(second->body, first->body);
  const json after = running->metrics();
  EXPECT_EQ(after["shells_built_total"], after_first["shells_built_total"]);
  EXPECT_EQ(after["renders_total"].get<int>(), after_first["renders_total"].get<int>() + 1);
  const json meta = json::parse(running->client->Get("/v1/renders/" + second->get_header_value("X-Render-Id"))->body);
  EXPECT_EQ(meta["stats"]["shells_built"], 0);
  // And it is the same image as building the shells afresh.
  json fields = scene;
  fields.erase("volume");
  EXPECT_EQ(bytes_of(second->body), ref.png(ref.scene(fields), 6));
}

TEST_F(ServerTest, ProjectionsAnswerTheWindowedImageCachedByContent) {
  const json v = running->wait_ready("cone");
  std::optional<Window> volume_window;
  if (v.contains("window")) volume_window = Window{v["window"]["center"], v["window"]["width"]};
  const json mip = {{"mode", "mip"}, {"width", 36}, {"height", 28}};
  json req = mip;
  req["volume"] = "cone";
  const json before = running->metrics();
  auto r = running->post("/v1/projections", req);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(r->get_header_value("Content-Type"), "image/png");
  EXPECT_EQ(r->get_header_value("X-Cache"), "miss");
  EXPECT_FALSE(r->get_header_value("X-Projection-Ms").empty());
  // The same bytes as the projection in-process, through the default window.
  const ProjectionSpec spec = parse_projection(mip.dump(), ref.grid);
  const ProjectionResult want = project(ref.grid, spec);
  EXPECT_EQ(bytes_of(r->body), encode_png(to_grey(want, default_window(ref.grid, volume_window)), 6));
  EXPECT_EQ(running->metrics()["rays_cast_total"].get<std::int64_t>(),
            before["rays_cast_total"].get<std::int64_t>() + want.stats.rays);
  // Again: a cache hit with the same bytes and ETag; If-None-Match: 304.
  auto again = running->post("/v1/projections", req);
  EXPECT_EQ(again->get_header_value("X-Cache"), "hit");
  EXPECT_EQ(again->body, r->body);
  const std::string etag = r->get_header_value("ETag");
  ASSERT_FALSE(etag.empty());
  EXPECT_EQ(again->get_header_value("ETag"), etag);
  EXPECT_EQ(running->post("/v1/projections", req, {{"If-None-Match", etag}})->status, 304);
  EXPECT_EQ(running->metrics()["projections_total"].get<int>(), before["projections_total"].get<int>() + 1);
  // Interactive MPR: half the pixels over the same plane extent, level 1.
  const json mpr = {{"mode", "mpr"}, {"width", 40}, {"height", 30}, {"window", {{"lo", 0}, {"hi", 1}}},
                    {"plane", {{"orientation", "coronal"}, {"pixel_mm", 0.5}}}};
  json ireq = mpr;
  ireq["volume"] = "cone";
  ireq["quality"] = "interactive";
  auto small = running->post("/v1/projections", ireq);
  ASSERT_EQ(small->status, 200) << small->body;
  ProjectionSpec half = parse_projection(mpr.dump(), ref.grid);
  half.width = 20;
  half.height = 15;
  half.plane.pixel_mm = 1.0;
  EXPECT_EQ(bytes_of(small->body), encode_png(to_grey(project(ref.grid, half), *half.window), 1));
  // Refusals name the field.
  auto field = [&](json body) {
    body["volume"] = "cone";
    auto b = running->post("/v1/projections", body);
    EXPECT_EQ(b->status, 400) << body.dump();
    return json::parse(b->body)["field"];
  };
  EXPECT_EQ(field({{"mode", "mip"}, {"plane", {{"orientation", "axial"}}}}), "plane");
  EXPECT_EQ(field({{"mode", "cvp"}}), "threshold");
  EXPECT_EQ(field({{"mode", "mip"}, {"width", 5000}}), "width");
  EXPECT_EQ(field({{"mode", "mip"}, {"quality", "best"}}), "quality");
  EXPECT_EQ(running->post("/v1/projections", mip)->status, 400);  // no volume
}

// MIP/MinIP/CVP skip with the volume's range tree for the filter, prepared
// once in its pipeline (as renders use it) and counted in its memory, not
// built per request. A service of its own: nothing else prepared the cone.
TEST(ServerProjections, SkipWithTheVolumesRangeTreeBuiltOnce) {
  Running own(test_config());
  own.wait_ready("cone");
  const Reference ref;
  auto memory = [&] {
    const json v = json::parse(own.client->Get("/v1/volumes/cone")->body);
    return v["memory_bytes"].get<std::int64_t>();
  };
  const std::int64_t samples = memory();
  // MPR reads the samples: nothing is prepared.
  json mpr = {{"volume", "cone"}, {"mode", "mpr"}, {"width", 20}, {"height", 20}};
  ASSERT_EQ(own.post("/v1/projections", mpr)->status, 200);
  EXPECT_EQ(memory(), samples);
  const auto filter = make_filter(FilterSpec{"catmull-rom"});
  const std::int64_t tree = RangeTree::build(ref.grid, *filter).stats().bytes;
  ASSERT_GT(tree, 0);
  json mip = {{"volume", "cone"}, {"mode", "mip"}, {"width", 24}, {"height", 20}, {"filter", {{"name", "catmull-rom"}}}};
  auto r = own.post("/v1/projections", mip);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(memory(), samples + tree);
  // Another view (a cache miss) and CVP reuse it: no second tree.
  mip["width"] = 30;
  ASSERT_EQ(own.post("/v1/projections", mip)->get_header_value("X-Cache"), "miss");
  json cvp = mip;
  cvp["mode"] = "cvp";
  cvp["threshold"] = 0.5;
  ASSERT_EQ(own.post("/v1/projections", cvp)->status, 200);
  EXPECT_EQ(memory(), samples + tree);
  // The image is the one built with a tree of its own, in-process.
  mip.erase("volume");
  const ProjectionSpec spec = parse_projection(mip.dump(), ref.grid);
  mip["volume"] = "cone";
  const ProjectionResult want = project(ref.grid, spec);
  const json v = json::parse(own.client->Get("/v1/volumes/cone")->body);
  std::optional<Window> volume_window;
  if (v.contains("window")) volume_window = Window{v["window"]["center"], v["window"]["width"]};
  EXPECT_EQ(bytes_of(own.post("/v1/projections", mip)->body),
            encode_png(to_grey(want, default_window(ref.grid, volume_window)), 6));
}

TEST_F(ServerTest, InvalidUtf8InAPathGetsAJsonErrorAndTheServerGoesOn) {
  // The 404 body quotes the path: its bytes are replaced (U+FFFD), not fatal.
  auto r = running->client->Get("/v1/\xF5\xF5nope");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 404);
  const json e = json::parse(r->body);
  EXPECT_NE(e["error"].get<std::string>().find("\xEF\xBF\xBD"), std::string::npos) << r->body;
  EXPECT_EQ(running->client->Get("/v1/metrics")->status, 200);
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

// ---------------------------------------------------------------------------
// Disconnects and draining, with the render workers held so that jobs wait.

// Sends one HTTP request over a plain socket and returns the socket, open.
int send_raw(int port, const std::string& path, const std::string& body) {
  const int s = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    close(s);
    return -1;
  }
  const std::string req = "POST " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n" +
                          "Content-Length: " + std::to_string(body.size()) + "\r\n\r\n" + body;
  if (write(s, req.data(), req.size()) != static_cast<ssize_t>(req.size())) {
    close(s);
    return -1;
  }
  return s;
}

bool can_connect(int port) {
  const int s = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  const bool ok = connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  close(s);
  return ok;
}

// Polls the metrics until pred holds (bounded: 10 s).
bool eventually(Running& run, const std::function<bool(const json&)>& pred) {
  for (int i = 0; i < 500; ++i) {
    if (pred(run.metrics())) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

TEST(ServerFlight, AClientThatDisconnectsWhilePendingFreesItsJob) {
  Running run(test_config());
  run.wait_ready("cone");
  const json scene = with_volume({{"width", 30}, {"height", 30}, {"tissues", {{{"iso", 0.45}}}}});
  {
    auto hold = run.server.hold_render_workers();
    const int s = send_raw(run.server.port(), "/v1/renders", scene.dump());
    ASSERT_GE(s, 0);
    ASSERT_TRUE(eventually(run, [](const json& m) { return m["queue"]["pending"] == 1; }));
    close(s);  // the client goes away while its render waits
    EXPECT_TRUE(eventually(run, [](const json& m) {
      return m["disconnects_total"] == 1 && m["queue"]["cancelled"] == 1 && m["queue"]["pending"] == 0;
    })) << run.metrics().dump();
  }
  // The dropped render never ran: asking again renders it (a miss).
  auto again = run.post("/v1/renders", scene);
  ASSERT_EQ(again->status, 200) << again->body;
  EXPECT_EQ(again->get_header_value("X-Cache"), "miss");
  const json m = run.metrics();
  EXPECT_EQ(m["renders_total"], 1);
  EXPECT_EQ(m["rays_cast_total"], 30 * 30);
}

TEST(ServerFlight, DrainLetsTheRequestInFlightAnswerAndStopsAccepting) {
  Running run(test_config());
  run.wait_ready("cone");
  const json scene = with_volume({{"width", 26}, {"height", 22}, {"tissues", {{{"iso", 0.5}}}}});
  auto hold = run.server.hold_render_workers();
  httplib::Client waiting("127.0.0.1", run.server.port());
  waiting.set_read_timeout(60, 0);
  auto answer = std::async(std::launch::async, [&] {
    return waiting.Post("/v1/renders", scene.dump(), "application/json");
  });
  ASSERT_TRUE(eventually(run, [](const json& m) { return m["queue"]["pending"] == 1; }));
  run.client.reset();  // no idle kept-alive connection of ours
  auto drained = std::async(std::launch::async, [&] { return run.server.drain(30); });
  // Listening stops at once; the request in flight waits for its render.
  bool refused = false;
  for (int i = 0; i < 200 && !refused; ++i) {
    refused = !can_connect(run.server.port());
    if (!refused) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_TRUE(refused);
  EXPECT_EQ(drained.wait_for(std::chrono::milliseconds(100)), std::future_status::timeout);
  hold.reset();  // the render runs and the request answers
  auto r = answer.get();
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Type"), "image/png");
  EXPECT_EQ(drained.get(), 1);
  EXPECT_FALSE(run.server.running());
}

TEST(ServerFlight, DrainPastItsTimeoutAnswers503AndDropsPendingRenders) {
  Running run(test_config());
  run.wait_ready("cone");
  const json scene = with_volume({{"width", 22}, {"height", 26}, {"tissues", {{{"iso", 0.5}}}}});
  auto hold = run.server.hold_render_workers();
  httplib::Client waiting("127.0.0.1", run.server.port());
  waiting.set_read_timeout(60, 0);
  auto answer = std::async(std::launch::async, [&] {
    return waiting.Post("/v1/renders", scene.dump(), "application/json");
  });
  ASSERT_TRUE(eventually(run, [](const json& m) { return m["queue"]["pending"] == 1; }));
  run.client.reset();
  EXPECT_EQ(run.server.drain(0.2), 1);
  auto r = answer.get();
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 503);
  EXPECT_NE(json::parse(r->body)["error"].get<std::string>().find("shutting down"), std::string::npos);
  hold.reset();
}

TEST(ServerQueue, CancelDropsOnlyPendingJobs) {
  RenderQueue queue(1, 4);
  std::mutex m;
  std::condition_variable cv;
  bool started = false, release = false;
  int ran = 0, cancelled = 0;
  const std::uint64_t busy = queue.submit("", [&] {
    std::unique_lock lock(m);
    started = true;
    cv.notify_all();
    cv.wait(lock, [&] { return release; });
  }, [] {});
  ASSERT_GT(busy, 0u);
  {
    std::unique_lock lock(m);
    cv.wait(lock, [&] { return started; });
  }
  auto count = [&](int* n) { return [&m, n] { std::lock_guard lock(m); ++*n; }; };
  const std::uint64_t a = queue.submit("", count(&ran), count(&cancelled));
  const std::uint64_t b = queue.submit("", count(&ran), count(&cancelled));
  const std::uint64_t c = queue.submit("", count(&ran), count(&cancelled));
  ASSERT_TRUE(a && b && c);
  EXPECT_NE(a, b);
  EXPECT_FALSE(queue.cancel(busy));  // running: left alone
  EXPECT_TRUE(queue.cancel(b));
  EXPECT_FALSE(queue.cancel(b));     // already dropped
  EXPECT_EQ(queue.counters().pending, 2);
  EXPECT_EQ(queue.cancel_all(), 2);  // a and c
  {
    std::lock_guard lock(m);
    release = true;
  }
  cv.notify_all();
  for (int i = 0; i < 1000 && queue.counters().completed < 1; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  std::lock_guard lock(m);
  EXPECT_EQ(ran, 0);
  EXPECT_EQ(cancelled, 3);
  EXPECT_EQ(queue.counters().cancelled, 3);
}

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

}  // namespace
}  // namespace isocast::server
