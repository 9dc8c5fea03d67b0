// The service in-process on loopback under bounded concurrent load: a tiny
// render queue (one worker, two pending jobs) and a small render-cache
// budget, so that 503 past the queue, LRU eviction, latest-wins and
// hang-ups all happen on purpose.
//
// Server::hold_render_workers() occupies the worker while a test arranges
// the queue behind it, so the order of events does not depend on timing.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include "server/config.h"
#include "server/server.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::faults {
namespace {

constexpr std::int64_t kBudget = 6 << 20;  // render cache, bytes
constexpr int kMaxQueue = 2;

server::ServerConfig load_config() {
  server::ServerConfig c;
  c.port = 0;
  c.access_log = "off";  // quiet output: a failure stays readable
  c.render_workers = 1;
  c.max_queue = kMaxQueue;
  c.render_threads = 1;
  c.http_threads = 24;  // more than the clients: every request reaches the render queue
  c.render_cache_bytes = kBudget;
  c.render_timeout_s = 300;
  return c;
}

// A still render of the head phantom at w x h (distinct sizes: distinct,
// uncached renders).
json head_scene(int w, int h) { return {{"volume", "head"}, {"width", w}, {"height", h}}; }

// A slower scene (a cubic filter costs far more per sample), new each call.
json slow_scene() {
  static std::atomic<int> n{0};
  json s = head_scene(420 + n++, 420);
  s["filter"] = "catmull-rom";
  return s;
}

class LoadTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    server_ = new server::Server(load_config());
    server_->start();
    const json v = wait_loaded(server_->port(), "head", 120);
    ASSERT_EQ(v.value("status", ""), "ready") << v.dump();
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
  }
  void SetUp() override {
    ASSERT_NE(server_, nullptr);
    port_ = server_->port();
    client_ = make_client(port_);
  }
  // Every test leaves the pool idle.
  void TearDown() override {
    EXPECT_TRUE(wait_until([&] { return idle(); }, 120)) << metrics(port_).dump();
  }
  bool idle() const {
    const json m = metrics(port_);
    return counter(m, "queue", "pending") == 0 && counter(m, "queue", "running") == 0;
  }
  // Holds the render worker; waits until the hold runs on it.
  std::shared_ptr<void> hold() {
    std::shared_ptr<void> h = server_->hold_render_workers();
    EXPECT_EQ(running(), 1);
    return h;
  }
  std::int64_t pending() const { return counter(metrics(port_), "queue", "pending"); }
  std::int64_t running() const { return counter(metrics(port_), "queue", "running"); }

  static server::Server* server_;
  int port_ = 0;
  std::unique_ptr<httplib::Client> client_;
};
server::Server* LoadTest::server_ = nullptr;

// With the worker busy, six simultaneous uncached requests: two wait in the
// queue (and are answered their PNG), the other four are refused at once
// with 503, Retry-After and a JSON error, and counted as rejected.
TEST_F(LoadTest, BurstPastTheQueueIs503WithRetryAfter) {
  const json before = metrics(port_);
  std::shared_ptr<void> held = hold();
  constexpr int kClients = 6;
  std::vector<std::jthread> clients;
  std::vector<int> status(kClients, 0);
  std::vector<std::string> retry(kClients), error(kClients);
  std::vector<std::pair<int, int>> size(kClients);
  for (int i = 0; i < kClients; ++i)
    clients.emplace_back([&, i] {
      auto c = make_client(port_, 300);
      auto r = post_json(*c, "/v1/renders", head_scene(100 + i, 90));
      if (!r) return;
      status[i] = r->status;
      retry[i] = r->get_header_value("Retry-After");
      if (r->status == 200) size[i] = png_size(r->body);
      if (r->status == 503) error[i] = json::parse(r->body, nullptr, false).value("error", "");
    });
  // The refusals come back while the worker is held.
  const bool refused_early = wait_until(
      [&] { return counter(metrics(port_), "queue", "rejected") == counter(before, "queue", "rejected") + 4; },
      60);
  EXPECT_EQ(pending(), kMaxQueue);
  held.reset();
  for (auto& t : clients) t.join();
  EXPECT_TRUE(refused_early);
  int ok = 0, unavailable = 0;
  for (int i = 0; i < kClients; ++i) {
    if (status[i] == 200) {
      ++ok;
      EXPECT_EQ(size[i], std::make_pair(100 + i, 90));
    } else {
      ASSERT_EQ(status[i], 503) << "client " << i;
      ++unavailable;
      EXPECT_FALSE(retry[i].empty()) << "503 without Retry-After";
      EXPECT_NE(error[i].find("queue"), std::string::npos) << error[i];
    }
  }
  EXPECT_EQ(ok, kMaxQueue);
  EXPECT_EQ(unavailable, kClients - kMaxQueue);
  const json after = metrics(port_);
  EXPECT_EQ(counter(after, "queue", "rejected") - counter(before, "queue", "rejected"), kClients - kMaxQueue);
  EXPECT_EQ(counter(after, "renders_total") - counter(before, "renders_total"), kMaxQueue);
}

// Sustained load: clients each send uncached renders, conditional repeats
// and composites, retrying a 503 a few times. Every answer is 200, 304 or
// 503 (composites of a render evicted meanwhile: 404, as documented); the
// cache never holds more than its budget (watched throughout) and evicts;
// the counters add up.
TEST_F(LoadTest, SustainedLoadAnswersOnly200304503AndHoldsTheCacheBudget) {
  constexpr int kClients = 6, kRequests = 6;
  const json before = metrics(port_);
  std::mutex m;
  std::map<int, int> render_status, composite_status;  // status -> count
  int misses = 0, transport_failures = 0, wrong_size = 0, etag_changed = 0;
  std::atomic<bool> load_done{false};
  std::int64_t max_bytes = 0, budget_seen = -1;
  // Watches the cache's bytes while the load runs.
  std::jthread watcher([&](std::stop_token stop) {
    while (!load_done && !stop.stop_requested()) {
      const json mm = metrics(port_);
      std::lock_guard lock(m);
      max_bytes = std::max(max_bytes, counter(mm, "render_cache", "bytes"));
      budget_seen = counter(mm, "render_cache", "budget_bytes");
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
  });
  auto record = [&](std::map<int, int>& into, const httplib::Result& r) {
    std::lock_guard lock(m);
    if (!r) {
      ++transport_failures;
      return;
    }
    ++into[r->status];
    if ((r->status == 200 || r->status == 304) && r->get_header_value("X-Cache") == "miss") ++misses;
  };
  std::vector<std::jthread> clients;
  for (int c = 0; c < kClients; ++c)
    clients.emplace_back([&, c] {
      auto cli = make_client(port_, 300);
      for (int k = 0; k < kRequests; ++k) {
        const int w = 70 + 10 * c + k, h = 96;
        const json scene = head_scene(w, h);
        std::optional<httplib::Result> answer;
        // A 503 is retried until the render gets through (bounded), so every
        // scene is rendered and the cache must evict, however slow the build.
        for (int attempt = 0; attempt < 2000; ++attempt) {
          answer.emplace(post_json(*cli, "/v1/renders", scene));
          record(render_status, *answer);
          if (!*answer || (*answer)->status != 503) break;
          std::this_thread::sleep_for(std::chrono::milliseconds(25));
        }
        const httplib::Result& r = *answer;
        if (!r || r->status != 200) continue;
        const std::string etag = r->get_header_value("ETag"), id = r->get_header_value("X-Render-Id");
        if (png_size(r->body) != std::make_pair(w, h)) {
          std::lock_guard lock(m);
          ++wrong_size;
        }
        // The same scene with its ETag: 304 when still stored, else the
        // same bytes rendered again (the same ETag).
        auto again = post_json(*cli, "/v1/renders", scene, {{"If-None-Match", etag}});
        record(render_status, again);
        if (again && again->status == 200 && again->get_header_value("ETag") != etag) {
          std::lock_guard lock(m);
          ++etag_changed;
        }
        auto comp = post_json(*cli, "/v1/renders/" + id + "/composite", {{"tissues", {{{"color", {1, 0, 0}}}}}});
        record(composite_status, comp);
      }
    });
  for (auto& t : clients) t.join();
  load_done = true;
  watcher.join();
  const json after = metrics(port_);

  EXPECT_EQ(transport_failures, 0);
  EXPECT_EQ(wrong_size, 0);
  EXPECT_EQ(etag_changed, 0);
  int answered = 0, unavailable = 0;
  for (const auto& [status, n] : render_status) {
    EXPECT_TRUE(status == 200 || status == 304 || status == 503) << n << " renders answered " << status;
    answered += n;
    if (status == 503) unavailable += n;
  }
  for (const auto& [status, n] : composite_status)
    EXPECT_TRUE(status == 200 || status == 404 || status == 503) << n << " composites answered " << status;
  EXPECT_GE(render_status[200], kClients * kRequests);  // every scene got through
  // Counters: each 503 a rejection, each miss one render.
  EXPECT_EQ(counter(after, "queue", "rejected") - counter(before, "queue", "rejected"), unavailable);
  EXPECT_EQ(counter(after, "renders_total") - counter(before, "renders_total"), misses);
  // The budget held all along, and was needed.
  EXPECT_EQ(budget_seen, kBudget);
  EXPECT_LE(max_bytes, kBudget);
  EXPECT_GT(max_bytes, 0);
  EXPECT_LE(counter(after, "render_cache", "bytes"), kBudget);
  EXPECT_GT(counter(after, "render_cache", "evictions"), counter(before, "render_cache", "evictions"));
  std::printf("[ load ] %d clients x %d scenes: %d render answers (%d x 200, %d x 304, %d x 503), "
              "%d composites, %d renders, cache peak %lld of %lld bytes, %lld evictions\n",
              kClients, kRequests, answered, render_status[200], render_status[304], unavailable,
              [&] { int n = 0; for (auto& [s, k] : composite_status) n += k; return n; }(), misses,
              static_cast<long long>(max_bytes), static_cast<long long>(kBudget),
              static_cast<long long>(counter(after, "render_cache", "evictions") -
                                     counter(before, "render_cache", "evictions")));
}

// Latest wins: a client's newer request supersedes its older one still
// waiting in the queue; the older is answered 204 with X-Superseded and is
// never rendered.
TEST_F(LoadTest, NewerRequestOfAClientSupersedesItsPendingOne) {
  const json before = metrics(port_);
  std::shared_ptr<void> held = hold();
  std::optional<httplib::Result> older_answer, newer_answer;
  json a = head_scene(61, 61), bb = head_scene(62, 62);
  a["client"] = bb["client"] = "viewer-7";
  std::jthread ta([&] { older_answer.emplace(post_json(*make_client(port_, 300), "/v1/renders", a)); });
  ASSERT_TRUE(wait_until([&] { return pending() == 1; }, 60)) << "the older request never queued";
  std::jthread tb([&] { newer_answer.emplace(post_json(*make_client(port_, 300), "/v1/renders", bb)); });
  ta.join();  // answered as soon as it is superseded, the worker still held
  EXPECT_EQ(pending(), 1);
  held.reset();
  tb.join();
  const httplib::Result& older = *older_answer;
  const httplib::Result& newer = *newer_answer;
  ASSERT_TRUE(older);
  EXPECT_EQ(older->status, 204);
  EXPECT_EQ(older->get_header_value("X-Superseded"), "true");
  EXPECT_TRUE(older->body.empty());
  ASSERT_TRUE(newer);
  EXPECT_EQ(newer->status, 200);
  EXPECT_EQ(png_size(newer->body), std::make_pair(62, 62));
  const json after = metrics(port_);
  EXPECT_EQ(counter(after, "queue", "superseded") - counter(before, "queue", "superseded"), 1);
  EXPECT_EQ(counter(after, "renders_total") - counter(before, "renders_total"), 1);  // the newer only
  // The superseded scene was never rendered: asking for it now is a miss.
  auto later = post_json(*client_, "/v1/renders", head_scene(61, 61));
  ASSERT_TRUE(later);
  EXPECT_EQ(later->get_header_value("X-Cache"), "miss");
}

// A client that hangs up while its render waits in the queue: the job is
// dropped without being rendered, and the server keeps serving others.
TEST_F(LoadTest, HangUpWhilePendingDropsTheJob) {
  const json before = metrics(port_);
  std::shared_ptr<void> held = hold();
  const int sock = send_request(port_, "/v1/renders", head_scene(63, 63).dump());
  ASSERT_GE(sock, 0);
  ASSERT_TRUE(wait_until([&] { return pending() == 1; }, 60)) << "the request never queued";
  ::close(sock);  // gone, without reading the answer
  // Another client is served meanwhile.
  std::optional<httplib::Result> other_answer;
  std::jthread t([&] { other_answer.emplace(post_json(*make_client(port_, 300), "/v1/renders", head_scene(64, 60))); });
  // The hung-up job leaves the queue while the worker is still held.
  const bool dropped = wait_until(
      [&] {
        const json m = metrics(port_);
        return counter(m, "queue", "cancelled") == counter(before, "queue", "cancelled") + 1;
      },
      60);
  held.reset();
  t.join();
  EXPECT_TRUE(dropped) << "queue.cancelled did not count the dropped job: " << metrics(port_).dump();
  const httplib::Result& other = *other_answer;
  ASSERT_TRUE(other);
  EXPECT_EQ(other->status, 200);
  EXPECT_EQ(png_size(other->body), std::make_pair(64, 60));
  const json after = metrics(port_);
  EXPECT_EQ(counter(after, "renders_total") - counter(before, "renders_total"), 1);  // the other only
  EXPECT_EQ(counter(after, "disconnects_total") - counter(before, "disconnects_total"), 1);
  auto later = post_json(*client_, "/v1/renders", head_scene(63, 63));
  ASSERT_TRUE(later);
  EXPECT_EQ(later->get_header_value("X-Cache"), "miss");  // it was never rendered
}

// A client that hangs up while its own render runs: the render finishes
// (its answer goes nowhere), the worker is freed, and the next request is
// served.
TEST_F(LoadTest, HangUpWhileRunningFreesTheWorker) {
  const json before = metrics(port_);
  const int sock = send_request(port_, "/v1/renders", slow_scene().dump());
  ASSERT_GE(sock, 0);
  ASSERT_TRUE(wait_until([&] { return running() == 1; }, 60)) << "the render never started";
  ::close(sock);
  ASSERT_TRUE(wait_until([&] { return idle(); }, 120)) << metrics(port_).dump();
  auto next = post_json(*client_, "/v1/renders", head_scene(65, 60));
  ASSERT_TRUE(next);
  EXPECT_EQ(next->status, 200);
  EXPECT_EQ(png_size(next->body), std::make_pair(65, 60));
  // A job counts as completed just after its answer is handed over.
  ASSERT_TRUE(wait_until([&] { return idle(); }, 120));
  const json after = metrics(port_);
  EXPECT_EQ(counter(after, "queue", "completed") - counter(before, "queue", "completed"), 2);
  EXPECT_EQ(counter(after, "renders_total") - counter(before, "renders_total"), 2);
}

}  // namespace
}  // namespace isocast::faults
