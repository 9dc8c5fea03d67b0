// Identity by content (issue 18): a file or folder replaced on disk after
// it was loaded is never described, rendered or served from the cache under
// the id of what was there before. The old id answers 410 Gone naming the
// file and the change; posting the path again answers a new id that
// describes the new data; renders cached for the old id are not served for
// the new one.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <sys/stat.h>

#include <cmath>
#include <fstream>
#include <sstream>

#include "io/load.h"
#include "core/volume.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/server.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::faults {
namespace {

// A ball of 1000 HU of `radius` voxels in 0 HU, dims n x n x slices.
Volume ball(double radius, std::int64_t n = 32, std::int64_t slices = 32) {
  std::vector<std::int16_t> v(static_cast<std::size_t>(n * n * slices));
  for (std::int64_t k = 0; k < slices; ++k)
    for (std::int64_t j = 0; j < n; ++j)
      for (std::int64_t i = 0; i < n; ++i) {
        const double x = i - (n - 1) / 2.0, y = j - (n - 1) / 2.0, z = k - (slices - 1) / 2.0;
        v[static_cast<std::size_t>(i + n * (j + n * k))] = x * x + y * y + z * z < radius * radius ? 1000 : 0;
      }
  Volume vol = Volume::from_int16({n, n, slices}, std::move(v));
  vol.modality = "CT";
  return vol;
}

std::string read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

struct stat stat_of(const fs::path& p) {
  struct stat st {};
  EXPECT_EQ(::stat(p.c_str(), &st), 0) << p;
  return st;
}

// Sets the file's modification time back to `mtime` (utimensat).
void restore_mtime(const fs::path& p, const timespec& mtime) {
  const timespec times[2] = {{0, UTIME_OMIT}, mtime};
  ASSERT_EQ(::utimensat(AT_FDCWD, p.c_str(), times, 0), 0) << p;
}

// The service over a scratch data folder, and what the tests ask of it.
class Identity : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    std::string name = std::string("identity_") + info->name();
    for (char& c : name)
      if (c == '/') c = '_';
    root_ = testing::scratch_dir(name);
    fs::create_directories(data());
    fs::create_directories(root_ / "elsewhere");
    server::ServerConfig c;
    c.port = 0;
    c.access_log = "off";  // quiet output: a failure stays readable
    c.phantoms = false;
    c.data = data();
    c.render_threads = 1;
    server_ = std::make_unique<server::Server>(c);
    server_->start();
    client_ = make_client(server_->port(), 60);
  }
  fs::path data() const { return root_ / "data"; }
  fs::path elsewhere() const { return root_ / "elsewhere"; }

  // POST /v1/volumes {"path": relative}, then waits for the load: the id.
  std::string load(const std::string& relative) {
    auto r = post_json(*client_, "/v1/volumes", {{"path", relative}});
    EXPECT_TRUE(r && (r->status == 200 || r->status == 202)) << (r ? r->body : "no answer");
    if (!r) return "";
    const std::string id = json::parse(r->body, nullptr, false).value("id", "");
    const json v = wait_loaded(server_->port(), id, 60);
    EXPECT_EQ(v.value("status", ""), "ready") << v.dump().substr(0, 400);
    return id;
  }
  json describe(const std::string& id, int* status) {
    auto r = client_->Get(("/v1/volumes/" + id).c_str());
    *status = r ? r->status : -1;
    return r ? json::parse(r->body, nullptr, false) : json();
  }
  httplib::Result render(const std::string& id) {
    return post_json(*client_, "/v1/renders",
                     {{"volume", id}, {"width", 40}, {"height", 40}, {"tissues", {{{"iso", 500}}}}});
  }

  // The common checks once the source of `old_id` (loaded from `relative`,
  // first rendered as `first`) changed: the old id is gone, everywhere, with
  // a message naming `file` and `change`; the path posted again is a new id
  // of dims `dims` whose render is made afresh and differs.
  void expect_replaced(const std::string& relative, const std::string& old_id, const httplib::Result& first,
                       const std::string& file, const std::string& change, const json& dims) {
    int status = 0;
    const json gone = describe(old_id, &status);
    EXPECT_EQ(status, 410) << gone.dump();
    const std::string error = gone.value("error", "");
    EXPECT_NE(error.find(file), std::string::npos) << error;
    EXPECT_NE(error.find(change), std::string::npos) << error;
    EXPECT_EQ(error.find(data().string()), std::string::npos) << "names a server path: " << error;
    std::printf("[ 410 ] %s\n", error.c_str());
    // Its renders and shells left the caches (only this volume was cached).
    const json m = metrics(server_->port());
    EXPECT_EQ(counter(m, "render_cache", "entries"), 0);
    EXPECT_EQ(counter(m, "shell_cache", "entries"), 0);
    // Nothing made from it is served: renders, the stored frame, shells.
    auto again = render(old_id);
    ASSERT_TRUE(again);
    EXPECT_EQ(again->status, 410) << again->body;
    EXPECT_EQ(json::parse(again->body, nullptr, false).value("field", ""), "volume");
    const std::string rid = first->get_header_value("X-Render-Id");
    ASSERT_EQ(rid.size(), 16u);
    for (const std::string& path : {"/v1/renders/" + rid + "/image.png", "/v1/renders/" + rid + "/depth?x=20&y=20",
                                   "/v1/renders/" + rid}) {
      auto r = client_->Get(path.c_str());
      ASSERT_TRUE(r) << path;
      EXPECT_TRUE(r->status == 410 || r->status == 404) << path << ": " << r->status << " " << r->body;
    }
    auto shell = post_json(*client_, "/v1/shells", {{"volume", old_id}, {"iso", 500}});
    ASSERT_TRUE(shell);
    EXPECT_EQ(shell->status, 410) << shell->body;
    // The path again: a new id describing the new data.
    const std::string new_id = load(relative);
    EXPECT_NE(new_id, old_id);
    const json now = describe(new_id, &status);
    EXPECT_EQ(status, 200);
    EXPECT_EQ(now["dims"], dims) << now.dump().substr(0, 300);
    auto fresh = render(new_id);
    ASSERT_TRUE(fresh);
    ASSERT_EQ(fresh->status, 200) << fresh->body;
    EXPECT_EQ(fresh->get_header_value("X-Cache"), "miss");
    EXPECT_NE(fresh->body, first->body) << "the new data renders as the old";
    EXPECT_NE(fresh->get_header_value("X-Render-Id"), rid);
    // The list shows the old id gone, with why.
    auto list = client_->Get("/v1/volumes");
    ASSERT_TRUE(list);
    bool listed = false;
    for (const json& e : json::parse(list->body))
      if (e.value("id", "") == old_id) {
        listed = true;
        EXPECT_EQ(e.value("status", ""), "gone");
        EXPECT_EQ(e.value("error", ""), error);
      }
    EXPECT_TRUE(listed);
    // The old id stays gone, the new one stays the same while unchanged.
    EXPECT_EQ((describe(old_id, &status), status), 410);
    EXPECT_EQ(load(relative), new_id);
  }

  // Loads `relative` and renders it twice (a miss, then a hit); the first answer.
  httplib::Result load_and_render(const std::string& relative, std::string* id, const json& dims) {
    *id = load(relative);
    int status = 0;
    EXPECT_EQ(describe(*id, &status)["dims"], dims);
    auto first = render(*id);
    EXPECT_TRUE(first && first->status == 200) << (first ? first->body : "no answer");
    EXPECT_EQ(first->get_header_value("X-Cache"), "miss");
    auto second = render(*id);
    EXPECT_EQ(second->get_header_value("X-Cache"), "hit");
    auto shell = post_json(*client_, "/v1/shells", {{"volume", *id}, {"iso", 700}});
    EXPECT_TRUE(shell && shell->status == 200) << (shell ? shell->body : "no answer");
    const json m = metrics(server_->port());
    EXPECT_GE(counter(m, "render_cache", "entries"), 1);
    EXPECT_GE(counter(m, "shell_cache", "entries"), 1);
    // Unchanged: the same id again.
    EXPECT_EQ(load(relative), *id);
    return first;
  }

  fs::path root_;
  std::unique_ptr<server::Server> server_;
  std::unique_ptr<httplib::Client> client_;
};

// The case: a CT head, then a 32^3 cone in the same file.
TEST_F(Identity, NiftiReplacedByAnotherVolume) {
  save_volume(make_phantom("head"), data() / "vol.nii.gz");
  std::string id;
  const auto first = load_and_render("vol.nii.gz", &id, json({256, 256, 113}));
  save_volume(make_phantom("cone"), data() / "vol.nii.gz");  // a new file renamed over the old
  expect_replaced("vol.nii.gz", id, first, "vol.nii.gz", "size", json({32, 32, 32}));
}

// Another volume of the same size, renamed over the old file, with the old
// modification time set back: the inode (and ctime) tell.
TEST_F(Identity, NiftiReplacedKeepingSizeAndMtime) {
  save_volume(ball(10), data() / "vol.nii");
  std::string id;
  const auto first = load_and_render("vol.nii", &id, json({32, 32, 32}));
  const struct stat before = stat_of(data() / "vol.nii");
  save_volume(ball(13), elsewhere() / "vol.nii");
  fs::rename(elsewhere() / "vol.nii", data() / "vol.nii");
  restore_mtime(data() / "vol.nii", before.st_mtim);
  const struct stat after = stat_of(data() / "vol.nii");
  ASSERT_EQ(after.st_size, before.st_size) << "the test needs volumes of the same size";
  ASSERT_EQ(after.st_mtim.tv_sec, before.st_mtim.tv_sec);
  ASSERT_EQ(after.st_mtim.tv_nsec, before.st_mtim.tv_nsec);
  ASSERT_NE(after.st_ino, before.st_ino);
  expect_replaced("vol.nii", id, first, "vol.nii", "inode", json({32, 32, 32}));
}

// Rewritten in place (same inode), same size, mtime set back: only the
// status-change time (which no utimensat can set) and the bytes differ.
TEST_F(Identity, NiftiRewrittenInPlaceKeepingSizeAndMtime) {
  save_volume(ball(10), data() / "vol.nii");
  std::string id;
  const auto first = load_and_render("vol.nii", &id, json({32, 32, 32}));
  const struct stat before = stat_of(data() / "vol.nii");
  save_volume(ball(13), elsewhere() / "vol.nii");
  const std::string bytes = read_all(elsewhere() / "vol.nii");
  {
    std::ofstream out(data() / "vol.nii", std::ios::binary | std::ios::in | std::ios::out);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  }
  restore_mtime(data() / "vol.nii", before.st_mtim);
  const struct stat after = stat_of(data() / "vol.nii");
  ASSERT_EQ(after.st_ino, before.st_ino);
  ASSERT_EQ(after.st_size, before.st_size);
  ASSERT_EQ(after.st_mtim.tv_nsec, before.st_mtim.tv_nsec);
  ASSERT_EQ(after.st_mtim.tv_sec, before.st_mtim.tv_sec);
  expect_replaced("vol.nii", id, first, "vol.nii", "ctime", json({32, 32, 32}));
}

// A .hdr/.img pair: only the samples (.img) replaced; the id named by the
// header goes all the same.
TEST_F(Identity, NiftiPairWithItsImageReplaced) {
  Volume a = ball(10);
  save_volume(a, elsewhere() / "a.nii");
  // Split a.nii into a.hdr (348 bytes of header, the magic "ni1") and a.img.
  std::string nii = read_all(elsewhere() / "a.nii");
  std::string hdr = nii.substr(0, 348);
  hdr.replace(344, 4, std::string("ni1\0", 4));
  hdr.replace(108, 4, std::string("\0\0\0\0", 4));  // vox_offset 0
  std::ofstream(data() / "pair.hdr", std::ios::binary) << hdr;
  std::ofstream(data() / "pair.img", std::ios::binary) << nii.substr(352);
  std::string id;
  const auto first = load_and_render("pair.hdr", &id, json({32, 32, 32}));
  save_volume(ball(13), elsewhere() / "b.nii");
  std::ofstream(elsewhere() / "pair.img", std::ios::binary) << read_all(elsewhere() / "b.nii").substr(352);
  fs::rename(elsewhere() / "pair.img", data() / "pair.img");
  expect_replaced("pair.hdr", id, first, "pair.img", "inode", json({32, 32, 32}));
}

// A detached NRRD header (.nhdr) naming its samples (.raw): only the
// samples replaced, the header untouched.
TEST_F(Identity, NrrdWithItsDataFileReplaced) {
  auto write_raw = [](const Volume& v, const fs::path& p) {
    const auto& samples = std::get<std::vector<std::int16_t>>(v.samples);
    std::ofstream(p, std::ios::binary)
        .write(reinterpret_cast<const char*>(samples.data()), static_cast<std::streamsize>(samples.size() * 2));
  };
  std::ofstream(data() / "vol.nhdr") << "NRRD0004\ntype: short\ndimension: 3\nsizes: 32 32 32\nendian: little\n"
                                        "encoding: raw\nspacings: 1 1 1\ndata file: vol.raw\n";
  write_raw(ball(10), data() / "vol.raw");
  std::string id;
  const auto first = load_and_render("vol.nhdr", &id, json({32, 32, 32}));
  write_raw(ball(13), elsewhere() / "vol.raw");
  fs::rename(elsewhere() / "vol.raw", data() / "vol.raw");
  expect_replaced("vol.nhdr", id, first, "vol.raw", "inode", json({32, 32, 32}));
}

enum class Instance { Replaced, Added, Removed };

class IdentityDicom : public Identity, public ::testing::WithParamInterface<Instance> {};

TEST_P(IdentityDicom, FolderWithAnInstanceChanged) {
  constexpr std::int64_t kSlices = 24;
  DicomWriteOptions opt;
  opt.series_uid = "2.25.1818";
  opt.study_uid = "2.25.1819";
  const std::vector<fs::path> files = write_dicom_series(ball(10, 32, kSlices), data() / "series", opt);
  ASSERT_EQ(files.size(), static_cast<std::size_t>(kSlices));
  std::string id;
  const auto first = load_and_render("series", &id, json({32, 32, kSlices}));
  std::string file, change;
  std::int64_t slices = kSlices;
  switch (GetParam()) {
    case Instance::Replaced: {
      // The middle slice of a bigger ball of the same series, copied over.
      const auto other = write_dicom_series(ball(14, 32, kSlices), elsewhere() / "other", opt);
      fs::copy_file(other[kSlices / 2], files[kSlices / 2], fs::copy_options::overwrite_existing);
      file = files[kSlices / 2].filename().string();
      change = "ctime";
      break;
    }
    case Instance::Added: {
      // One more slice of the same series (the next position).
      const auto longer = write_dicom_series(ball(10, 32, kSlices + 1), elsewhere() / "longer", opt);
      fs::copy_file(longer.back(), data() / "series" / longer.back().filename());
      file = longer.back().filename().string();
      change = "added";
      slices = kSlices + 1;
      break;
    }
    case Instance::Removed:
      fs::remove(files.back());
      file = files.back().filename().string();
      change = "removed";
      slices = kSlices - 1;
      break;
  }
  expect_replaced("series", id, first, file, change, json({32, 32, slices}));
}

INSTANTIATE_TEST_SUITE_P(Instances, IdentityDicom,
                         ::testing::Values(Instance::Replaced, Instance::Added, Instance::Removed),
                         [](const auto& p) {
                           return std::string(p.param == Instance::Replaced ? "Replaced"
                                              : p.param == Instance::Added  ? "Added"
                                                                            : "Removed");
                         });

// A file that changes while it is being loaded: the load's own stamps
// differ from the file afterwards, so the id goes rather than serve a mix.
TEST_F(Identity, ChangedAfterPostBeforeUseIsGoneNotServed) {
  save_volume(ball(10), data() / "vol.nii");
  auto r = post_json(*client_, "/v1/volumes", {{"path", "vol.nii"}});
  ASSERT_TRUE(r);
  const std::string id = json::parse(r->body).value("id", "");
  save_volume(ball(13), data() / "vol.nii");
  wait_loaded(server_->port(), id, 60);
  int status = 0;
  const json v = describe(id, &status);
  EXPECT_EQ(status, 410) << v.dump().substr(0, 300);
  auto again = render(id);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->status, 410);
  EXPECT_NE(load("vol.nii"), id);
}

}  // namespace
}  // namespace isocast::faults
