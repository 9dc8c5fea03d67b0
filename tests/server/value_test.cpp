// The routes the viewer's study browser and value probe use (issue 16):
// GET /v1/volumes/{id}/value (the sample nearest an LPS point) and the
// "folders" and "volume_files" of GET /v1/series.
#include <gtest/gtest.h>
#include <httplib.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "render/grid.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"
#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

class ValueTest : public PhantomServerTest {};

std::string query(const Vec3& p) {
  char buf[160];
  std::snprintf(buf, sizeof buf, "?x=%.17g&y=%.17g&z=%.17g", p.x, p.y, p.z);
  return buf;
}

TEST_F(ValueTest, AnswersTheNearestSampleAndItsIndex) {
  const Grid grid = Grid::from_volume(make_phantom("cone"));
  // Voxel centres and points up to 0.45 voxel off them (in index space, so
  // the nearest sample is known whatever the affine).
  const int picks[][3] = {{16, 16, 16}, {0, 0, 0}, {31, 31, 31}, {10, 20, 5}, {16, 3, 28}};
  for (const auto& p : picks)
    for (const Vec3 off : {Vec3{0, 0, 0}, Vec3{0.45, -0.45, 0.3}, Vec3{-0.3, 0.45, -0.45}}) {
      const Vec3 world = grid.to_world.transform_point(Vec3{p[0] + off.x, p[1] + off.y, p[2] + off.z});
      auto r = running->client->Get(("/v1/volumes/cone/value" + query(world)).c_str());
      ASSERT_TRUE(r);
      ASSERT_EQ(r->status, 200) << r->body;
      const json j = json::parse(r->body);
      EXPECT_EQ(j["index"], json({p[0], p[1], p[2]})) << r->body;
      EXPECT_EQ(j["value"].get<float>(), grid.at(p[0], p[1], p[2])) << r->body;
    }
}

TEST_F(ValueTest, OutsideTheGridIsNullAndABadQueryNamesItsField) {
  const Grid grid = Grid::from_volume(make_phantom("cone"));
  const Vec3 outside = grid.to_world.transform_point(Vec3{-0.6, 16, 16});
  auto r = running->client->Get(("/v1/volumes/cone/value" + query(outside)).c_str());
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(json::parse(r->body), json({{"point", {outside.x, outside.y, outside.z}}, {"index", nullptr}, {"value", nullptr}}));
  for (const auto& [q, field] : std::vector<std::pair<std::string, std::string>>{
           {"?x=1&y=2", "z"}, {"?x=1&y=abc&z=3", "y"}, {"?x=nan&y=2&z=3", "x"}, {"?x=1&y=2&z=3&w=4", "w"}}) {
    auto bad = running->client->Get(("/v1/volumes/cone/value" + q).c_str());
    ASSERT_TRUE(bad);
    EXPECT_EQ(bad->status, 400) << q;
    EXPECT_EQ(json::parse(bad->body)["field"], field) << q << ": " << bad->body;
  }
  auto unknown = running->client->Get("/v1/volumes/no-such/value?x=0&y=0&z=0");
  ASSERT_TRUE(unknown);
  EXPECT_EQ(unknown->status, 404);
}

// A service on `data` alone (no phantoms), and its GET /v1/series?path=.
ServerConfig data_only(const fs::path& data) {
  ServerConfig c = test_config();
  c.phantoms = false;
  c.data = data;
  return c;
}

json series_listing(Running& run, const std::string& path) {
  auto r = run.client->Get("/v1/series?path=" + path);
  if (!r) ADD_FAILURE() << "GET /v1/series?path=" << path << ": no answer";
  else if (r->status != 200) ADD_FAILURE() << "GET /v1/series?path=" << path << ": " << r->status << " " << r->body;
  return r && r->status == 200 ? json::parse(r->body) : json::object();
}

TEST(SeriesFolders, ListsSubfoldersAndVolumeFilesByName) {
  const fs::path data = testing::scratch_dir("series_folders");
  for (const char* d : {"b", "a", ".hidden", "a/deeper"}) fs::create_directories(data / d);
  for (const char* f : {"x.nii.gz", "y.txt", "c.nhdr", "a/z.nrrd", ".h.nii"}) std::ofstream(data / f) << "not a volume";
  Running run(data_only(data));
  const json j = series_listing(run, ".");
  EXPECT_EQ(j["folders"], json({"a", "b"}));
  EXPECT_EQ(j["volume_files"], json({"c.nhdr", "x.nii.gz"}));
  const json sub = series_listing(run, "a");
  EXPECT_EQ(sub["folders"], json({"deeper"}));
  EXPECT_EQ(sub["volume_files"], json({"z.nrrd"}));
}

// A folder of files too broken to tell their series: no series, each file
// listed as unreadable by its name under the data folder (as `isocast info`
// lists it), not a series of 0x0x0.
TEST(SeriesFolders, BrokenFilesAreListedAsUnreadable) {
  const fs::path data = testing::scratch_dir("series_unreadable");
  fs::create_directories(data / "dcm");
  // The DICOM preamble and magic, then a truncated meta header.
  std::ofstream(data / "dcm" / "broken.dcm") << std::string(128, '\0') << "DICM" << std::string("\x02\x00\x00\x00UL\x04", 7);
  Running run(data_only(data));
  const json j = series_listing(run, "dcm");
  EXPECT_EQ(j["series"], json::array()) << j;
  ASSERT_EQ(j["unreadable"].size(), 1u) << j;
  const std::string u = j["unreadable"][0];
  EXPECT_EQ(u.rfind("dcm/broken.dcm", 0), 0u) << u;
  EXPECT_EQ(u.find(data.string()), std::string::npos) << u;
}

}  // namespace
}  // namespace isocast::server
