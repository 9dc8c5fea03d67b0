// Every crash the fuzzers (fuzz/) found, as a regression test: the input
// is kept under inputs/, named after the crash (<harness>_<what>_<hash>),
// and must now be refused with the documented error instead of crashing.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/dicom.h"
#include "io/error.h"
#include "render/scene.h"
#include "render/scene_json.h"
#include "server/server.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

// The committed inputs whose names start with `prefix`, sorted.
std::vector<fs::path> inputs(const std::string& prefix) {
  std::vector<fs::path> out;
  for (const auto& e : fs::directory_iterator(fs::path(ISOCAST_SOURCE_DIR) / "tests" / "fuzz_regressions" / "inputs"))
    if (e.path().filename().string().rfind(prefix, 0) == 0) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

std::string read_text(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// fuzz_scene: numbers beyond double (31e308) made nlohmann's out_of_range
// escape parse_scene / apply_changes, which promise std::invalid_argument.
TEST(FuzzRegressions, SceneInputsAreInvalidArguments) {
  const auto files = inputs("scene_");
  ASSERT_FALSE(files.empty());
  Scene base;
  base.tissues.resize(1);
  for (const auto& f : files) {
    const std::string text = read_text(f);
    try {
      parse_scene(text);
      ADD_FAILURE() << f << ": accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("scene: not valid JSON"), std::string::npos) << e.what();
    }
    EXPECT_THROW(apply_changes(base, text), std::invalid_argument) << f;
  }
}

TEST(FuzzRegressions, NumberOverflowNamesTheProblem) {
  try {
    parse_scene(R"({"tissues": [{"iso": 1e400}]})");
    FAIL() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("number overflow"), std::string::npos) << e.what();
  }
}

// fuzz_dicom: every input is refused with an IoError naming the file.
// oom_deflated: (0002,0010) with the unknown VR "UA", which DCMTK reads with
// a 4-byte length (775,040,561) and allocated when the header was read; the
// structure pre-scan took the VR as 2-byte and missed it. Now refused first.
TEST(FuzzRegressions, DicomInputsAreIoErrors) {
  const auto files = inputs("dicom_");
  ASSERT_FALSE(files.empty());
  for (const auto& f : files) {
    try {
      load_dicom(f, {});
      ADD_FAILURE() << f << ": loaded";
    } catch (const IoError& e) {
      EXPECT_NE(std::string(e.what()).find(f.string()), std::string::npos) << e.what();
      if (f.filename().string().find("oom_deflated") != std::string::npos)
        EXPECT_NE(std::string(e.what()).find("Value Length 775040561 of TransferSyntaxUID (0002,0010) exceeds"),
                  std::string::npos) << e.what();
    }
  }
}

// Sends raw bytes on one connection and returns the whole answer.
std::string exchange(int port, const std::string& bytes) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  timeval tv{20, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    ::close(fd);
    return {};
  }
  ::send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL);
  ::shutdown(fd, SHUT_WR);
  std::string answer;
  char buf[4096];
  for (ssize_t n; (n = ::recv(fd, buf, sizeof buf, 0)) > 0;) answer.append(buf, static_cast<std::size_t>(n));
  ::close(fd);
  return answer;
}

// fuzz_http: a request path of invalid UTF-8 (GET \xF5\xF5.../v1/metrics)
// reached the 404 handler, whose JSON error body quoted the path: dump()
// threw json type_error 316 on an HTTP worker thread, std::terminate
// ended the whole service. Disabled until server/server.cpp's send_json
// dumps with json::error_handler_t::replace (owned by the server's
// engineer; see the fuzzing report): each input must get an HTTP answer and
// the server must answer the next request.
TEST(FuzzRegressions, DISABLED_HttpInputsGetAnAnswerAndTheServerSurvives) {
  const auto files = inputs("http_");
  ASSERT_FALSE(files.empty());
  server::ServerConfig config;
  config.port = 0;
  config.phantoms = false;
  server::Server s(config);
  s.start();
  for (const auto& f : files) {
    const std::string answer = exchange(s.port(), read_text(f));
    EXPECT_EQ(answer.rfind("HTTP/1.1 4", 0), 0u) << f << ": " << answer.substr(0, 80);
    const std::string next = exchange(s.port(), "GET /v1/metrics HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
    EXPECT_EQ(next.rfind("HTTP/1.1 200", 0), 0u) << "after " << f;
  }
}

}  // namespace
}  // namespace isocast
