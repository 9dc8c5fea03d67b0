// The data folder confines every file a load opens, not only the posted
// name: symlinked folder entries, the .img of a .hdr and NRRD data files
// that lead out are refused (symlinks that stay inside still load), a hard
// link inside is inside, errors never show the data folder's absolute path,
// and FIFOs and devices are refused at once instead of blocking the loaders.
//
// The service runs in-process with its data folder beside an "outside"
// folder holding the files the hostile entries point at. Every wait is
// bounded; a FIFO that blocks a loader (the bug) is unblocked by opening
// its write end, so the test fails instead of hanging.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/sysmacros.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <fstream>

#include "io/load.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "server/server.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::faults {
namespace {

using Clock = std::chrono::steady_clock;

std::string read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void write_bytes(const fs::path& p, const std::string& bytes) {
  std::ofstream(p, std::ios::binary) << bytes;
}

// A .hdr/.img pair made from a NIfTI-1 .nii: magic "ni1", vox_offset 0.
void write_pair(const fs::path& nii, const fs::path& hdr, const fs::path& img) {
  const std::string b = read_bytes(nii);
  ASSERT_GT(b.size(), 352u);
  std::int32_t sizeof_hdr = 0;
  std::memcpy(&sizeof_hdr, b.data(), 4);
  ASSERT_EQ(sizeof_hdr, 348) << "expected a NIfTI-1 file";
  std::string h = b.substr(0, 348);
  h.replace(344, 4, std::string("ni1\0", 4));
  const float zero = 0;
  h.replace(108, 4, reinterpret_cast<const char*>(&zero), 4);
  write_bytes(hdr, h);
  write_bytes(img, b.substr(352));
}

// Big-endian uint16 samples 0..23 for a 4 x 3 x 2 NRRD.
std::string ramp_raw() {
  std::string s;
  for (int n = 0; n < 24; ++n) s += static_cast<char>(0), s += static_cast<char>(n * 10);
  return s;
}
constexpr const char* kNhdr = "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 4 3 2\nendian: big\nencoding: raw\n";

class Confinement : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = new fs::path(testing::scratch_dir("server_faults_confinement"));
    const fs::path data = *root_ / "data", out = *root_ / "outside";
    for (const fs::path& d : {data / "ct", data / "links", data / "inlinks", data / "mixed", data / "sub", out / "ct"})
      fs::create_directories(d);
    const Volume cone = make_phantom("cone");
    save_volume(cone, data / "cone.nii");
    save_volume(make_phantom("sphere"), out / "sphere.nii");
    // A series outside, and one inside.
    const auto outside_files = write_dicom_series(make_phantom("sphere"), out / "ct");
    const auto inside_files = write_dicom_series(cone, data / "ct");
    for (const fs::path& f : outside_files) fs::create_symlink(f, data / "links" / f.filename());
    for (const fs::path& f : inside_files) {
      fs::create_symlink(f, data / "inlinks" / f.filename());  // absolute, but inside
      fs::copy_file(f, data / "mixed" / f.filename());
    }
    fs::create_symlink(outside_files.front(), data / "mixed" / "zz-extra.dcm");
    // NIfTI pairs: one whole inside, one whose .img leads out.
    save_volume(Volume::from_int16({4, 4, 4}, std::vector<std::int16_t>(64, 7)), data / "small.nii");
    save_volume(Volume::from_int16({4, 4, 4}, std::vector<std::int16_t>(64, 9)), out / "small.nii");
    write_pair(data / "small.nii", data / "q.hdr", data / "q.img");
    write_pair(out / "small.nii", data / "p.hdr", out / "p.img");
    fs::create_symlink(out / "p.img", data / "p.img");
    // NRRD data files.
    write_bytes(out / "d.raw", ramp_raw());
    write_bytes(data / "d.raw", ramp_raw());
    write_bytes(data / "abs-out.nhdr", std::string(kNhdr) + "data file: " + (out / "d.raw").string() + "\n");
    write_bytes(data / "abs-in.nhdr", std::string(kNhdr) + "data file: " + (data / "d.raw").string() + "\n");
    write_bytes(data / "sub" / "rel-out.nhdr", std::string(kNhdr) + "data file: ../../outside/d.raw\n");
    write_bytes(data / "list-out.nhdr", std::string(kNhdr) + "data file: LIST 2\nd.raw\n" + (out / "d.raw").string() + "\n");
    fs::create_symlink(out / "d.raw", data / "dlink.raw");
    write_bytes(data / "link-out.nhdr", std::string(kNhdr) + "data file: dlink.raw\n");
    // A hard link to a file outside (same file system): inside by definition.
    fs::create_hard_link(out / "sphere.nii", data / "hard.nii");
    server_ = start_data_server(data);
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
    delete root_;
    root_ = nullptr;
  }

  // POSTs {"path": relative}; the final volume (null when the load never ended).
  static json load(const std::string& relative, double seconds = 120) {
    auto r = post_json(*make_client(server_->port()), "/v1/volumes", {{"path", relative}});
    EXPECT_TRUE(r && (r->status == 200 || r->status == 202)) << relative << ": " << (r ? r->body : "no answer");
    if (!r) return nullptr;
    return wait_loaded(server_->port(), json::parse(r->body, nullptr, false).value("id", ""), seconds);
  }
  // The load fails, its error says `what` and names no absolute path of ours.
  static void expect_refused(const std::string& relative, const std::string& what) {
    const json v = load(relative);
    EXPECT_EQ(v.value("status", ""), "failed") << relative << " loaded: " << v.dump().substr(0, 300);
    const std::string error = v.value("error", "");
    EXPECT_NE(error.find(what), std::string::npos) << relative << ": " << error;
    EXPECT_EQ(error.find((*root_ / "data").string()), std::string::npos) << error;
  }
  static void expect_ready(const std::string& relative) {
    const json v = load(relative);
    EXPECT_EQ(v.value("status", ""), "ready") << relative << ": " << v.dump().substr(0, 400);
  }

  static fs::path* root_;
  static server::Server* server_;
};
fs::path* Confinement::root_ = nullptr;
server::Server* Confinement::server_ = nullptr;

TEST_F(Confinement, FolderEntriesLeadingOutAreNotRead) {
  // Each entry alone is refused by name ...
  auto one = post_json(*make_client(server_->port()), "/v1/volumes", {{"path", "links/IM_0001.dcm"}});
  ASSERT_TRUE(one);
  EXPECT_EQ(one->status, 403) << one->body;
  // ... and the folder of them loads nothing.
  expect_refused("links", "outside the data folder");
  // Symlinks that stay inside (absolute ones too) load.
  expect_ready("inlinks");
  // A series with one entry leading out: loads without it, and says so.
  const json v = load("mixed");
  ASSERT_EQ(v.value("status", ""), "ready") << v.dump().substr(0, 400);
  EXPECT_EQ(v["dims"], json(make_phantom("cone").dims));
  bool said = false;
  for (const json& w : v.value("warnings", json::array()))
    said = said || (w.get<std::string>().find("zz-extra.dcm") != std::string::npos &&
                    w.get<std::string>().find("outside the data folder") != std::string::npos);
  EXPECT_TRUE(said) << v["warnings"].dump();
  EXPECT_EQ(v["warnings"].dump().find((*root_ / "data").string()), std::string::npos) << v["warnings"].dump();
}

TEST_F(Confinement, HeaderWhoseImageLeadsOutIsRefused) {
  expect_ready("q.hdr");
  expect_ready("q.img");
  expect_refused("p.hdr", "outside the data folder");
}

TEST_F(Confinement, NrrdDataFilesLeadingOutAreRefused) {
  expect_refused("abs-out.nhdr", "outside the data folder");
  expect_refused("list-out.nhdr", "outside the data folder");
  expect_refused("sub/rel-out.nhdr", "outside");
  expect_refused("link-out.nhdr", "outside");
  // An absolute name inside the data folder is fine.
  expect_ready("abs-in.nhdr");
}

TEST_F(Confinement, HardLinkInsideTheDataFolderIsInside) {
  // A name inside the folder: read like any file there (server/README.md).
  expect_ready("hard.nii");
}

TEST_F(Confinement, FifoIsRefusedAtOnceAndLoadingGoesOn) {
  const fs::path fifo = *root_ / "data" / "fifo.nii";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0) << std::strerror(errno);
  const auto t0 = Clock::now();
  auto r = post_json(*make_client(server_->port()), "/v1/volumes", {{"path", "fifo.nii"}});
  ASSERT_TRUE(r);
  const std::string id = json::parse(r->body, nullptr, false).value("id", "");
  json v = wait_loaded(server_->port(), id, 10);
  const double fifo_s = std::chrono::duration<double>(Clock::now() - t0).count();
  if (v.is_null()) {
    // Stuck in open(): a writer (opened and closed) lets it go on.
    const int w = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
    if (w >= 0) ::close(w);
    v = wait_loaded(server_->port(), id, 30);
  }
  EXPECT_LT(fifo_s, 5) << "the FIFO load blocked a loader";
  EXPECT_EQ(v.value("status", ""), "failed") << v.dump();
  const std::string error = v.value("error", "");
  EXPECT_NE(error.find("fifo.nii"), std::string::npos) << error;
  EXPECT_NE(error.find("FIFO"), std::string::npos) << error;
  // A load posted after it still runs.
  expect_ready("cone.nii");
  // As an NRRD data file, and as an entry of a DICOM folder, it is refused too.
  write_bytes(*root_ / "data" / "fifo-data.nhdr", std::string(kNhdr) + "data file: fifo.nii\n");
  expect_refused("fifo-data.nhdr", "FIFO");
  fs::create_directories(*root_ / "data" / "ct-fifo");
  fs::copy(*root_ / "data" / "ct", *root_ / "data" / "ct-fifo");
  ASSERT_EQ(::mkfifo((*root_ / "data" / "ct-fifo" / "pipe").c_str(), 0600), 0);
  expect_ready("ct-fifo");
}

TEST_F(Confinement, CharacterDeviceIsRefused) {
  const fs::path dev = *root_ / "data" / "null.nii";
  if (::mknod(dev.c_str(), S_IFCHR | 0600, makedev(1, 3)) != 0)
    GTEST_SKIP() << "cannot make a device node here: " << std::strerror(errno);
  expect_refused("null.nii", "character device");
}

// A failed load of the data folder itself names it ".", not by its path.
TEST(ConfinementRoot, FailedLoadOfTheDataFolderNamesNoAbsolutePath) {
  const fs::path data = testing::scratch_dir("server_faults_confinement_root");
  write_bytes(data / "notes.txt", "not an image\n");
  const std::unique_ptr<server::Server> server(start_data_server(data));
  auto r = post_json(*make_client(server->port()), "/v1/volumes", {{"path", "."}});
  ASSERT_TRUE(r);
  const json v = wait_loaded(server->port(), json::parse(r->body, nullptr, false).value("id", ""), 60);
  ASSERT_EQ(v.value("status", ""), "failed") << v.dump();
  const std::string error = v.value("error", "");
  EXPECT_FALSE(error.empty());
  EXPECT_EQ(error.find(fs::canonical(data).string()), std::string::npos) << error;
  EXPECT_EQ(error.find(data.string()), std::string::npos) << error;
}

}  // namespace
}  // namespace isocast::faults
