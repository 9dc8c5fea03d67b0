// The service probed as a hostile client on loopback would (issue 12): raw
// sockets, hand-made requests, each expecting the specific refusal and a
// server that still answers afterwards. Timing checks compare with an idle
// baseline measured in the same test. Attackers connect from 127.0.0.2 so
// the per-address cap can tell them from the measured client (127.0.0.1).
#include <gtest/gtest.h>
#include <zlib.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <thread>
#include <vector>

#include "render/grid.h"
#include "render/json_text.h"
#include "render/projection_json.h"
#include "render/scene_json.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/server.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::server {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// ---------------------------------------------------------------------------
// Raw HTTP over loopback.

int connect_from(int port, const char* from = "127.0.0.1") {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  sockaddr_in src{};
  src.sin_family = AF_INET;
  ::inet_pton(AF_INET, from, &src.sin_addr);
  sockaddr_in dst{};
  dst.sin_family = AF_INET;
  dst.sin_port = htons(static_cast<std::uint16_t>(port));
  dst.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::bind(fd, reinterpret_cast<sockaddr*>(&src), sizeof src) != 0 ||
      ::connect(fd, reinterpret_cast<sockaddr*>(&dst), sizeof dst) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

// Sends everything it can; false once the peer stops taking bytes.
bool send_all(int fd, const std::string& bytes) {
  for (std::size_t sent = 0; sent < bytes.size();) {
    const ssize_t n = ::send(fd, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) return false;
    sent += static_cast<std::size_t>(n);
  }
  return true;
}

struct Answer {
  int status = -1;  // -1: no answer (closed, reset or timed out)
  std::string head, body;
  double ms = 0;
  std::string header(const std::string& name) const {
    std::string h = head;
    std::transform(h.begin(), h.end(), h.begin(), [](unsigned char c) { return std::tolower(c); });
    std::string n = name;
    std::transform(n.begin(), n.end(), n.begin(), [](unsigned char c) { return std::tolower(c); });
    const auto at = h.find("\r\n" + n + ":");
    if (at == std::string::npos) return "";
    const auto from = head.find_first_not_of(' ', at + n.size() + 3);
    return head.substr(from, head.find("\r\n", from) - from);
  }
  json error() const { return json::parse(body, nullptr, false); }
};

// Reads one answer (head and Content-Length body), waiting at most `seconds`.
Answer read_answer(int fd, double seconds) {
  Answer a;
  const auto t0 = Clock::now();
  std::string in;
  for (;;) {
    const auto head_end = in.find("\r\n\r\n");
    if (head_end != std::string::npos) {
      a.head = in.substr(0, head_end + 2);
      const std::string cl = a.header("Content-Length");
      const std::size_t want = cl.empty() ? 0 : std::stoull(cl);
      if (in.size() >= head_end + 4 + want) {
        a.body = in.substr(head_end + 4, want);
        if (a.head.rfind("HTTP/1.", 0) == 0) a.status = std::stoi(a.head.substr(9, 3));
        break;
      }
    }
    const double left = seconds * 1000 - ms_since(t0);
    if (left <= 0) break;
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left) + 1) <= 0) continue;
    char buf[65536];
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    in.append(buf, static_cast<std::size_t>(n));
  }
  a.ms = ms_since(t0);
  return a;
}

// One request on a fresh connection; the bytes are sent from another thread
// so a server that answers before reading them all is not a deadlock.
Answer round_trip(int port, const std::string& request, double seconds = 30, const char* from = "127.0.0.1") {
  const auto t0 = Clock::now();
  const int fd = connect_from(port, from);
  if (fd < 0) return {};
  std::thread sender([&] { send_all(fd, request); });
  Answer a = read_answer(fd, seconds);
  ::shutdown(fd, SHUT_RDWR);  // unblocks the sender
  sender.join();
  ::close(fd);
  a.ms = ms_since(t0);
  return a;
}

std::string request(int port, const std::string& method, const std::string& path, const std::string& body = "",
                    const std::vector<std::string>& headers = {"Content-Type: application/json"},
                    bool length = true) {
  std::string r = method + " " + path + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\n";
  for (const std::string& h : headers) r += h + "\r\n";
  if (length && (!body.empty() || method == "POST")) r += "Content-Length: " + std::to_string(body.size()) + "\r\n";
  return r + "\r\n" + body;
}

std::string post(int port, const std::string& path, const std::string& body) {
  return request(port, "POST", path, body);
}

std::string chunked(const std::string& body, std::size_t chunk) {
  std::string out;
  char size[32];
  for (std::size_t at = 0; at < body.size(); at += chunk) {
    const std::size_t n = std::min(chunk, body.size() - at);
    std::snprintf(size, sizeof size, "%zx\r\n", n);
    out += size + body.substr(at, n) + "\r\n";
  }
  return out + "0\r\n\r\n";
}

std::string gzip(const std::string& text) {
  z_stream z{};
  if (deflateInit2(&z, 9, Z_DEFLATED, 15 + 16, 9, Z_DEFAULT_STRATEGY) != Z_OK) throw std::runtime_error("zlib");
  std::string out(deflateBound(&z, text.size()), '\0');
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(text.data()));
  z.avail_in = static_cast<uInt>(text.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  deflate(&z, Z_FINISH);
  out.resize(z.total_out);
  deflateEnd(&z);
  return out;
}

std::string nested(std::size_t depth) { return std::string(depth, '[') + std::string(depth, ']'); }

// ---------------------------------------------------------------------------

struct Service {
  explicit Service(ServerConfig c) : server(std::move(c)) {
    server.start();
    port = server.port();
  }
  Answer get(const std::string& path, const char* from = "127.0.0.1") {
    return round_trip(port, request(port, "GET", path, "", {}), 30, from);
  }
  bool alive() { return get("/v1/health").status == 200; }
  Server server;
  int port = 0;
};

ServerConfig base_config() {
  ServerConfig c;
  c.port = 0;
  c.access_log = "off";  // quiet output: a failure stays readable
  c.render_threads = 1;
  return c;
}

// The slowest of n GETs of `path`, each on a fresh connection, ms (-1 when
// one is not answered 200).
double worst_ms(Service& s, const std::string& path = "/v1/volumes", int n = 5) {
  double worst = 0;
  for (int i = 0; i < n; ++i) {
    const Answer a = s.get(path);
    if (a.status != 200) return -1;
    worst = std::max(worst, a.ms);
  }
  return worst;
}

// The bound other clients must meet while under attack, from the idle
// baseline of the same test: 25 times its slowest request, at least 250 ms
// (scheduler jitter on a shared machine). Before the fixes they waited
// seconds.
double bound_ms(Service& s, const std::string& path = "/v1/volumes") {
  const double worst = worst_ms(s, path);
  EXPECT_GT(worst, 0);
  return std::max(25 * worst, 250.0);
}

// A render of the cone, for its id.
std::string render_id(Service& s) {
  const Answer r = round_trip(s.port, post(s.port, "/v1/renders",
                                         R"({"volume": "cone", "width": 16, "height": 16, "tissues": [{"iso": 0.5}]})"));
  EXPECT_EQ(r.status, 200) << r.head << r.body;
  return r.header("X-Render-Id");
}

// ---------------------------------------------------------------------------
// Finding 1: 100k nested arrays ended the process (stack overflow in the
// recursive dump/destructor). Every JSON route answers 400 naming "body".

TEST(HostileHttp, DeepNestingOnEveryJsonRouteIs400AndTheServerLives) {
  Service s(base_config());
  ASSERT_EQ(faults::wait_loaded(s.port, "cone", 60).value("status", ""), "ready");
  const std::string id = render_id(s);
  ASSERT_EQ(id.size(), 16u);
  const std::string deep = nested(100000);
  const std::vector<std::pair<std::string, std::string>> bodies = {
      {"/v1/renders", R"({"volume": "cone", "x": )" + deep + "}"},
      {"/v1/projections", R"({"volume": "cone", "mode": "mip", "x": )" + deep + "}"},
      {"/v1/shells", R"({"volume": "cone", "iso": 0.5, "filter": )" + deep + "}"},
      {"/v1/renders/" + id + "/composite", R"({"tissues": [)" + deep + "]}"},
      {"/v1/volumes", R"({"path": )" + deep + "}"},
  };
  for (const auto& [path, body] : bodies) {
    ASSERT_GT(body.size(), 200000u);
    const Answer a = round_trip(s.port, post(s.port, path, body));
    EXPECT_EQ(a.status, 400) << path << ": " << a.head;
    EXPECT_EQ(a.error().value("field", ""), "body") << path << ": " << a.body;
    EXPECT_NE(a.error().value("error", "").find("nests deeper than 64"), std::string::npos) << a.body;
    ASSERT_TRUE(s.alive()) << "the server died on " << path;
  }
  // 64 levels is still a JSON the parser reads (then refuses the key).
  const Answer ok = round_trip(s.port, post(s.port, "/v1/renders", R"({"volume": "cone", "x": )" + nested(63) + "}"));
  EXPECT_EQ(ok.status, 400);
  EXPECT_EQ(ok.error().value("field", ""), "x") << ok.body;
}

// The library's JSON entry points bound nesting themselves (the CLI, the
// fuzzers and the configuration file use them without the server).
TEST(HostileHttp, LibraryJsonEntryPointsRefuseDeepNesting) {
  const std::string deep = nested(100000);
  auto message = [](auto&& call) {
    try {
      call();
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const Grid grid = Grid::from_volume(make_phantom("cube"));
  const std::string scene = message([&] { parse_scene(R"({"tissues": )" + deep + "}"); });
  EXPECT_EQ(scene.rfind("scene: nests deeper than 64", 0), 0u) << scene;
  const std::string changes = message([&] { apply_changes(Scene{}, R"({"light": )" + deep + "}"); });
  EXPECT_EQ(changes.rfind("changes: nests deeper than 64", 0), 0u) << changes;
  const std::string projection = message([&] { parse_projection(R"({"mode": )" + deep + "}", grid); });
  EXPECT_EQ(projection.rfind("projection: nests deeper than 64", 0), 0u) << projection;
  ServerConfig c;
  const std::string config = message([&] { apply_config_json(R"({"bind": )" + deep + "}", &c, "serve.json"); });
  EXPECT_EQ(config.rfind("serve.json: nests deeper than 64", 0), 0u) << config;
  // Brackets inside strings, escaped quotes included, are not nesting.
  EXPECT_EQ(json_too_deep_at("[\"" + std::string(200, '[') + "\\\"" + std::string(200, '{') + "\"]"),
            std::string::npos);
  EXPECT_EQ(json_too_deep_at(nested(65)), 64u);
}

// The limits are configuration keys, checked like the others.
TEST(HostileHttp, LimitsAreConfigurationKeys) {
  ServerConfig c;
  apply_config_json(R"({"header_timeout_s": 2.5, "body_timeout_s": 7, "idle_timeout_s": 1, "write_timeout_s": 9,
                        "max_connections": 40, "max_connections_per_client": 4, "token_file": "t.txt",
                        "allowed_origins": ["https://viewer.example"], "allowed_hosts": ["isocast.internal"]})",
                    &c, "serve.json");
  EXPECT_EQ(c.header_timeout_s, 2.5);
  EXPECT_EQ(c.body_timeout_s, 7);
  EXPECT_EQ(c.idle_timeout_s, 1);
  EXPECT_EQ(c.write_timeout_s, 9);
  EXPECT_EQ(c.max_connections, 40);
  EXPECT_EQ(c.max_connections_per_client, 4);
  EXPECT_EQ(c.token_file, "t.txt");
  EXPECT_EQ(c.allowed_origins, std::vector<std::string>{"https://viewer.example"});
  EXPECT_EQ(c.allowed_hosts, std::vector<std::string>{"isocast.internal"});
  for (const char* bad : {R"({"header_timeout_s": 0})", R"({"max_connections": 513})", R"({"allowed_origins": "x"})",
                          R"({"idle_timeout_s": "5"})"}) {
    ServerConfig d;
    EXPECT_THROW(apply_config_json(bad, &d, "serve.json"), std::invalid_argument) << bad;
  }
  ServerConfig o;
  o.allowed_origins = {"viewer.example"};
  EXPECT_THROW(validate(o), std::invalid_argument);
  // A token file: surrounding white space dropped; an empty one refused.
  const fs::path dir = testing::scratch_dir("hostile_http_token_file");
  std::ofstream(dir / "t.txt") << "  abc123\n";
  std::ofstream(dir / "empty.txt") << "\n";
  ServerConfig t;
  t.token_file = dir / "t.txt";
  load_token(&t);
  EXPECT_EQ(t.token, "abc123");
  t.token_file = dir / "empty.txt";
  EXPECT_THROW(load_token(&t), std::invalid_argument);
}

// ---------------------------------------------------------------------------
// Finding 4: the body limit held only for Content-Length.

TEST(HostileHttp, ChunkedBodyPastTheLimitIs413AndAChunkedBodyWithinItIsRead) {
  Service s(base_config());  // max_body_bytes: 1 MiB
  const std::string big = R"({"volume": "nope", "pad": ")" + std::string(20 << 20, 'a') + "\"}";
  const Answer a = round_trip(s.port, request(s.port, "POST", "/v1/renders", chunked(big, 1 << 16),
                                            {"Content-Type: application/json", "Transfer-Encoding: chunked"}, false));
  EXPECT_EQ(a.status, 413) << a.head << a.body;
  EXPECT_EQ(a.error().value("field", ""), "body");
  EXPECT_EQ(a.header("Connection"), "close");
  EXPECT_TRUE(s.alive());
  // Chunked framing itself works: decoded, handled like any body.
  ASSERT_EQ(faults::wait_loaded(s.port, "cone", 60).value("status", ""), "ready");
  const Answer small = round_trip(s.port, request(s.port, "POST", "/v1/shells", chunked(R"({"volume": "cone", "iso": 0.5})", 7),
                                                {"Content-Type: application/json", "Transfer-Encoding: chunked"}, false));
  EXPECT_EQ(small.status, 200) << small.body;
  // A declared length past the limit: refused before the body is read.
  const Answer declared = round_trip(s.port, "POST /v1/renders HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                                           "application/json\r\nContent-Length: 2000000\r\n\r\n{");
  EXPECT_EQ(declared.status, 413);
}

TEST(HostileHttp, CompressedBodyIs415WithoutInflatingIt) {
  Service s(base_config());
  // 20 MiB of white space around a small JSON: a few KiB compressed.
  const std::string inflated = std::string(20 << 20, ' ') + R"({"volume": "nope"})";
  const std::string body = gzip(inflated);
  ASSERT_LT(body.size(), 64u * 1024);
  const Answer a = round_trip(s.port, request(s.port, "POST", "/v1/renders", body,
                                            {"Content-Type: application/json", "Content-Encoding: gzip"}));
  EXPECT_EQ(a.status, 415) << a.head << a.body;
  EXPECT_NE(a.error().value("error", "").find("Content-Encoding"), std::string::npos) << a.body;
  EXPECT_TRUE(s.alive());
}

TEST(HostileHttp, ConflictingFramingIs400) {
  Service s(base_config());
  // GET /v1/volumes answers 200 whatever body it carries: only the framing
  // can make these 400.
  const Answer two = round_trip(s.port, request(s.port, "GET", "/v1/volumes", "hello", {"Content-Length: 0", "Content-Length: 5"}, false));
  EXPECT_EQ(two.status, 400) << two.head;
  EXPECT_NE(two.error().value("error", "").find("Content-Length"), std::string::npos) << two.body;
  const Answer same = round_trip(s.port, request(s.port, "GET", "/v1/volumes", "hello", {"Content-Length: 5", "Content-Length: 5"}, false));
  EXPECT_EQ(same.status, 200) << same.head;
  const Answer both = round_trip(s.port, request(s.port, "GET", "/v1/volumes", chunked("hello", 5),
                                               {"Content-Length: 5", "Transfer-Encoding: chunked"}, false));
  EXPECT_EQ(both.status, 400) << both.head;
  EXPECT_NE(both.error().value("error", "").find("Transfer-Encoding"), std::string::npos) << both.body;
  EXPECT_TRUE(s.alive());
}

// ---------------------------------------------------------------------------
// Finding 5: slow and idle connections held every HTTP thread.

TEST(HostileHttp, SlowHeaderSendersDoNotStallOtherClientsAndAreCutOff) {
  ServerConfig c = base_config();
  c.http_threads = 8;
  c.header_timeout_s = 2;
  c.max_connections_per_client = 32;
  Service s(c);
  const double bound = bound_ms(s);
  // 16 connections sending one header line every 200 ms, for longer than
  // header_timeout_s.
  constexpr int kSlow = 16;
  std::vector<int> slow;
  for (int i = 0; i < kSlow; ++i) {
    slow.push_back(connect_from(s.port, "127.0.0.2"));
    ASSERT_GE(slow.back(), 0);
    send_all(slow.back(), "GET /v1/volumes HTTP/1.1\r\n");
  }
  const auto t0 = Clock::now();
  std::atomic<bool> stop{false};
  std::thread drip([&] {
    for (int line = 0; !stop && ms_since(t0) < 4000; ++line) {
      for (int fd : slow) send_all(fd, "X-Slow-" + std::to_string(line) + ": 1\r\n");
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const double worst = worst_ms(s);
  // Each slow connection is answered 408 once header_timeout_s has passed.
  int timed_out = 0;
  for (int fd : slow) timed_out += read_answer(fd, 10).status == 408;
  const double cut_after = ms_since(t0);
  stop = true;
  drip.join();
  for (int fd : slow) ::close(fd);
  EXPECT_GT(worst, 0) << "a client was not answered during the attack";
  EXPECT_LT(worst, bound) << "other clients waited " << worst << " ms (idle bound " << bound << " ms)";
  EXPECT_EQ(timed_out, kSlow);
  EXPECT_LT(cut_after, 4000) << "slow headers were not cut off by header_timeout_s (2 s)";
  std::printf("slowloris: %d slow connections, other clients' slowest %.1f ms (idle bound %.1f ms), 408 after %.0f ms\n",
              kSlow, worst, bound, cut_after);
}

TEST(HostileHttp, IdleConnectionsDoNotDelayTheNextRequestAndAreClosed) {
  ServerConfig c = base_config();
  c.idle_timeout_s = 1;
  c.max_connections_per_client = 64;
  Service s(c);
  const double bound = bound_ms(s);
  std::vector<int> idle;
  for (int i = 0; i < 50; ++i) {
    idle.push_back(connect_from(s.port, "127.0.0.2"));
    ASSERT_GE(idle.back(), 0);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  const double worst = worst_ms(s);
  EXPECT_GT(worst, 0);
  EXPECT_LT(worst, bound) << "the next request waited " << worst << " ms behind 50 idle sockets";
  // The idle sockets are closed by the server after idle_timeout_s.
  const auto t0 = Clock::now();
  int closed = 0;
  for (int fd : idle) {
    char b;
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 5000) > 0 && ::recv(fd, &b, 1, 0) <= 0) ++closed;
    ::close(fd);
  }
  EXPECT_EQ(closed, 50);
  EXPECT_LT(ms_since(t0), 5000);
  std::printf("idle: 50 idle sockets, next request's slowest %.1f ms (idle bound %.1f ms)\n", worst, bound);
}

TEST(HostileHttp, ConnectionCapsRefuseTheExcessAt503) {
  ServerConfig c = base_config();
  c.max_connections = 6;
  c.max_connections_per_client = 4;
  c.idle_timeout_s = 30;
  Service s(c);
  std::vector<int> held;
  for (int i = 0; i < 4; ++i) held.push_back(connect_from(s.port, "127.0.0.2"));
  // Admitted connections are counted once their thread starts.
  ASSERT_TRUE(faults::wait_until([&] { return faults::counter(faults::metrics(s.port), "http", "connections_open") == 5; }, 10));
  // A fifth from the same address: 503 at once, while others are served.
  const Answer fifth = round_trip(s.port, request(s.port, "GET", "/v1/volumes", "", {}), 10, "127.0.0.2");
  EXPECT_EQ(fifth.status, 503) << fifth.head;
  EXPECT_NE(fifth.error().value("error", "").find("max_connections_per_client"), std::string::npos) << fifth.body;
  EXPECT_EQ(s.get("/v1/volumes").status, 200);
  // The total cap: two more from another address fill it; the next is 503.
  // Connections are counted when their thread starts, not in accept order,
  // so a probe can take a slot first and one of the two is refused: a held
  // socket that became readable was refused and is connected again.
  std::vector<int> filler;
  for (int i = 0; i < 2; ++i) filler.push_back(connect_from(s.port, "127.0.0.3"));
  const auto refill = [&] {
    for (int& fd : filler) {
      pollfd p{fd, POLLIN, 0};
      if (::poll(&p, 1, 0) == 0) continue;
      ::close(fd);
      fd = connect_from(s.port, "127.0.0.3");
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  };
  Answer over;
  EXPECT_TRUE(faults::wait_until(
      [&] {
        refill();
        over = round_trip(s.port, request(s.port, "GET", "/v1/volumes", "", {}), 10, "127.0.0.4");
        return over.status == 503;
      },
      10))
      << over.head;
  held.insert(held.end(), filler.begin(), filler.end());
  EXPECT_NE(over.error().value("error", "").find("(max_connections)"), std::string::npos) << over.body;
  // Closing them frees the slots.
  for (int fd : held) ::close(fd);
  EXPECT_TRUE(faults::wait_until([&] { return s.get("/v1/volumes").status == 200; }, 10));
  EXPECT_TRUE(faults::wait_until(
      [&] { return round_trip(s.port, request(s.port, "GET", "/v1/health", "", {}), 10, "127.0.0.2").status == 200; }, 10));
}

TEST(HostileHttp, HealthIsAnsweredWhileEveryWorkerIsBusy) {
  ServerConfig c = base_config();
  c.http_threads = 2;
  c.max_queue = 8;
  c.render_timeout_s = 120;
  Service s(c);
  ASSERT_EQ(faults::wait_loaded(s.port, "cone", 60).value("status", ""), "ready");
  const Answer health = s.get("/v1/health");
  ASSERT_EQ(health.status, 200);
  EXPECT_EQ(json::parse(health.body).value("status", ""), "ok");  // also version, uptime_s, node (tests/server/front_test.cpp)
  const double bound = bound_ms(s, "/v1/health");
  // Both HTTP workers wait for renders that cannot start.
  std::shared_ptr<void> hold = s.server.hold_render_workers();
  std::vector<std::thread> renders;
  for (int i = 0; i < 2; ++i)
    renders.emplace_back([&, i] {
      round_trip(s.port, post(s.port, "/v1/renders", R"({"volume": "cone", "width": )" + std::to_string(20 + i) + "}"), 120);
    });
  // Every worker is held once an ordinary request is no longer answered.
  const bool saturated = faults::wait_until(
      [&] { return round_trip(s.port, request(s.port, "GET", "/v1/volumes", "", {}), 0.3).status == -1; }, 30);
  const Answer h = s.get("/v1/health");
  hold.reset();
  for (auto& t : renders) t.join();
  ASSERT_TRUE(saturated) << "the renders never held both workers";
  EXPECT_EQ(h.status, 200);
  EXPECT_LT(h.ms, bound) << "health waited " << h.ms << " ms with every worker busy";
  EXPECT_EQ(s.get("/v1/volumes").status, 200);
}

// ---------------------------------------------------------------------------
// The smaller items.

TEST(HostileHttp, JsonRoutesRequireApplicationJson) {
  Service s(base_config());
  const std::string body = R"({"volume": "nope"})";
  for (const std::string type : {"text/plain", "text/plain; charset=utf-8", "application/x-www-form-urlencoded"}) {
    const Answer a = round_trip(s.port, request(s.port, "POST", "/v1/renders", body, {"Content-Type: " + type}));
    EXPECT_EQ(a.status, 415) << type;
    EXPECT_EQ(a.error().value("field", ""), "Content-Type");
  }
  EXPECT_EQ(round_trip(s.port, request(s.port, "POST", "/v1/renders", body, {})).status, 415);
  // The charset parameter is allowed: the request reaches the handler.
  const Answer utf8 = round_trip(s.port, request(s.port, "POST", "/v1/renders", body,
                                               {"Content-Type: Application/JSON; charset=utf-8"}));
  EXPECT_EQ(utf8.status, 404) << utf8.body;  // no such volume
}

TEST(HostileHttp, HostAndOriginMustNameThisServer) {
  ServerConfig c = base_config();
  c.allowed_origins = {"https://viewer.example"};
  c.allowed_hosts = {"isocast.internal"};
  Service s(c);
  const std::string port = std::to_string(s.port);
  auto get = [&](const std::vector<std::string>& headers) {
    std::string r = "GET /v1/volumes HTTP/1.1\r\n";
    for (const std::string& h : headers) r += h + "\r\n";
    return round_trip(s.port, r + "\r\n");
  };
  // DNS rebinding: a foreign name in Host.
  const Answer rebound = get({"Host: attacker.example:" + port});
  EXPECT_EQ(rebound.status, 403);
  EXPECT_EQ(rebound.error().value("field", ""), "Host");
  EXPECT_EQ(get({}).status, 400);  // HTTP/1.1 without Host
  for (const std::string& host : {"127.0.0.1:" + port, "localhost:" + port, std::string("LOCALHOST"), "[::1]:" + port,
                                 "isocast.internal:" + port})
    EXPECT_EQ(get({"Host: " + host}).status, 200) << host;
  // Cross-site: a foreign Origin; the server's own and the configured one pass.
  const std::string host = "Host: 127.0.0.1:" + port;
  const Answer cross = get({host, "Origin: http://attacker.example"});
  EXPECT_EQ(cross.status, 403);
  EXPECT_EQ(cross.error().value("field", ""), "Origin");
  EXPECT_EQ(get({host, "Origin: null"}).status, 403);
  EXPECT_EQ(get({host, "Origin: http://127.0.0.1:" + port}).status, 200);
  const Answer allowed = get({host, "Origin: https://viewer.example"});
  EXPECT_EQ(allowed.status, 200);
  EXPECT_EQ(allowed.header("Access-Control-Allow-Origin"), "https://viewer.example");
  // A cross-site POST, even of JSON, is refused before it is handled.
  const Answer post_cross = round_trip(s.port, request(s.port, "POST", "/v1/volumes", R"({"path": "x"})",
                                                     {"Content-Type: application/json", "Origin: http://attacker.example"}));
  EXPECT_EQ(post_cross.status, 403);
}

TEST(HostileHttp, BearerSchemeIsCaseInsensitiveAndHealthNeedsNoToken) {
  ServerConfig c = base_config();
  c.token = "s3cret-token";
  Service s(c);
  auto with = [&](const std::string& auth) {
    return round_trip(s.port, request(s.port, "GET", "/v1/volumes", "", {"Authorization: " + auth})).status;
  };
  EXPECT_EQ(with("Bearer s3cret-token"), 200);
  EXPECT_EQ(with("bearer s3cret-token"), 200);
  EXPECT_EQ(with("BEARER   s3cret-token"), 200);
  EXPECT_EQ(with("Bearer s3cret-tokem"), 401);
  EXPECT_EQ(with("Basic s3cret-token"), 401);
  EXPECT_EQ(with("Bearer s3cret-token-and-more"), 401);
  EXPECT_EQ(s.get("/v1/volumes").status, 401);
  EXPECT_EQ(s.get("/v1/health").status, 200);
}

// The token from the environment or a file; stdout never shows it.
TEST(HostileHttp, TokenFromEnvironmentOrFileIsNeverPrinted) {
  const fs::path root = testing::scratch_dir("hostile_http_token");
  const std::string secret = "env-token-0123456789abcdef";
  const fs::path file = root / "token.txt";
  std::ofstream(file) << "file-token-fedcba9876543210\n";
  struct Case {
    std::vector<std::string> args, env;
    std::string token;
  };
  const std::vector<Case> cases = {
      {{"serve", "--port", "0"}, {"ISOCAST_TOKEN=" + secret}, secret},
      {{"serve", "--port", "0", "--token-file", file.string()}, {}, "file-token-fedcba9876543210"},
      {{"serve", "--port", "0", "--token", "cli-token-5555"}, {}, "cli-token-5555"},
  };
  for (const Case& k : cases) {
    faults::Child serve(testing::isocast_exe(), k.args, root, k.env);
    std::string line, said;
    int port = -1;
    for (int i = 0; i < 2 && serve.read_line(&line, 60); ++i) {
      said += line + "\n";
      const auto at = line.find("http://127.0.0.1:");
      if (at != std::string::npos && port < 0) port = std::stoi(line.substr(at + 17));
    }
    ASSERT_GT(port, 0) << said;
    EXPECT_EQ(said.find(k.token), std::string::npos) << "the token was printed: " << said;
    EXPECT_EQ(round_trip(port, request(port, "GET", "/v1/volumes", "", {"Authorization: Bearer " + k.token})).status, 200);
    EXPECT_EQ(round_trip(port, request(port, "GET", "/v1/volumes", "", {})).status, 401);
    serve.signal(SIGTERM);
    int status = 0;
    EXPECT_TRUE(serve.wait_exit(30, &status));
  }
}

TEST(HostileHttp, WrongMethodOnAKnownRouteIs405WithAllow) {
  Service s(base_config());
  const Answer del = round_trip(s.port, request(s.port, "DELETE", "/v1/volumes", "", {}));
  EXPECT_EQ(del.status, 405);
  EXPECT_EQ(del.header("Allow"), "GET, HEAD, POST");
  const Answer get = s.get("/v1/renders");
  EXPECT_EQ(get.status, 405);
  EXPECT_EQ(get.header("Allow"), "POST");
  const Answer put = round_trip(s.port, request(s.port, "PUT", "/v1/volumes/cone", "{}"));
  EXPECT_EQ(put.status, 405);
  EXPECT_EQ(put.header("Allow"), "GET, HEAD");
  EXPECT_EQ(s.get("/v1/nothing").status, 404);
}

TEST(HostileHttp, JsonErrorsAreInTheServicesOwnWords) {
  Service s(base_config());
  const Answer a = round_trip(s.port, post(s.port, "/v1/renders", R"({"volume": )"));
  EXPECT_EQ(a.status, 400);
  const std::string e = a.error().value("error", "");
  EXPECT_EQ(e, "body: not valid JSON (at byte 11)") << e;
  EXPECT_EQ(a.error().value("field", ""), "body");
  const Answer arr = round_trip(s.port, post(s.port, "/v1/renders", "[1, 2]"));
  EXPECT_EQ(arr.error().value("error", ""), "body: must be a JSON object");
  for (const Answer& x : {a, arr}) EXPECT_EQ(x.body.find("json.exception"), std::string::npos) << x.body;
}

}  // namespace
}  // namespace isocast::server
