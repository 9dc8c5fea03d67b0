// The service renders through the pipeline façade (render/pipeline.h): its
// frames and re-cast composites equal a Pipeline's in-process byte for
// byte, for the trilinear filter (range tree only) and a wider one (cell
// shells from the shell cache); an iso change on the same volume and filter
// prepares nothing; and what the pipeline prepared counts in the volume's
// memory_bytes and the volume budget.
#include <gtest/gtest.h>
#include <httplib.h>

#include <cstdint>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/image_io.h"
#include "render/composite.h"
#include "render/pipeline.h"
#include "render/range_tree.h"
#include "render/scene_json.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/volume_store.h"
#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;

std::vector<std::uint8_t> bytes_of(const std::string& s) { return {s.begin(), s.end()}; }

struct Facade {
  std::shared_ptr<const Grid> grid = std::make_shared<const Grid>(Grid::from_volume(make_phantom("cone")));
  Pipeline pipeline{grid};
  Scene scene(const json& fields) const {
    return parse_scene(fields.dump(), default_scene(*grid, default_iso(*grid)));
  }
  std::vector<std::uint8_t> png(const Scene& s) {
    Image8 image;
    pipeline.render(s, &image, 2);
    return encode_png(image, 6);  // "still"
  }
};

// Two tissues, two layers, an oblique perspective camera and a cut plane
// drawing a face (the compositor samples the prepared field).
json scene_fields(const std::string& filter) {
  return {{"width", 40},
          {"height", 36},
          {"layers", 2},
          {"filter", filter},
          {"camera",
           {{"projection", "perspective"}, {"position", {-30, -45, 38}}, {"look_at", {16, 16, 16}},
            {"up", {0, 0, 1}}, {"fov_deg", 40}}},
          {"cut_planes", {{{"point", {16, 16, 22}}, {"normal", {0, 0, 1}}, {"face", "flat"}}}},
          {"tissues", {{{"iso", 0.45}, {"color", {0.9, 0.7, 0.6}}, {"opacity", 0.5}}, {{"iso", 0.7}}}}};
}

json with_volume(json fields) {
  fields["volume"] = "cone";
  return fields;
}

TEST(PipelineService, FramesEqualThePipelinesByteForByte) {
  Running run(test_config());
  ASSERT_EQ(run.wait_ready("cone")["status"], "ready");
  Facade facade;
  for (const char* filter : {"trilinear", "catmull-rom"}) {
    const json fields = scene_fields(filter);
    const json before = run.metrics();
    auto r = run.post("/v1/renders", with_volume(fields));
    ASSERT_EQ(r->status, 200) << r->body;
    const Scene s = facade.scene(fields);
    EXPECT_EQ(bytes_of(r->body), facade.png(s)) << filter;
    const json meta = json::parse(run.client->Get("/v1/renders/" + r->get_header_value("X-Render-Id"))->body);
    // The trilinear filter needs no shell (the tree and the cell corners);
    // a wider one one per tissue, from the shell cache.
    const int want_shells = std::string(filter) == "trilinear" ? 0 : 2;
    EXPECT_EQ(meta["stats"]["shells_built"], want_shells) << filter;
    EXPECT_EQ(run.metrics()["shells_built_total"].get<int>(), before["shells_built_total"].get<int>() + want_shells);
    EXPECT_GT(meta["stats"]["prepare_ms"].get<double>(), 0) << filter;  // first render of this filter

    // A new camera and iso-value on the same filter: nothing prepared,
    // no shell built for the unchanged tissue; still the façade's frame.
    json moved = fields;
    moved["camera"]["position"] = {50, -20, 30};
    moved["tissues"][1]["iso"] = 0.6;
    auto m = run.post("/v1/renders", with_volume(moved));
    ASSERT_EQ(m->status, 200) << m->body;
    EXPECT_EQ(bytes_of(m->body), facade.png(facade.scene(moved))) << filter;
    const json mmeta = json::parse(run.client->Get("/v1/renders/" + m->get_header_value("X-Render-Id"))->body);
    EXPECT_EQ(mmeta["stats"]["prepare_ms"], 0.0) << filter;
    EXPECT_EQ(mmeta["stats"]["shells_built"], want_shells / 2) << filter;

    // A re-cast composite (the plane moved forward past the kept layers)
    // equals the façade's update of the same pairs, composited.
    const json cut = {{"cut_planes", {{{"point", {16, 16, 8}}, {"normal", {0, 0, 1}}, {"face", "flat"}}}}};
    const Scene changed = apply_changes(s, cut.dump());
    LayerFrame frame = facade.pipeline.layers(s)->render(2);
    const std::int64_t missing = facade.pipeline.layers(s)->update(&frame, changed, 2);
    ASSERT_GT(missing, 0) << filter;
    auto c = run.post("/v1/renders/" + r->get_header_value("X-Render-Id") + "/composite", cut);
    ASSERT_EQ(c->status, 200) << c->body;
    EXPECT_EQ(c->get_header_value("X-Rays-Cast"), std::to_string(missing)) << filter;
    const Compositor compositor(facade.pipeline.prepare(s.filter)->field.get());
    EXPECT_EQ(bytes_of(c->body), encode_png(compositor.composite(frame, changed), 6)) << filter;
  }
  // Memory: the samples and one range tree per filter prepared.
  std::uint64_t trees = 0;
  for (const char* filter : {"trilinear", "catmull-rom"})
    trees += static_cast<std::uint64_t>(
        RangeTree::build(*facade.grid, *make_filter(facade.scene(scene_fields(filter)).filter)).stats().bytes);
  EXPECT_EQ(facade.pipeline.memory_bytes(), trees);
  const json v = json::parse(run.client->Get("/v1/volumes/cone")->body);
  EXPECT_EQ(v["memory_bytes"].get<std::uint64_t>(), grid_bytes(*facade.grid) + trees) << v.dump();
  EXPECT_EQ(run.metrics()["volumes"]["bytes_by_id"]["cone"].get<std::uint64_t>(), grid_bytes(*facade.grid) + trees);
}

// The budget counts the pipeline: two phantoms fill volume_cache_mb to the
// byte; the first render of one prepares its range tree, which puts the
// ready volumes past the budget, so the other (least recently used) is
// unloaded and the rendered one keeps its samples and tree.
TEST(PipelineService, APreparedTreeCountsInTheBudget) {
  const std::uint64_t cone = grid_bytes(Grid::from_volume(make_phantom("cone")));
  const std::uint64_t voxel = grid_bytes(Grid::from_volume(make_phantom("voxel")));
  ServerConfig c = test_config();
  c.volume_cache_bytes = static_cast<std::int64_t>(cone + voxel);
  Running run(c);
  ASSERT_EQ(run.wait_ready("voxel")["status"], "ready");
  ASSERT_EQ(run.wait_ready("cone")["status"], "ready");
  json m = run.metrics();
  EXPECT_EQ(m["volumes"]["bytes"].get<std::uint64_t>(), cone + voxel) << m.dump();
  auto r = run.post("/v1/renders", {{"volume", "cone"}, {"width", 16}, {"height", 16}});
  ASSERT_EQ(r->status, 200) << r->body;
  const Grid g = Grid::from_volume(make_phantom("cone"));
  const std::uint64_t tree = static_cast<std::uint64_t>(RangeTree::build(g, *make_filter(FilterSpec{})).stats().bytes);
  m = run.metrics();
  EXPECT_EQ(m["volumes"]["bytes"].get<std::uint64_t>(), cone + tree) << m.dump();
  EXPECT_FALSE(m["volumes"]["bytes_by_id"].contains("voxel")) << m.dump();
  EXPECT_EQ(json::parse(run.client->Get("/v1/volumes/cone")->body)["memory_bytes"].get<std::uint64_t>(), cone + tree);
  // The list does not load it again (GET /v1/volumes/voxel would).
  int listed = 0;
  for (const json& v : json::parse(run.client->Get("/v1/volumes")->body))
    if (v["id"] == "voxel") {
      EXPECT_EQ(v["status"], "unloaded") << v.dump();
      ++listed;
    }
  EXPECT_EQ(listed, 1);
}

}  // namespace
}  // namespace isocast::server
