// A DICOM series whose files are truncated or deleted while the service
// loads it: the load ends "failed" with an error, renders of it are refused
// with a 4xx naming the volume, and the service stays consistent: a good
// copy of the same series loads and renders, and nothing the service did
// touched the data folder.
//
// The series has many small slices (400 of 96x96) so that loading takes
// far longer than the faults, which start as soon as GET /v1/volumes/{id}
// reports that the loader is reading the files.
#include <gtest/gtest.h>

#include <thread>

#include "core/volume.h"
#include "samples/dicom_writer.h"
#include "server/server.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::faults {
namespace {

constexpr std::int64_t kN = 96, kSlices = 400;

// A ball of 1000 HU (radius 40 voxels) in 0 HU, 1 mm voxels.
Volume ball_volume() {
  std::vector<std::int16_t> v(static_cast<std::size_t>(kN * kN * kSlices));
  for (std::int64_t k = 0; k < kSlices; ++k)
    for (std::int64_t j = 0; j < kN; ++j)
      for (std::int64_t i = 0; i < kN; ++i) {
        const double x = i - kN / 2.0, y = j - kN / 2.0, z = k - kSlices / 2.0;
        v[static_cast<std::size_t>(i + kN * (j + kN * k))] = x * x + y * y + z * z < 1600 ? 1000 : 0;
      }
  Volume vol = Volume::from_int16({kN, kN, kSlices}, std::move(v));
  vol.modality = "CT";
  return vol;
}

enum class Fault { Truncate, Delete };

void apply_fault(const fs::path& dir, Fault fault);

class SeriesFaultTest : public ::testing::TestWithParam<Fault> {
 protected:
  static void SetUpTestSuite() {
    root_ = new fs::path(testing::scratch_dir("server_faults_series"));
    fs::create_directories(*root_ / "data" / "good");
    files_ = write_dicom_series(ball_volume(), *root_ / "data" / "good").size();
    server_ = start_data_server(*root_ / "data");
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
    delete root_;
    root_ = nullptr;
  }
  static fs::path data() { return *root_ / "data"; }
  // Loads data/<relative> through the service; returns the volume's id.
  static std::string post_volume(const std::string& relative) {
    auto c = make_client(server_->port());
    auto r = post_json(*c, "/v1/volumes", {{"path", relative}});
    EXPECT_TRUE(r && (r->status == 202 || r->status == 200)) << (r ? r->body : "no answer");
    return r ? json::parse(r->body, nullptr, false).value("id", "") : "";
  }
  // A copy of the good series as data/<name>, loaded, and the fault applied
  // once the loader reads its files; the volume's id ("" when the loader
  // never got there).
  std::string load_then_fault(const std::string& name) const {
    fs::copy(data() / "good", data() / name);
    const std::string id = post_volume(name);
    const bool reading = wait_until([&] {
      auto r = make_client(server_->port())->Get(("/v1/volumes/" + id).c_str());
      return r && json::parse(r->body, nullptr, false).value("stage", "").find("DICOM") != std::string::npos;
    }, 120);
    EXPECT_TRUE(reading) << "the loader never reached the DICOM stage";
    if (!reading) return "";
    apply_fault(data() / name, GetParam());
    return id;
  }

  static fs::path* root_;
  static std::size_t files_;
  static server::Server* server_;
};
fs::path* SeriesFaultTest::root_ = nullptr;
std::size_t SeriesFaultTest::files_ = 0;
server::Server* SeriesFaultTest::server_ = nullptr;

// Halves every file, or deletes it, last slice first.
void apply_fault(const fs::path& dir, Fault fault) {
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(dir)) files.push_back(e.path());
  std::sort(files.rbegin(), files.rend());
  for (const fs::path& f : files) {
    if (fault == Fault::Delete) fs::remove(f);
    else fs::resize_file(f, fs::file_size(f) / 2);
  }
}

TEST_P(SeriesFaultTest, FaultWhileLoadingFailsCleanlyAndAGoodCopyStillLoads) {
  const std::string name = GetParam() == Fault::Truncate ? "truncated" : "deleted";
  ASSERT_EQ(files_, static_cast<std::size_t>(kSlices));
  fs::copy(data() / "good", data() / name);
  const Snapshot good_before = snapshot(data() / "good");
  const int port = server_->port();
  auto client = make_client(port);

  // The fault strikes once the loader is reading the series' files.
  const std::string id = post_volume(name);
  ASSERT_FALSE(id.empty());
  std::string stage_at_fault;
  ASSERT_TRUE(wait_until(
      [&] {
        auto r = client->Get(("/v1/volumes/" + id).c_str());
        if (!r) return false;
        const json v = json::parse(r->body, nullptr, false);
        stage_at_fault = v.value("stage", "");
        return v.value("status", "") != "loading" || stage_at_fault.find("DICOM") != std::string::npos;
      },
      120));
  apply_fault(data() / name, GetParam());
  ASSERT_NE(stage_at_fault.find("DICOM"), std::string::npos)
      << "the load ended (" << stage_at_fault << ") before the fault: make the series longer";

  const json v = wait_loaded(port, id, 120);
  ASSERT_FALSE(v.is_null()) << "the load never ended";
  EXPECT_EQ(v.value("status", ""), "failed") << v.dump();
  EXPECT_FALSE(v.value("error", "").empty()) << v.dump();
  EXPECT_FALSE(v.contains("dims")) << "a failed volume reports no geometry";
  const std::string error = v.value("error", "");
  std::printf("[ fault ] %s at stage \"%s\": %zu-byte error: %.160s...\n", name.c_str(), stage_at_fault.c_str(),
              error.size(), error.c_str());

  // Its renders and shells are refused with a 4xx naming the volume.
  for (const char* path : {"/v1/renders", "/v1/shells"}) {
    json req = {{"volume", id}};
    if (std::string(path) == "/v1/shells") req["iso"] = 500;
    auto r = post_json(*client, path, req);
    ASSERT_TRUE(r);
    EXPECT_GE(r->status, 400) << path;
    EXPECT_LT(r->status, 500) << path << ": " << r->body;
    EXPECT_EQ(json::parse(r->body, nullptr, false).value("field", ""), "volume") << r->body;
  }
  // The list shows it failed, with its error.
  auto list = client->Get("/v1/volumes");
  ASSERT_TRUE(list);
  bool listed = false;
  for (const json& e : json::parse(list->body))
    if (e.value("id", "") == id) {
      listed = true;
      EXPECT_EQ(e.value("status", ""), "failed");
      EXPECT_FALSE(e.value("error", "").empty());
    }
  EXPECT_TRUE(listed);

  // A good copy of the same series loads and renders, twice from the cache.
  const std::string good = post_volume("good");
  const json g = wait_loaded(port, good, 120);
  ASSERT_EQ(g.value("status", ""), "ready") << g.dump();
  EXPECT_EQ(g["dims"], json({kN, kN, kSlices}));
  const json scene = {{"volume", good}, {"width", 40 + static_cast<int>(GetParam())}, {"height", 40}};
  auto first = post_json(*client, "/v1/renders", scene);
  ASSERT_TRUE(first);
  ASSERT_EQ(first->status, 200) << first->body;
  EXPECT_EQ(png_size(first->body), std::make_pair(40 + static_cast<int>(GetParam()), 40));
  auto second = post_json(*client, "/v1/renders", scene);
  ASSERT_TRUE(second);
  EXPECT_EQ(second->get_header_value("X-Cache"), "hit");
  EXPECT_EQ(second->body, first->body);
  // The service wrote nothing into the data folder.
  EXPECT_EQ(snapshot(data() / "good"), good_before);
}

// Asking again after a failed load tries again (a transient fault does not
// make the path unusable until restart).
TEST_P(SeriesFaultTest, RestoredSeriesLoadsAgain) {
  const std::string name = std::string(GetParam() == Fault::Truncate ? "truncated" : "deleted") + "-restored";
  const int port = server_->port();
  const std::string id = load_then_fault(name);
  ASSERT_FALSE(id.empty());
  ASSERT_EQ(wait_loaded(port, id, 120).value("status", ""), "failed");
  // The files are back: asking again loads them, under a new id (they are
  // new files); the failed id is gone.
  fs::remove_all(data() / name);
  fs::copy(data() / "good", data() / name);
  const std::string again = post_volume(name);
  EXPECT_NE(again, id);
  const json v = wait_loaded(port, again, 120);
  EXPECT_EQ(v.value("status", ""), "ready") << v.dump().substr(0, 300);
  auto old = make_client(port)->Get(("/v1/volumes/" + id).c_str());
  ASSERT_TRUE(old);
  EXPECT_EQ(old->status, 410) << old->body;
}

// A failed load's error is bounded and names files relative to the data
// folder only.
TEST_P(SeriesFaultTest, FailedLoadErrorIsBoundedAndNamesNoServerPath) {
  const std::string name = std::string(GetParam() == Fault::Truncate ? "truncated" : "deleted") + "-error";
  const int port = server_->port();
  const std::string id = load_then_fault(name);
  ASSERT_FALSE(id.empty());
  const json v = wait_loaded(port, id, 120);
  ASSERT_EQ(v.value("status", ""), "failed");
  const std::string error = v.value("error", "");
  EXPECT_LE(error.size(), 4096u) << "an error of " << error.size() << " bytes";
  EXPECT_EQ(error.find(fs::weakly_canonical(data()).string()), std::string::npos)
      << "the error names the server's data folder: " << error.substr(0, 200);
}


INSTANTIATE_TEST_SUITE_P(Faults, SeriesFaultTest, ::testing::Values(Fault::Truncate, Fault::Delete),
                         [](const auto& info) { return info.param == Fault::Truncate ? "Truncated" : "Deleted"; });

}  // namespace
}  // namespace isocast::faults
