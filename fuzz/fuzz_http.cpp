// libFuzzer: one input = the raw bytes a client sends on one TCP connection
// to an in-process isocast::server::Server (127.0.0.1, a free port, started
// once). The bytes go through cpp-httplib's request parsing into the real
// /v1 handlers; the harness half-closes the connection and reads the answer
// until the server closes it (or a 20 s receive timeout: a hang is then
// reported by libFuzzer's -timeout). A crash in any server thread aborts the
// process, which libFuzzer reports.
//
// The data folder (a private temporary folder) holds two small volumes,
// cube.nii and voxel.nii; images are capped at 64 x 64 so renders stay fast.
// The body limit is the default (1 MiB): scripts/fuzz.sh lets inputs grow
// past it (-max_len) so the limits of server/http_guard.h are reached.
// With ISOCAST_FUZZ_HTTP_SEEDS=DIR set, the harness instead writes seed
// requests into DIR (after loading both volumes and making one render, so
// the seeds name real volume and render ids) and exits.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "io/load.h"
#include "samples/phantoms.h"
#include "server/server.h"

namespace {

namespace fs = std::filesystem;

std::unique_ptr<isocast::server::Server> g_server;
fs::path g_data;

// A connected loopback socket. A signal (libFuzzer's timers) may interrupt
// connect(): then a new socket is tried, not the run aborted.
int connect_loopback() {
  for (int attempt = 0; attempt < 100; ++attempt) {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    if (fd < 0) std::abort();
    timeval tv{20, 0};
    ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<std::uint16_t>(g_server->port()));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0) return fd;
    const int err = errno;
    ::close(fd);
    if (err != EINTR) {
      errno = err;
      std::perror("fuzz_http: connect");
      std::abort();
    }
  }
  std::fputs("fuzz_http: connect interrupted 100 times\n", stderr);
  std::abort();
}

// Sends `request` on a fresh connection, half-closes, returns the answer.
std::string exchange(const std::uint8_t* data, std::size_t size) {
  const int fd = connect_loopback();
  for (std::size_t sent = 0; sent < size;) {
    const ssize_t n = ::send(fd, data + sent, size - sent, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;  // the server may close early (413, a bad request line)
    sent += static_cast<std::size_t>(n);
  }
  ::shutdown(fd, SHUT_WR);
  std::string answer;
  char buf[65536];
  for (;;) {
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    answer.append(buf, static_cast<std::size_t>(n));
  }
  ::close(fd);
  // Until the server has let the connection go (bounded: 2 s): its thread
  // can still hold the connection's buffers after the answer's end reached
  // us, which libFuzzer's leak check after this input would report.
  for (int i = 0; i < 2000 && g_server->open_connections() > 0; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  return answer;
}

std::string exchange(const std::string& request) {
  return exchange(reinterpret_cast<const std::uint8_t*>(request.data()), request.size());
}

std::string post(const std::string& path, const std::string& body) {
  return "POST " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: " +
         std::to_string(body.size()) + "\r\n\r\n" + body;
}
std::string get(const std::string& path) { return "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"; }

// The value after `"key":"` in a JSON answer, or after "Key: " in headers.
std::string field(const std::string& answer, const std::string& prefix, char end) {
  const auto at = answer.find(prefix);
  if (at == std::string::npos) return {};
  const auto from = at + prefix.size();
  return answer.substr(from, answer.find(end, from) - from);
}

std::string load_volume_id(const std::string& name) {
  const std::string id = field(exchange(post("/v1/volumes", "{\"path\": \"" + name + "\"}")), "\"id\":\"", '"');
  for (int i = 0; i < 200 && exchange(get("/v1/volumes/" + id)).find("\"ready\"") == std::string::npos; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  return id;
}

void write_seeds(const fs::path& dir) {
  fs::create_directories(dir);
  const std::string cube = load_volume_id("cube.nii"), voxel = load_volume_id("voxel.nii");
  const std::string scene = "{\"volume\": \"" + cube + "\", \"width\": 32, \"height\": 32, \"tissues\": [{\"iso\": 5}]}";
  const std::string render = field(exchange(post("/v1/renders", scene)), "X-Render-Id: ", '\r');
  const auto nested = [](std::size_t n) { return std::string(n, '[') + std::string(n, ']'); };
  const std::string shell_tail = "ume\": \"" + cube + "\", \"iso\": 5}";
  const auto chunk = [](const std::string& data) {
    char size[16];
    std::snprintf(size, sizeof size, "%zx\r\n", data.size());
    return size + data + "\r\n";
  };
  const std::vector<std::string> seeds = {
      get("/v1/volumes"),
      get("/v1/volumes/" + cube),
      get("/v1/metrics"),
      get("/"),
      post("/v1/volumes", "{\"path\": \"voxel.nii\"}"),
      post("/v1/volumes", "{\"path\": \"../etc\"}"),
      post("/v1/renders", scene),
      post("/v1/renders", "{\"volume\": \"" + voxel + "\", \"quality\": \"interactive\", \"viewport\": [16, 16], "
                          "\"camera\": {\"projection\": \"perspective\", \"position\": [1, -20, 1], "
                          "\"look_at\": [1, 1, 1], \"up\": [0, 0, 1], \"fov_deg\": 30}, "
                          "\"tissues\": [{\"iso\": 0.5, \"color\": [1, 0, 0], \"opacity\": 0.5}, {\"iso\": 0.8}], "
                          "\"filter\": {\"name\": \"cubic\", \"B\": 0.3, \"C\": 0.3}, \"client\": \"a\"}"),
      get("/v1/renders/" + render),
      get("/v1/renders/" + render + "/image.png"),
      get("/v1/renders/" + render + "/depth.exr?tissue=0"),
      get("/v1/renders/" + render + "/depth?x=16&y=16"),
      post("/v1/renders/" + render + "/composite",
           "{\"tissues\": [{\"color\": [0, 1, 0], \"visible\": true}], \"light\": [0, 0, 1], "
           "\"phong\": {\"ambient\": 0.1, \"diffuse\": 0.7, \"specular\": 0.2, \"shininess\": 8}}"),
      post("/v1/shells", "{\"volume\": \"" + cube + "\", \"iso\": 5, \"filter\": \"trilinear\"}"),
      get("/v1/volumes") + get("/v1/metrics"),  // two requests on one connection
      get("/v1/health"),
      post("/v1/projections", "{\"volume\": \"" + cube + "\", \"mode\": \"mip\", \"width\": 16, \"height\": 16}"),
      // Issue 12: nesting at and far past the limit, chunked framing,
      // conflicting lengths, a coded body, a foreign Origin.
      post("/v1/renders", "{\"volume\": \"" + cube + "\", \"x\": " + nested(63) + "}"),
      post("/v1/renders", "{\"volume\": \"" + cube + "\", \"x\": " + nested(100000) + "}"),
      "POST /v1/shells HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
      "Transfer-Encoding: chunked\r\n\r\n5\r\n{\"vol\r\n" + chunk(shell_tail) + "0\r\n\r\n",
      "GET /v1/volumes HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\nContent-Length: 2\r\n\r\n{}",
      "POST /v1/renders HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Encoding: gzip\r\n"
      "Content-Length: 2\r\n\r\n{}",
      "GET /v1/volumes HTTP/1.1\r\nHost: 127.0.0.1\r\nOrigin: http://elsewhere.example\r\n\r\n",
  };
  for (std::size_t i = 0; i < seeds.size(); ++i)
    std::ofstream(dir / ("seed_" + std::to_string(i) + ".http"), std::ios::binary) << seeds[i];
  std::printf("fuzz_http: %zu seeds in %s (cube %s, voxel %s, render %s)\n", seeds.size(), dir.c_str(),
              cube.c_str(), voxel.c_str(), render.c_str());
}

void stop_server() {
  g_server.reset();
  std::error_code ignored;
  fs::remove_all(g_data, ignored);
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  g_data = fs::temp_directory_path() / ("fuzz_http-" + std::to_string(::getpid()));
  fs::create_directories(g_data);
  isocast::save_volume(isocast::make_phantom("cube"), g_data / "cube.nii");
  isocast::save_volume(isocast::make_phantom("voxel"), g_data / "voxel.nii");
  isocast::server::ServerConfig config;
  config.port = 0;
  config.data = g_data;
  config.phantoms = false;
  config.max_image = 64;
  config.max_tissues = 4;
  config.max_queue = 4;
  config.render_threads = 1;
  config.http_threads = 2;
  config.render_timeout_s = 10;
  config.render_cache_bytes = 4ll << 20;
  config.shell_cache_bytes = 4ll << 20;
  // Every line formatted and written, where it floods nothing (server/access_log.h).
  config.access_log = "/dev/null";
  g_server = std::make_unique<isocast::server::Server>(config);
  g_server->start();
  std::atexit(stop_server);
  if (const char* seeds = std::getenv("ISOCAST_FUZZ_HTTP_SEEDS")) {
    write_seeds(seeds);
    std::exit(0);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  exchange(data, size);
  return 0;
}
