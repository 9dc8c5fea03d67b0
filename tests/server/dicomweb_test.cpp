// The DICOMweb (WADO-RS) source without a PACS: RFC 2046 multipart
// splitting on hand-made bodies, and a series retrieved from a small
// in-test HTTP server that answers like one, compared with the series read
// from disk; errors leave no temporary folder behind.
#include <gtest/gtest.h>
#include <httplib.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <thread>

#include "io/error.h"
#include "io/load.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/dicomweb.h"
#include "tests/common/testing.h"

namespace isocast::server {
namespace {

namespace fs = std::filesystem;

constexpr const char* kStudy = "2.25.11";
constexpr const char* kSeries = "2.25.12";

// Binary payloads with CRLFs, dashes and NULs, as DICOM files have.
std::vector<std::string> payloads() {
  std::vector<std::string> p;
  for (int n : {1, 300, 17}) {
    std::string s;
    for (int i = 0; i < n; ++i) s += static_cast<char>((i * 37 + n) % 256);
    s += "\r\n--bound\r\n-";  // a near-boundary that is not one
    s += std::string(1, '\0');
    p.push_back(s);
  }
  return p;
}

std::string multipart(const std::vector<std::string>& parts, const std::string& boundary, bool lengths,
                      bool close = true) {
  std::string body = "preamble, ignored\r\n";
  for (std::size_t i = 0; i < parts.size(); ++i) {
    body += "--" + boundary + (i == 0 ? " \t" : "") + "\r\nContent-Type: application/dicom\r\n";
    if (lengths) body += "Content-Length: " + std::to_string(parts[i].size()) + "\r\n";
    body += "\r\n" + parts[i] + "\r\n";
  }
  if (close) body += "--" + boundary + "--\r\nepilogue";
  return body;
}

TEST(DicomWebMultipart, BoundaryFromTheContentType) {
  EXPECT_EQ(multipart_boundary("multipart/related; type=\"application/dicom\"; boundary=abc-1", "u"), "abc-1");
  EXPECT_EQ(multipart_boundary("Multipart/Related;boundary=\"q r\";type=application/dicom", "u"), "q r");
  EXPECT_THROW(multipart_boundary("application/dicom", "u"), IoError);
  EXPECT_THROW(multipart_boundary("multipart/related; type=\"application/dicom\"", "u"), IoError);
  EXPECT_THROW(multipart_boundary("multipart/related; boundary=" + std::string(71, 'x'), "u"), IoError);
}

TEST(DicomWebMultipart, SplitsEveryPartByteForByte) {
  const std::vector<std::string> want = payloads();
  for (bool lengths : {false, true}) {
    const std::string body = multipart(want, "bound-42", lengths);
    const std::vector<MimePart> got = split_multipart(body, "bound-42", "u");
    ASSERT_EQ(got.size(), want.size());
    for (std::size_t i = 0; i < want.size(); ++i) {
      EXPECT_EQ(got[i].body, want[i]) << i;
      EXPECT_EQ(got[i].content_type, "application/dicom");
    }
  }
  // No preamble, a part without headers.
  const std::vector<MimePart> bare = split_multipart("--b\r\n\r\nxyz\r\n--b--", "b", "u");
  ASSERT_EQ(bare.size(), 1u);
  EXPECT_EQ(bare[0].body, "xyz");
  EXPECT_EQ(bare[0].content_type, "");
}

TEST(DicomWebMultipart, RefusesWhatDoesNotAddUp) {
  const std::vector<std::string> parts = payloads();
  auto fails = [](const std::string& body, const std::string& needle) {
    try {
      split_multipart(body, "bound-42", "http://pacs/x");
      ADD_FAILURE() << "accepted: " << needle;
    } catch (const IoError& e) {
      EXPECT_NE(std::string(e.what()).find("http://pacs/x"), std::string::npos);
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  // Truncated: no close delimiter (cut inside the last part's body).
  const std::string whole = multipart(parts, "bound-42", false);
  fails(whole.substr(0, whole.size() - 40), "truncated");
  const std::string with_lengths = multipart(parts, "bound-42", true);
  fails(with_lengths.substr(0, with_lengths.size() - 40), "Content-Length");
  // A Content-Length that does not end at the boundary.
  std::string wrong = multipart(parts, "bound-42", true);
  const std::string len = "Content-Length: " + std::to_string(parts[1].size());
  wrong.replace(wrong.find(len), len.size(), "Content-Length: " + std::to_string(parts[1].size() - 1));
  fails(wrong, "Content-Length");
  fails(multipart(parts, "bound-42", true, false), "Content-Length");
  fails("--bound-42\r\nContent-Length: 1x\r\n\r\na\r\n--bound-42--", "bad Content-Length");
  fails("--bound-42\r\nContent-Type: a\r\n", "empty line");
  fails("--bound-42\r\nno colon\r\n\r\na\r\n--bound-42--", "without ':'");
  fails("--bound-42--", "no part");
  fails("nothing here", "no boundary");
  fails("--bound-42xyz\r\n\r\na\r\n--bound-42--", "CRLF");
}

std::set<std::string> temp_entries(const std::string& prefix) {
  std::set<std::string> out;
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path()))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.insert(e.path().string());
  return out;
}

std::string read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// A WADO-RS series endpoint answering `body` under `content_type`.
struct FakeDicomWeb {
  FakeDicomWeb(std::string content_type, std::string body) {
    http.Get(std::string("/dicom-web/studies/") + kStudy + "/series/" + kSeries,
             [ct = std::move(content_type), b = std::move(body)](const httplib::Request& req, httplib::Response& res) {
               accept = req.get_header_value("Accept");
               authorization = req.get_header_value("Authorization");
               res.set_content(b, ct);
             });
    port = http.bind_to_any_port("127.0.0.1");
    thread = std::thread([this] { http.listen_after_bind(); });
    for (int i = 0; i < 200 && !http.is_running(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ~FakeDicomWeb() {
    http.stop();
    thread.join();
  }
  std::string root() const { return "http://127.0.0.1:" + std::to_string(port) + "/dicom-web/"; }
  httplib::Server http;
  std::thread thread;
  int port = -1;
  static inline std::string accept, authorization;
};

TEST(DicomWebSource, RetrievesTheSeriesAsOnDisk) {
  const fs::path dir = testing::scratch_dir("dicomweb_series");
  Volume cone = make_phantom("cone");
  DicomWriteOptions opt;
  opt.series_uid = kSeries;
  opt.study_uid = kStudy;
  std::vector<std::string> files;
  for (const fs::path& f : write_dicom_series(cone, dir, opt)) files.push_back(read_all(f));
  const auto before = temp_entries("isocast-orthanc-");
  const std::string boundary = "isocast-test-boundary";
  FakeDicomWeb pacs("multipart/related; type=\"application/dicom\"; boundary=" + boundary,
                    multipart(files, boundary, true));
  // Progress as the answer streams in (bytes of its Content-Length), then the instances.
  struct Recorder : Progress {
    void update(double f, std::string_view stage) override { seen.emplace_back(f, std::string(stage)); }
    std::vector<std::pair<double, std::string>> seen;
  } progress;
  const Volume got = load_dicomweb_series(pacs.root(), kStudy, kSeries, &progress);
  ASSERT_GE(progress.seen.size(), 3u);
  for (std::size_t i = 1; i < progress.seen.size(); ++i) EXPECT_GE(progress.seen[i].first, progress.seen[i - 1].first);
  EXPECT_TRUE(std::any_of(progress.seen.begin(), progress.seen.end(), [](const auto& p) {
    return p.second.rfind("retrieving the series (WADO-RS): ", 0) == 0 && p.first == 0.6;
  }));
  EXPECT_EQ(progress.seen.back().first, 1.0);
  // Every instance as stored: Orthanc and others transcode without transfer-syntax=*.
  EXPECT_EQ(FakeDicomWeb::accept, "multipart/related; type=\"application/dicom\"; transfer-syntax=*");
  const Volume disk = load_volume(dir);
  EXPECT_EQ(got.dims, disk.dims);
  EXPECT_EQ(got.to_float(), disk.to_float());
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) EXPECT_EQ(got.affine(r, c), disk.affine(r, c));
  EXPECT_EQ(temp_entries("isocast-orthanc-"), before);
}

// Credentials towards the source (config source_token, or source_user and
// source_password; $ISOCAST_SOURCE_*): sent as Authorization.
TEST(DicomWebSource, SendsTheConfiguredCredentials) {
  const fs::path dir = testing::scratch_dir("dicomweb_auth");
  DicomWriteOptions opt;
  opt.series_uid = kSeries;
  opt.study_uid = kStudy;
  std::vector<std::string> files;
  for (const fs::path& f : write_dicom_series(make_phantom("cone"), dir, opt)) files.push_back(read_all(f));
  FakeDicomWeb pacs("multipart/related; type=\"application/dicom\"; boundary=b0", multipart(files, "b0", false));
  SourceAuth token;
  token.token = "t0ken";
  load_dicomweb_series(pacs.root(), kStudy, kSeries, nullptr, token);
  EXPECT_EQ(FakeDicomWeb::authorization, "Bearer t0ken");
  SourceAuth basic;
  basic.user = "u";
  basic.password = "p";
  load_dicomweb_series(pacs.root(), kStudy, kSeries, nullptr, basic);
  EXPECT_EQ(FakeDicomWeb::authorization, "Basic dTpw");  // base64("u:p")
  load_dicomweb_series(pacs.root(), kStudy, kSeries, nullptr);
  EXPECT_EQ(FakeDicomWeb::authorization, "");
}

TEST(DicomWebSource, CredentialsComeFromTheFileOrTheEnvironment) {
  ServerConfig c;
  apply_config_json(R"({"source_user": "file-user", "source_password": "file-pass"})", &c, "serve.json");
  unsetenv("ISOCAST_SOURCE_TOKEN");
  unsetenv("ISOCAST_SOURCE_USER");
  load_source_auth(&c);
  EXPECT_EQ(c.source_auth.user, "file-user");
  EXPECT_EQ(c.source_auth.password, "file-pass");
  setenv("ISOCAST_SOURCE_TOKEN", "env-token", 1);
  load_source_auth(&c);
  EXPECT_EQ(c.source_auth.token, "env-token");
  EXPECT_EQ(c.source_auth.user, "");
  unsetenv("ISOCAST_SOURCE_TOKEN");
  ServerConfig both;
  apply_config_json(R"({"source_token": "t", "source_user": "u", "source_password": "p"})", &both, "serve.json");
  EXPECT_THROW(load_source_auth(&both), std::invalid_argument);
  ServerConfig no_password;
  apply_config_json(R"({"source_user": "u"})", &no_password, "serve.json");
  EXPECT_THROW(load_source_auth(&no_password), std::invalid_argument);
}

TEST(DicomWebSource, ErrorsNameTheUrlAndLeaveNothingBehind) {
  const auto before = temp_entries("isocast-orthanc-");
  {
    // Truncated answer.
    FakeDicomWeb pacs("multipart/related; boundary=b", "--b\r\n\r\nDICM");
    try {
      load_dicomweb_series(pacs.root(), kStudy, kSeries, nullptr);
      ADD_FAILURE() << "a truncated answer was accepted";
    } catch (const IoError& e) {
      EXPECT_NE(std::string(e.what()).find("/dicom-web/studies/"), std::string::npos) << e.what();
    }
  }
  {
    // Parts that are not DICOM: written, then refused by the loader; the
    // temporary folder goes all the same.
    FakeDicomWeb pacs("multipart/related; boundary=b", "--b\r\n\r\nnot dicom\r\n--b--");
    EXPECT_THROW(load_dicomweb_series(pacs.root(), kStudy, kSeries, nullptr), IoError);
  }
  {
    FakeDicomWeb pacs("application/json", "[]");
    EXPECT_THROW(load_dicomweb_series(pacs.root(), kStudy, kSeries, nullptr), IoError);
    EXPECT_THROW(load_dicomweb_series(pacs.root(), "1.2/../3", kSeries, nullptr), IoError);
    EXPECT_THROW(load_dicomweb_series(pacs.root(), kStudy, "2.25.99", nullptr), IoError);  // 404
  }
  EXPECT_EQ(temp_entries("isocast-orthanc-"), before);
}

}  // namespace
}  // namespace isocast::server
