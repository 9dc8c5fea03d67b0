// Loading a series from a real Orthanc (Debian's package, scripts/setup.sh):
// Orthanc runs on 127.0.0.1 with its storage in a temporary folder; a
// phantom CT series written by samples/dicom_writer.h is uploaded, loaded
// through isocast from Orthanc and from disk, and the two must agree.
#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>

#include "samples/dicom_writer.h"
#include "server/server.h"
#include "tests/common/testing.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

constexpr const char* kOrthanc = "/usr/sbin/Orthanc";
constexpr const char* kSeriesUid = "2.25.301766871449375061466210389826447382185";
constexpr const char* kStudyUid = "2.25.301766871449375061466210389826447382186";
constexpr const char* kDicomWebPlugin = "/usr/share/orthanc/plugins/libOrthancDicomWeb.so";

int free_port() {
  const int s = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  const bool ok = bind(s, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
                  getsockname(s, reinterpret_cast<sockaddr*>(&a), &len) == 0;
  close(s);
  return ok ? ntohs(a.sin_port) : -1;
}

std::set<std::string> temp_entries(const std::string& prefix) {
  std::set<std::string> out;
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path()))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.insert(e.path().string());
  return out;
}

// Orthanc on loopback, storage and index in a fresh temporary folder. Its
// port is found by binding port 0 and closing, so another process may take
// it before Orthanc binds it: each attempt has a name of its own, the
// attempt counts as started only when /system answers with that name (not
// another process's Orthanc on the same port), and an Orthanc that exited
// (port taken) is tried again on another port.
class OrthancProcess {
 public:
  OrthancProcess() {
    std::string templ = (fs::temp_directory_path() / "isocast-test-orthanc-XXXXXX").string();
    if (!mkdtemp(templ.data())) return;
    dir_ = templ;
    fs::permissions(dir_, fs::perms::all);  // Orthanc runs as nobody
    for (int attempt = 0; attempt < 5 && !started_; ++attempt) {
      stop();
      port_ = free_port();
      if (port_ <= 0) continue;
      name_ = "isocast-test-" + std::to_string(getpid()) + "-" + std::to_string(attempt);
      spawn(dir_ / name_);
      started_ = wait_started();
    }
  }
  ~OrthancProcess() {
    stop();
    std::error_code ec;
    if (!dir_.empty()) fs::remove_all(dir_, ec);
  }
  // True once this instance answered /system under its own name.
  bool ready() const { return started_; }
  std::string log() const {
    std::ifstream in(dir_ / name_ / "orthanc.log");
    std::ostringstream s;
    s << in.rdbuf();
    return s.str();
  }
  int port() const { return port_; }
  std::string url() const { return "http://127.0.0.1:" + std::to_string(port_); }

 private:
  void spawn(const fs::path& dir) {
    fs::create_directories(dir);
    fs::permissions(dir, fs::perms::all);
    const json cfg{{"Name", name_},
                   {"StorageDirectory", (dir / "storage").string()},
                   {"IndexDirectory", (dir / "index").string()},
                   {"HttpPort", port_},
                   {"DicomServerEnabled", false},
                   {"RemoteAccessAllowed", false},
                   {"AuthenticationEnabled", false},
                   {"HttpServerEnabled", true},
                   {"Plugins", json::array({kDicomWebPlugin})},
                   {"DicomWeb", {{"Enable", true}, {"Root", "/dicom-web/"}}}};
    std::ofstream(dir / "orthanc.json") << cfg.dump(2);
    const std::string log = (dir / "orthanc.log").string(), conf = (dir / "orthanc.json").string();
    pid_ = fork();
    if (pid_ == 0) {
      setpgid(0, 0);
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (fd >= 0) {
        dup2(fd, 1);
        dup2(fd, 2);
      }
      if (geteuid() == 0)
        execl("/usr/sbin/runuser", "runuser", "-u", "nobody", "--", kOrthanc, conf.c_str(), nullptr);
      else
        execl(kOrthanc, kOrthanc, conf.c_str(), nullptr);
      _exit(127);
    }
    setpgid(pid_, pid_);
  }
  // Waits (bounded) until /system answers with this attempt's name; false
  // at once when the process has exited.
  bool wait_started() {
    httplib::Client cli("127.0.0.1", port_);
    cli.set_connection_timeout(1, 0);
    for (int i = 0; i < 300; ++i) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        return false;
      }
      if (auto r = cli.Get("/system"); r && r->status == 200) {
        const json sys = json::parse(r->body, nullptr, false);
        return sys.is_object() && sys.value("Name", "") == name_;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return false;
  }
  void stop() {
    if (pid_ > 0) {
      kill(-pid_, SIGTERM);
      int status = 0;
      waitpid(pid_, &status, 0);
    }
    pid_ = -1;
  }

  fs::path dir_;
  std::string name_;
  int port_ = -1;
  pid_t pid_ = -1;
  bool started_ = false;
};

// A small int16 CT volume with structure on every axis and a non-trivial affine.
Volume test_volume(std::int64_t slices = 12) {
  const std::array<std::int64_t, 3> dims{24, 20, slices};
  std::vector<std::int16_t> v(dims[0] * dims[1] * dims[2]);
  for (std::int64_t k = 0; k < dims[2]; ++k)
    for (std::int64_t j = 0; j < dims[1]; ++j)
      for (std::int64_t i = 0; i < dims[0]; ++i) {
        const double r2 = (i - 11.5) * (i - 11.5) + (j - 9.5) * (j - 9.5) + 4.0 * (k - 5.5) * (k - 5.5);
        v[i + dims[0] * (j + dims[1] * k)] = static_cast<std::int16_t>(r2 < 60 ? 900 - 3 * r2 + i : -800 + j);
      }
  Mat4 m = Mat4::identity();
  m(0, 0) = 0.75;
  m(1, 1) = 0.75;
  m(2, 2) = 2.5;
  m(0, 3) = -9;
  m(1, 3) = -7.5;
  m(2, 3) = 30;
  Volume vol = Volume::from_int16(dims, std::move(v), m);
  vol.modality = "CT";
  return vol;
}

json wait_ready(httplib::Client& cli, const std::string& id) {
  for (int i = 0; i < 600; ++i) {
    auto r = cli.Get("/v1/volumes/" + id);
    if (!r) break;
    const json j = json::parse(r->body);
    if (j["status"] != "loading" && j["status"] != "unloaded") return j;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return {};
}

TEST(ServerOrthanc, SeriesFromOrthancEqualsTheSeriesOnDisk) {
  ASSERT_TRUE(fs::exists(kOrthanc)) << kOrthanc << " is missing: install Debian's orthanc (scripts/setup.sh)";
  ASSERT_TRUE(fs::exists(kDicomWebPlugin)) << kDicomWebPlugin << " is missing: install orthanc-dicomweb (scripts/setup.sh)";
  const auto temp_before = temp_entries("isocast-orthanc-");
  const fs::path data = testing::scratch_dir("server_orthanc");
  DicomWriteOptions opt;
  opt.series_uid = kSeriesUid;
  opt.study_uid = kStudyUid;
  const std::vector<fs::path> files = write_dicom_series(test_volume(), data / "series", opt);
  {
    OrthancProcess orthanc;
    ASSERT_GT(orthanc.port(), 0);
    ASSERT_TRUE(orthanc.ready()) << "Orthanc did not start:\n" << orthanc.log();
    // Upload the series.
    httplib::Client up("127.0.0.1", orthanc.port());
    for (const fs::path& f : files) {
      std::ifstream in(f, std::ios::binary);
      std::ostringstream s;
      s << in.rdbuf();
      auto r = up.Post("/instances", s.str(), "application/dicom");
      ASSERT_TRUE(r);
      ASSERT_EQ(r->status, 200) << r->body;
    }
    ServerConfig c;
    c.port = 0;
    c.access_log = "off";  // quiet output: a failure stays readable
    c.phantoms = false;
    c.data = data;
    c.orthanc = orthanc.url();
    Server server(c);
    server.start();
    httplib::Client cli("127.0.0.1", server.port());
    cli.set_read_timeout(60, 0);
    auto post = [&](const json& body) { return cli.Post("/v1/volumes", body.dump(), "application/json"); };
    auto from_orthanc = post({{"orthanc", {{"url", orthanc.url() + "/"}, {"series", kSeriesUid}}}});
    ASSERT_TRUE(from_orthanc->status == 202 || from_orthanc->status == 200) << from_orthanc->body;
    auto from_web = post({{"dicomweb", {{"url", orthanc.url() + "/dicom-web/"}, {"study", kStudyUid}, {"series", kSeriesUid}}}});
    ASSERT_TRUE(from_web->status == 202 || from_web->status == 200) << from_web->body;
    auto from_disk = post({{"path", "series"}});
    ASSERT_TRUE(from_disk->status == 202 || from_disk->status == 200) << from_disk->body;
    const std::string oid = json::parse(from_orthanc->body)["id"], did = json::parse(from_disk->body)["id"];
    const std::string wid = json::parse(from_web->body)["id"];
    json a = wait_ready(cli, oid), b = wait_ready(cli, did), w = wait_ready(cli, wid);
    ASSERT_EQ(a["status"], "ready") << a.dump();
    ASSERT_EQ(b["status"], "ready") << b.dump();
    ASSERT_EQ(w["status"], "ready") << w.dump();
    EXPECT_EQ(w["source"], "dicomweb");
    EXPECT_EQ(a["dims"], json({24, 20, 12}));
    for (const char* k : {"dims", "spacing", "affine", "histogram", "modality", "sample_type", "default_iso"}) {
      EXPECT_EQ(a[k], b[k]) << k;
      EXPECT_EQ(w[k], b[k]) << k;
    }
    EXPECT_EQ(a["affine"][0], json({0.75, 0.0, 0.0, -9.0}));
    // The same scene renders to the same bytes from either volume.
    const json scene = {{"width", 40}, {"height", 30}, {"tissues", {{{"iso", 300}}}}};
    json sa = scene, sb = scene;
    sa["volume"] = oid;
    sb["volume"] = did;
    auto ra = cli.Post("/v1/renders", sa.dump(), "application/json");
    auto rb = cli.Post("/v1/renders", sb.dump(), "application/json");
    ASSERT_EQ(ra->status, 200) << ra->body;
    ASSERT_EQ(rb->status, 200) << rb->body;
    EXPECT_EQ(ra->body, rb->body);
    json sw = scene;
    sw["volume"] = wid;
    auto rw = cli.Post("/v1/renders", sw.dump(), "application/json");
    ASSERT_EQ(rw->status, 200) << rw->body;
    EXPECT_EQ(rw->body, rb->body);
    // Browsing by QIDO-RS (issue 15): the study by PatientID and modality,
    // its series by number; nothing but QIDO-RS's keys is forwarded.
    {
      auto studies = cli.Get("/v1/studies?PatientID=ISOCAST-PHANTOM&ModalitiesInStudy=CT");
      ASSERT_EQ(studies->status, 200) << studies->body;
      const json list = json::parse(studies->body)["studies"];
      ASSERT_EQ(list.size(), 1u) << studies->body;
      EXPECT_EQ(list[0]["study"], kStudyUid);
      EXPECT_EQ(list[0]["patient_id"], "ISOCAST-PHANTOM");
      EXPECT_EQ(list[0]["modalities"], json({"CT"}));
      EXPECT_EQ(list[0]["series"], 1);
      auto none = cli.Get("/v1/studies?PatientID=NOBODY");
      ASSERT_EQ(none->status, 200) << none->body;
      EXPECT_EQ(json::parse(none->body)["studies"].size(), 0u);
      auto other = cli.Get("/v1/studies?PatientID=ISOCAST-PHANTOM&expand=1");
      EXPECT_EQ(other->status, 400);
      EXPECT_EQ(json::parse(other->body)["field"], "expand");
      auto series = cli.Get(std::string("/v1/studies/") + kStudyUid + "/series");
      ASSERT_EQ(series->status, 200) << series->body;
      const json sl = json::parse(series->body)["series"];
      ASSERT_EQ(sl.size(), 1u) << series->body;
      EXPECT_EQ(sl[0]["uid"], kSeriesUid);
      EXPECT_EQ(sl[0]["number"], 1);
      EXPECT_EQ(sl[0]["modality"], "CT");
      EXPECT_EQ(sl[0]["instances"], 12);
      auto unknown = cli.Get("/v1/studies/2.25.9/series");
      ASSERT_EQ(unknown->status, 200) << unknown->body;
      EXPECT_EQ(json::parse(unknown->body)["series"].size(), 0u);
    }
    // Identity (issue 18): posted again unchanged, the same ids; once the
    // series gains an instance in Orthanc, new ids (keyed on the instances
    // and LastUpdate, or the QIDO-RS instance UIDs), the old ones 410.
    EXPECT_EQ(json::parse(post({{"orthanc", {{"series", kSeriesUid}}}})->body)["id"], oid);
    EXPECT_EQ(json::parse(post({{"dicomweb", {{"study", kStudyUid}, {"series", kSeriesUid}}}})->body)["id"], wid);
    {
      const std::vector<fs::path> longer = write_dicom_series(test_volume(13), data / "longer", opt);
      std::ifstream in(longer.back(), std::ios::binary);
      std::ostringstream extra;
      extra << in.rdbuf();
      auto r = up.Post("/instances", extra.str(), "application/dicom");
      ASSERT_TRUE(r);
      ASSERT_EQ(r->status, 200) << r->body;
    }
    const std::string oid2 = json::parse(post({{"orthanc", {{"series", kSeriesUid}}}})->body)["id"];
    const std::string wid2 =
        json::parse(post({{"dicomweb", {{"study", kStudyUid}, {"series", kSeriesUid}}}})->body)["id"];
    EXPECT_NE(oid2, oid);
    EXPECT_NE(wid2, wid);
    for (const std::string& gone : {oid, wid}) {
      auto g = cli.Get("/v1/volumes/" + gone);
      ASSERT_TRUE(g);
      EXPECT_EQ(g->status, 410) << g->body;
      EXPECT_NE(g->body.find("13 instances"), std::string::npos) << g->body;
      auto rr = cli.Post("/v1/renders", json({{"volume", gone}, {"width", 8}, {"height", 8}}).dump(), "application/json");
      EXPECT_EQ(rr->status, 410) << rr->body;
    }
    EXPECT_EQ(wait_ready(cli, oid2)["dims"], json({24, 20, 13}));
    EXPECT_EQ(wait_ready(cli, wid2)["dims"], json({24, 20, 13}));
    // DICOMweb: only the configured root; an unknown series fails by name.
    auto web_other = post({{"dicomweb", {{"url", "http://127.0.0.1:1/dicom-web"}, {"study", kStudyUid}, {"series", kSeriesUid}}}});
    EXPECT_EQ(web_other->status, 403);
    EXPECT_EQ(json::parse(web_other->body)["field"], "dicomweb.url");
    auto web_bad = post({{"dicomweb", {{"study", "1.2/../x"}, {"series", kSeriesUid}}}});
    EXPECT_EQ(json::parse(web_bad->body)["field"], "dicomweb.study");
    auto web_unknown = post({{"dicomweb", {{"study", kStudyUid}, {"series", "2.25.2"}}}});
    const json wu = wait_ready(cli, json::parse(web_unknown->body)["id"]);
    EXPECT_EQ(wu["status"], "failed");
    EXPECT_NE(wu["error"].get<std::string>().find("2.25.2"), std::string::npos) << wu.dump();
    // Another server's URL is refused; an unknown series fails to load, by name.
    auto other = post({{"orthanc", {{"url", "http://127.0.0.1:1"}, {"series", kSeriesUid}}}});
    EXPECT_EQ(other->status, 403);
    EXPECT_EQ(json::parse(other->body)["field"], "orthanc.url");
    auto unknown = post({{"orthanc", {{"series", "2.25.1"}}}});
    const json u = wait_ready(cli, json::parse(unknown->body)["id"]);
    EXPECT_EQ(u["status"], "failed");
    EXPECT_NE(u["error"].get<std::string>().find("2.25.1"), std::string::npos) << u.dump();
    auto missing = post({{"orthanc", json::object()}});
    EXPECT_EQ(json::parse(missing->body)["field"], "orthanc.series");
  }
  // No temporary folder left behind, by the server or by this test.
  EXPECT_EQ(temp_entries("isocast-orthanc-"), temp_before);
}

}  // namespace
}  // namespace isocast::server
