// Choosing series (issue 15): a data folder holding three real series
// mixed, as scanner exports do (copied from ../shared/data/real: symlinks
// leading outside the data root are refused by design). GE CT (SeriesNumber
// 2, 28 slices with a gantry tilt and irregular spacing), a GE MR EPI (4,
// 30 files: 15 positions at 2 time points), a Philips CT (201, 8 slices).
#include <gtest/gtest.h>
#include <httplib.h>

#include <algorithm>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/image_io.h"
#include "io/load.h"
#include "render/composite.h"
#include "render/grid.h"
#include "render/layers.h"
#include "render/pipeline.h"
#include "render/scene_json.h"
#include "server/config.h"
#include "server/series_list.h"
#include "server/volume_store.h"
#include "tests/common/testing.h"
#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

const char* kGe = "dcm_qa_ct/In/GE";
const char* kPhilips = "dcm_qa_ct/In/Philips/S21610/S2010";
const char* kMr = "dcm_qa_nih/In/20180918GE/mr_0004";

// data/study/{a,b,c}: every GE CT file, Philips I10..I80, the first 30 MR files.
fs::path make_study(const fs::path& data) {
  const fs::path study = data / "study";
  for (const char* d : {"a", "b", "c"}) fs::create_directories(study / d);
  for (const auto& e : fs::directory_iterator(testing::real_data(kGe)))
    if (e.path().extension() == ".dcm") fs::copy_file(e.path(), study / "a" / e.path().filename());
  for (int i = 10; i <= 80; i += 10) {
    const std::string name = "I" + std::to_string(i);
    fs::copy_file(testing::real_data(kPhilips) / name, study / "b" / name);
  }
  std::vector<fs::path> mr;
  for (const auto& e : fs::directory_iterator(testing::real_data(kMr)))
    if (e.path().extension() == ".dcm") mr.push_back(e.path());
  std::sort(mr.begin(), mr.end());
  for (std::size_t i = 0; i < 30 && i < mr.size(); ++i) fs::copy_file(mr[i], study / "c" / mr[i].filename());
  return study;
}

std::string read_file(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

class SeriesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ISOCAST_REQUIRE_REAL(kGe);
    ISOCAST_REQUIRE_REAL(kPhilips);
    ISOCAST_REQUIRE_REAL(kMr);
    data = testing::scratch_dir("data");
    study = make_study(data);
    ServerConfig c = test_config();
    c.phantoms = false;
    c.data = data;
    run = std::make_unique<Running>(c);
    // The UIDs as io reads them from the copies.
    for (const SeriesInfo& s : describe(study)) {
      if (s.files == 28) ge_uid = *s.uid;
      if (s.files == 8) philips_uid = *s.uid;
      if (s.files == 30) mr_uid = *s.uid;
    }
    ASSERT_FALSE(ge_uid.empty() || philips_uid.empty() || mr_uid.empty());
  }
  json post_volume(const json& body, int* status = nullptr) {
    auto r = run->post("/v1/volumes", body);
    if (status) *status = r->status;
    return json::parse(r->body);
  }
  fs::path data, study;
  std::string ge_uid, philips_uid, mr_uid;
  std::unique_ptr<Running> run;
};

TEST_F(SeriesTest, ListsTheSeriesOfAFolderBySeriesNumberWithoutLoading) {
  auto r = run->client->Get("/v1/series?path=study");
  ASSERT_EQ(r->status, 200) << r->body;
  const json list = json::parse(r->body)["series"];
  ASSERT_EQ(list.size(), 3u);
  // Ordered by SeriesNumber (0020,0011 of the files: 2, 4, 201).
  EXPECT_EQ(list[0]["number"], 2);
  EXPECT_EQ(list[0]["uid"], ge_uid);
  EXPECT_EQ(list[1]["number"], 4);
  EXPECT_EQ(list[1]["uid"], mr_uid);
  EXPECT_EQ(list[2]["number"], 201);
  EXPECT_EQ(list[2]["uid"], philips_uid);
  // Each entry is io's description of the series (as `isocast info --json`).
  for (const SeriesInfo& s : describe(study)) {
    const auto it = std::find_if(list.begin(), list.end(), [&](const json& e) { return e["uid"] == *s.uid; });
    ASSERT_NE(it, list.end());
    EXPECT_EQ((*it)["dims"], json({s.dims[0], s.dims[1], s.dims[2]}));
    EXPECT_EQ((*it)["files"], s.files);
    EXPECT_EQ((*it)["modality"], s.modality);
    EXPECT_EQ((*it)["description"], s.description);
    EXPECT_EQ((*it)["problems"].size(), s.problems.size());
    EXPECT_EQ((*it)["warnings"].size(), s.warnings.size());
  }
  EXPECT_EQ(list[0]["modality"], "CT");
  EXPECT_EQ(list[1]["modality"], "MR");
  // The GE CT's irregular spacing is a problem, named relative to the data
  // folder (the server's own paths are never shown).
  ASSERT_EQ(list[0]["problems"].size(), 1u);
  EXPECT_NE(list[0]["problems"][0].get<std::string>().find("non-uniform slice spacing"), std::string::npos);
  EXPECT_EQ(r->body.find(data.string()), std::string::npos) << r->body;
  // Listing loads nothing.
  EXPECT_EQ(json::parse(run->client->Get("/v1/volumes")->body).size(), 0u);
  // A sub-folder: only its series.
  const json one = json::parse(run->client->Get("/v1/series?path=study/b")->body)["series"];
  ASSERT_EQ(one.size(), 1u);
  EXPECT_EQ(one[0]["number"], 201);
}

TEST_F(SeriesTest, ListingIsConfinedToTheDataFolder) {
  auto status_field = [&](const std::string& query, int want, const std::string& field) {
    auto r = run->client->Get("/v1/series" + query);
    EXPECT_EQ(r->status, want) << query << ": " << r->body;
    EXPECT_EQ(json::parse(r->body)["field"], field) << query;
  };
  status_field("", 400, "path");
  status_field("?path=..", 403, "path");
  status_field("?path=study/../..", 403, "path");
  status_field("?path=" + study.string(), 400, "path");
  status_field("?path=none", 404, "path");
  status_field("?path=study&series=1", 400, "series");
  fs::create_directory_symlink(testing::real_data(kPhilips), data / "link");
  status_field("?path=link", 403, "path");
  // No DICOMweb source configured: the studies routes are refused.
  auto studies = run->client->Get("/v1/studies?PatientID=x");
  EXPECT_EQ(studies->status, 403);
  EXPECT_EQ(json::parse(studies->body)["field"], "studies");
  auto series = run->client->Get("/v1/studies/1.2.3/series");
  EXPECT_EQ(series->status, 403);
  EXPECT_EQ(json::parse(series->body)["field"], "study");
}

TEST_F(SeriesTest, ChoosesASeriesByUidOrByNumberAndRendersIt) {
  // Without a choice the folder's load fails, saying why.
  const json none = run->wait_ready(post_volume({{"path", "study"}})["id"]);
  EXPECT_EQ(none["status"], "failed");
  EXPECT_NE(none["error"].get<std::string>().find("3 series found"), std::string::npos) << none;
  // By number and by UID: one volume.
  int status = 0;
  const json by_number = post_volume({{"path", "study"}, {"series", {{"number", 201}}}}, &status);
  ASSERT_TRUE(status == 200 || status == 202) << by_number;
  const json by_uid = post_volume({{"path", "study"}, {"series", philips_uid}});
  EXPECT_EQ(by_uid["id"], by_number["id"]);
  EXPECT_NE(by_number["id"], none["id"]);
  const json v = run->wait_ready(by_number["id"]);
  ASSERT_EQ(v["status"], "ready") << v;
  EXPECT_EQ(v["dims"], json({512, 512, 8}));
  EXPECT_EQ(v["modality"], "CT");
  EXPECT_EQ(v["series_uid"], philips_uid);
  EXPECT_EQ(v["monochrome1"], false);  // MONOCHROME2 (0028,0004)
  // Its render is the in-process render of that series, byte for byte.
  const json scene{{"volume", by_number["id"]}, {"width", 48}, {"height", 40}};
  auto r = run->post("/v1/renders", scene);
  ASSERT_EQ(r->status, 200) << r->body;
  LoadOptions o;
  o.series_uid = philips_uid;
  const Grid grid = Grid::from_volume(load_volume(study, o));
  json fields = scene;
  fields.erase("volume");
  const Scene s = parse_scene(fields.dump(), default_scene(grid, default_iso(grid)));
  const std::vector<std::uint8_t> want = encode_png(Compositor().composite(LayerRenderer(grid, s).render(), s), 6);
  EXPECT_EQ(std::vector<std::uint8_t>(r->body.begin(), r->body.end()), want);
}

TEST_F(SeriesTest, VolumeIndexAndAllowNonuniformAreEachTheirOwnVolume) {
  // The MR's second time point: its own id, and the histogram of that volume.
  const json t0 = post_volume({{"path", "study"}, {"series", {{"number", 4}}}});
  const json t1 = post_volume({{"path", "study"}, {"series", {{"number", 4}}}, {"volume_index", 1}});
  EXPECT_NE(t0["id"], t1["id"]);
  const json v1 = run->wait_ready(t1["id"]);
  ASSERT_EQ(v1["status"], "ready") << v1;
  LoadOptions o;
  o.series_uid = mr_uid;
  o.volume_index = 1;
  const Grid grid1 = Grid::from_volume(load_volume(study, o));
  EXPECT_EQ(v1["histogram"]["bins"], json(histogram(grid1, 128).bins));
  o.volume_index = 0;
  EXPECT_NE(v1["histogram"]["bins"], json(histogram(Grid::from_volume(load_volume(study, o)), 128).bins));
  // Past the last time point: the load fails naming volume_index.
  const json t9 = run->wait_ready(post_volume({{"path", "study"}, {"series", mr_uid}, {"volume_index", 9}})["id"]);
  EXPECT_EQ(t9["status"], "failed");
  EXPECT_NE(t9["error"].get<std::string>().find("volume_index"), std::string::npos) << t9;
  // The GE CT loads only with allow_nonuniform, as another volume.
  const json strict = run->wait_ready(post_volume({{"path", "study"}, {"series", {{"number", 2}}}})["id"]);
  EXPECT_EQ(strict["status"], "failed");
  EXPECT_NE(strict["error"].get<std::string>().find("non-uniform"), std::string::npos) << strict;
  const json loose = post_volume({{"path", "study"}, {"series", {{"number", 2}}}, {"allow_nonuniform", true}});
  EXPECT_NE(loose["id"], strict["id"]);
  const json lv = run->wait_ready(loose["id"]);
  ASSERT_EQ(lv["status"], "ready") << lv;
  EXPECT_EQ(lv["dims"], json({512, 512, 37}));  // resampled onto a uniform grid (io/dicom_resample.h)
}

// The volume's JSON says MONOCHROME1 (a copy of the Philips CT relabelled
// with DCMTK's dcmodify; the values stay, the display is to be inverted).
TEST_F(SeriesTest, VolumeJsonCarriesTheSeriesUidAndMonochrome1) {
  ISOCAST_REQUIRE(testing::run("command -v dcmodify >/dev/null") == 0, "dcmodify (Debian dcmtk) is not installed");
  fs::create_directories(data / "mono");
  for (const auto& e : fs::directory_iterator(study / "b")) fs::copy_file(e.path(), data / "mono" / e.path().filename());
  std::string log;
  ASSERT_EQ(testing::run("dcmodify -nb -m \"(0028,0004)=MONOCHROME1\" " + (data / "mono").string() + "/*", &log), 0)
      << log;
  const json v = run->wait_ready(post_volume({{"path", "mono"}})["id"]);
  ASSERT_EQ(v["status"], "ready") << v;
  EXPECT_EQ(v["monochrome1"], true);
  EXPECT_EQ(v["series_uid"], philips_uid);
  // SeriesNumber and StudyInstanceUID as the series listing reads them.
  const json listed = json::parse(run->client->Get("/v1/series?path=mono")->body)["series"];
  ASSERT_EQ(listed.size(), 1u) << listed;
  EXPECT_TRUE(v["series_number"].is_number_integer()) << v;
  EXPECT_EQ(v["series_number"], listed[0]["number"]);
  EXPECT_TRUE(v["study_uid"].is_string()) << v;
  EXPECT_EQ(v["study_uid"], listed[0]["study_uid"]);
  // A render's MPR cut face is inverted unless the scene says "invert":
  // false; both equal the in-process pipeline's frame byte for byte.
  Pipeline pipeline(std::make_shared<const Grid>(Grid::from_volume(load_volume(data / "mono", {}))));
  const Scene base = default_scene(pipeline.grid(), default_iso(pipeline.grid()));
  const Vec3 c = base.camera.look_at;
  std::vector<std::string> bodies;
  for (const bool plain : {false, true}) {
    json plane{{"point", {c.x, c.y, c.z}}, {"normal", {0, -1, 0}}, {"window", {-200, 400}}};  // the anterior half removed
    if (plain) plane["invert"] = false;
    const json scene{{"volume", v["id"]}, {"width", 48}, {"height", 40}, {"cut_planes", json::array({plane})}};
    auto r = run->post("/v1/renders", scene);
    ASSERT_EQ(r->status, 200) << r->body;
    json fields = scene;
    fields.erase("volume");
    Scene s = parse_scene(fields.dump(), base);
    s.cut_planes[0].invert = !plain;
    Image8 image;
    pipeline.render(s, &image, 1);
    EXPECT_EQ(std::vector<std::uint8_t>(r->body.begin(), r->body.end()), encode_png(image, 6)) << plane;
    const json meta = json::parse(run->client->Get("/v1/renders/" + r->get_header_value("X-Render-Id"))->body);
    EXPECT_EQ(meta["scene"]["cut_planes"][0]["invert"], !plain) << meta["scene"];
    bodies.push_back(r->body);
  }
  EXPECT_NE(bodies[0], bodies[1]);  // the face is seen, and its grey differs
}

TEST_F(SeriesTest, RefusalsNameTheField) {
  auto refused = [&](const json& body, int want, const std::string& field, const std::string& words = "") {
    int status = 0;
    const json j = post_volume(body, &status);
    EXPECT_EQ(status, want) << body << ": " << j;
    EXPECT_EQ(j["field"], field) << body;
    if (!words.empty()) {
      EXPECT_NE(j["error"].get<std::string>().find(words), std::string::npos) << j;
    }
  };
  refused({{"path", "study"}, {"series", {{"number", 7}}}}, 404, "series.number", "2, 4, 201");
  refused({{"path", "study"}, {"series", {{"number", "2"}}}}, 400, "series.number");
  refused({{"path", "study"}, {"series", {{"num", 2}}}}, 400, "series.num");
  refused({{"path", "study"}, {"series", "not a uid"}}, 400, "series");
  refused({{"path", "study"}, {"series", 201}}, 400, "series");
  refused({{"path", "study"}, {"volume_index", -1}}, 400, "volume_index");
  refused({{"path", "study"}, {"volume_index", 0.5}}, 400, "volume_index");
  refused({{"path", "study"}, {"allow_nonuniform", "yes"}}, 400, "allow_nonuniform");
  refused({{"series", philips_uid}}, 400, "series");
  refused({{"orthanc", {{"series", philips_uid}}}, {"volume_index", 1}}, 400, "volume_index");
  refused({{"path", "../x"}, {"series", philips_uid}}, 403, "path");
  // Nothing was added by a refusal.
  EXPECT_EQ(json::parse(run->client->Get("/v1/volumes")->body).size(), 0u);
}

// The CLI's choice: --series by number is the same render as by UID;
// --volume-index and --allow-nonuniform reach the loader.
TEST_F(SeriesTest, CliTakesASeriesNumberAVolumeIndexAndAllowNonuniform) {
  const std::string exe = testing::isocast_exe().string();
  const fs::path out = testing::scratch_dir("out"), spec = out / "mip.json";
  std::ofstream(spec) << R"({"mode": "mip", "width": 32, "height": 32})";
  auto project = [&](const std::string& folder, const std::string& args, const std::string& png, std::string* log) {
    return testing::run(exe + " project --input " + (study / folder).string() + " --spec " + spec.string() + " " +
                            args + " --out " + (out / png).string(),
                        log);
  };
  std::string log;
  ASSERT_EQ(project("", "--series 201", "n.png", &log), 0) << log;
  ASSERT_EQ(project("", "--series " + philips_uid, "u.png", &log), 0) << log;
  EXPECT_EQ(read_file(out / "n.png"), read_file(out / "u.png"));
  EXPECT_EQ(project("", "--series 7", "x.png", &log), 1);
  EXPECT_NE(log.find("2, 4, 201"), std::string::npos) << log;
  EXPECT_FALSE(fs::exists(out / "x.png"));
  // The flags reach the loader: the MR has 2 time points, the GE CT's
  // spacing is irregular (refused without the flag: SeriesTest above).
  EXPECT_EQ(project("c", "--volume-index 2", "t2.png", &log), 1);
  EXPECT_NE(log.find("volume_index 2 is out of range"), std::string::npos) << log;
  EXPECT_EQ(project("a", "--allow-nonuniform", "ge.png", &log), 0) << log;
  EXPECT_TRUE(fs::exists(out / "ge.png"));
}

TEST(SeriesList, NumbersAreReadFromTheHeadersAndChosenByNumber) {
  ISOCAST_REQUIRE_REAL(kPhilips);
  const std::vector<NumberedSeries> list = list_series(testing::real_data(kPhilips), {});
  ASSERT_EQ(list.size(), 1u);
  ASSERT_EQ(list[0].number, std::optional<long>(201));
  EXPECT_EQ(series_uid_of_number(list, 201), *list[0].info.uid);
  EXPECT_THROW(series_uid_of_number(list, 2), std::invalid_argument);
  EXPECT_TRUE(is_series_number("201"));
  EXPECT_FALSE(is_series_number("1.3.46"));
  EXPECT_FALSE(is_series_number(""));
  EXPECT_FALSE(is_series_number("1234567890"));
}

}  // namespace
}  // namespace isocast::server
