// The loader pool of server/volume_store.h: a load past its deadline ends
// failed with a clear error and the pool keeps serving (its thread, stuck
// for good, is replaced); a load that reports progress is stopped at its
// next report; and the store stops within its grace period even while a
// loader is stuck.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <future>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "io/load.h"
#include "samples/phantoms.h"
#include "server/config.h"
#include "server/volume_store.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::faults {
namespace {

using server::LoadState;
using server::VolumeSnapshot;
using server::VolumeStore;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

VolumeSnapshot snapshot_of(const VolumeStore& store, const std::string& id) {
  VolumeSnapshot v;
  EXPECT_TRUE(store.find(id, &v)) << id;
  return v;
}

// A loader stuck until `gate` opens, reporting nothing (as one blocked in
// the kernel would).
std::function<Volume(Progress*)> stuck_until(std::shared_future<void> gate) {
  return [gate](Progress*) -> Volume {
    gate.wait();
    throw std::runtime_error("released");
  };
}

Volume small_volume() { return Volume::from_int16({4, 4, 4}, std::vector<std::int16_t>(64, 7)); }

TEST(LoadPool, StuckLoadTimesOutItsThreadIsReplacedAndStopIsBounded) {
  std::promise<void> release;
  const std::shared_future<void> gate = release.get_future().share();
  std::optional<VolumeStore> store;
  store.emplace(VolumeStore::Options{.workers = 1, .timeout_s = 0.5, .stop_grace_s = 0.5, .root = nullptr});

  // One loader thread: the quick load queues behind the stuck one.
  store->add_source("stuck", "stuck", "test", stuck_until(gate));
  store->add_source("quick", "quick", "test", [](Progress*) { return small_volume(); });
  ASSERT_TRUE(store->wait_loaded("stuck", 20)) << "the stuck load never ended";
  const VolumeSnapshot stuck = snapshot_of(*store, "stuck");
  EXPECT_EQ(stuck.state, LoadState::Failed);
  EXPECT_NE(stuck.error.find("did not finish within 0.5 s"), std::string::npos) << stuck.error;
  ASSERT_TRUE(store->wait_loaded("quick", 20)) << "the pool stopped serving";
  EXPECT_EQ(snapshot_of(*store, "quick").state, LoadState::Ready) << snapshot_of(*store, "quick").error;

  // Asked again, it is tried again (and times out again).
  store->add_source("stuck", "stuck", "test", stuck_until(gate));
  ASSERT_TRUE(store->wait_loaded("stuck", 20));
  EXPECT_EQ(snapshot_of(*store, "stuck").state, LoadState::Failed);

  // Stopping while a load is stuck: bounded by the grace period.
  store->add_source("stuck-at-stop", "stuck-at-stop", "test", stuck_until(gate));
  ASSERT_TRUE(wait_until([&] { return snapshot_of(*store, "stuck-at-stop").stage == "loading"; }, 20));
  const auto t0 = Clock::now();
  store.reset();
  const double stop_s = seconds_since(t0);
  EXPECT_LT(stop_s, 3.0) << "the store waited for a stuck load";
  std::printf("[ pool ] stopped in %.3f s with a stuck load (grace 0.5 s)\n", stop_s);
  release.set_value();  // the abandoned threads end now, without a store
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
}

TEST(LoadPool, LoadsThatReportProgressAreStoppedAtTheDeadlineAndAtStop) {
  std::atomic<int> stopped{0};
  auto spinning = [&stopped](Progress* p) -> Volume {
    try {
      for (;;) {
        p->update(0.5, "spinning");
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
    } catch (...) {
      ++stopped;
      throw;
    }
  };
  std::optional<VolumeStore> store;
  store.emplace(VolumeStore::Options{.workers = 2, .timeout_s = 0.3, .stop_grace_s = 5, .root = nullptr});
  store->add_source("a", "a", "test", spinning);
  ASSERT_TRUE(store->wait_loaded("a", 20));
  EXPECT_EQ(snapshot_of(*store, "a").state, LoadState::Failed);
  EXPECT_NE(snapshot_of(*store, "a").error.find("spinning"), std::string::npos) << snapshot_of(*store, "a").error;
  EXPECT_TRUE(wait_until([&] { return stopped == 1; }, 10)) << "the load went on past its deadline";

  // Two loads at once on two threads.
  std::promise<void> release;
  const std::shared_future<void> gate = release.get_future().share();
  store.emplace(VolumeStore::Options{.workers = 2, .timeout_s = 300, .stop_grace_s = 5, .root = nullptr});
  store->add_source("held", "held", "test", [gate](Progress*) {
    gate.wait();
    return small_volume();
  });
  store->add_source("b", "b", "test", spinning);
  ASSERT_TRUE(wait_until([&] { return snapshot_of(*store, "b").stage == "spinning"; }, 20))
      << "the second load did not run beside the first";
  release.set_value();
  ASSERT_TRUE(store->wait_loaded("held", 20));
  EXPECT_EQ(snapshot_of(*store, "held").state, LoadState::Ready);
  // Stopping tells the spinning load to stop; it ends within the grace.
  const auto t0 = Clock::now();
  store.reset();
  EXPECT_LT(seconds_since(t0), 5.0);
  EXPECT_EQ(stopped, 2);
}

// max_loaded (the service's max_volumes): a load past the cap unloads the
// least recently used ready volume, which loads again when asked; when
// every counted volume is still loading, the load is refused and nothing
// is queued.
TEST(LoadPool, MaxLoadedUnloadsTheLeastRecentlyUsedAndRefusesWhenAllAreLoading) {
  std::vector<std::string> released;
  std::mutex released_mutex;
  VolumeStore store(VolumeStore::Options{.workers = 2, .timeout_s = 300, .stop_grace_s = 5, .max_loaded = 2,
                                         .root = nullptr});
  store.on_gone([&](const std::string& id) {
    std::lock_guard lock(released_mutex);
    released.push_back(id);
  });
  std::atomic<int> loads_of_a{0};
  store.add_source("a", "a", "test", [&](Progress*) {
    ++loads_of_a;
    return small_volume();
  });
  ASSERT_TRUE(store.wait_loaded("a", 20));
  store.add_source("b", "b", "test", [](Progress*) { return small_volume(); });
  ASSERT_TRUE(store.wait_loaded("b", 20));
  EXPECT_EQ(snapshot_of(store, "a").state, LoadState::Ready);
  snapshot_of(store, "a");  // a used after b: b is now the least recent

  store.add_source("c", "c", "test", [](Progress*) { return small_volume(); });
  ASSERT_TRUE(store.wait_loaded("c", 20));
  EXPECT_EQ(snapshot_of(store, "b").state, LoadState::Unloaded);
  EXPECT_FALSE(snapshot_of(store, "b").grid) << "an unloaded volume keeps no grid";
  EXPECT_EQ(snapshot_of(store, "a").state, LoadState::Ready);
  EXPECT_EQ(snapshot_of(store, "c").state, LoadState::Ready);
  {
    std::lock_guard lock(released_mutex);
    EXPECT_EQ(released, std::vector<std::string>{"b"}) << "what was cached for b must be dropped";
  }
  // b asked again loads again and unloads the least recently used of a
  // and c: c, since a is found last.
  snapshot_of(store, "a");
  EXPECT_TRUE(store.request_load("b"));
  ASSERT_TRUE(store.wait_loaded("b", 20));
  EXPECT_EQ(snapshot_of(store, "b").state, LoadState::Ready);
  EXPECT_EQ(snapshot_of(store, "c").state, LoadState::Unloaded);
  EXPECT_EQ(snapshot_of(store, "a").state, LoadState::Ready);
  EXPECT_EQ(loads_of_a, 1) << "the most recently used volume was unloaded";

  // Both slots held by loads still running: the next is refused.
  std::promise<void> release;
  const std::shared_future<void> gate = release.get_future().share();
  auto held = [gate](Progress*) {
    gate.wait();
    return small_volume();
  };
  store.add_source("h1", "h1", "test", held);
  store.add_source("h2", "h2", "test", held);
  EXPECT_EQ(snapshot_of(store, "h1").state, LoadState::Loading);
  EXPECT_EQ(snapshot_of(store, "h2").state, LoadState::Loading);
  store.add_source("d", "d", "test", [](Progress*) { return small_volume(); });
  EXPECT_EQ(snapshot_of(store, "d").state, LoadState::Unloaded) << "queued past max_loaded";
  EXPECT_FALSE(store.request_load("d"));
  release.set_value();
  ASSERT_TRUE(store.wait_loaded("h1", 20));
  ASSERT_TRUE(store.wait_loaded("h2", 20));
  EXPECT_TRUE(store.request_load("d"));
  ASSERT_TRUE(store.wait_loaded("d", 20));
  EXPECT_EQ(snapshot_of(store, "d").state, LoadState::Ready);
}

// A volume of n^3 int16 samples, all `value`.
Volume cube(int n, std::int16_t value) {
  return Volume::from_int16({n, n, n}, std::vector<std::int16_t>(static_cast<std::size_t>(n) * n * n, value));
}

LoadState state_in_list(const VolumeStore& store, const std::string& id) {
  for (const VolumeSnapshot& v : store.list())  // list() does not mark a volume used
    if (v.id == id) return v.state;
  ADD_FAILURE() << id << " not listed";
  return LoadState::Gone;
}

// budget_bytes (the service's volume_cache_mb): room for two volumes. A
// third one's load unloads the least recently used ready volume, the
// fourth the next; a grid a render still holds stays whole after its
// volume is unloaded (shared ownership), and the ready volumes' bytes stay
// within the budget after every load.
TEST(LoadPool, ByteBudgetUnloadsTheLeastRecentlyUsedAndHeldGridsSurvive) {
  const std::uint64_t one = server::grid_bytes(Grid::from_volume(cube(32, 0)));
  ASSERT_EQ(one, 32u * 32 * 32 * sizeof(std::int16_t));  // int16 samples, held once
  // Before the store: its loader threads call on_gone until it is destroyed.
  std::vector<std::string> released;
  std::mutex released_mutex;
  VolumeStore store(VolumeStore::Options{.workers = 1, .timeout_s = 300, .stop_grace_s = 5, .max_loaded = 0,
                                         .budget_bytes = 2 * one + one / 2, .root = nullptr});
  store.on_gone([&](const std::string& id) {
    std::lock_guard lock(released_mutex);
    released.push_back(id);
  });
  auto ready_bytes = [&] {
    std::uint64_t total = 0;
    for (const VolumeSnapshot& v : store.list())
      if (v.state == LoadState::Ready) total += v.bytes;
    return total;
  };
  // on_gone runs just after the load is published: wait for it.
  auto released_count = [&](std::size_t n) {
    return wait_until([&] {
      std::lock_guard lock(released_mutex);
      return released.size() >= n;
    }, 20);
  };
  auto load = [&](const std::string& id, std::int16_t value) {
    store.add_source(id, id, "test", [value](Progress*) { return cube(32, value); });
    ASSERT_TRUE(store.wait_loaded(id, 20)) << id;
    ASSERT_EQ(state_in_list(store, id), LoadState::Ready) << id;
    EXPECT_LE(ready_bytes(), store.budget_bytes()) << "after loading " << id;
  };
  load("a", 1);
  load("b", 2);
  EXPECT_EQ(ready_bytes(), 2 * one);
  // b is held as by a render in flight; a is used after b: b is the least recent.
  const std::shared_ptr<const Grid> held = snapshot_of(store, "b").grid;
  ASSERT_TRUE(held);
  snapshot_of(store, "a");
  load("c", 3);
  ASSERT_TRUE(released_count(1));
  EXPECT_EQ(state_in_list(store, "b"), LoadState::Unloaded);
  EXPECT_EQ(state_in_list(store, "a"), LoadState::Ready);
  const std::vector<float> held_samples = held->to_float();
  EXPECT_EQ(held_samples.size(), 32u * 32 * 32);
  EXPECT_TRUE(std::all_of(held_samples.begin(), held_samples.end(), [](float x) { return x == 2; }))
      << "the held grid of an unloaded volume changed";
  // Next: a (found before c was loaded) goes, c stays.
  load("d", 4);
  ASSERT_TRUE(released_count(2));
  EXPECT_EQ(state_in_list(store, "a"), LoadState::Unloaded);
  EXPECT_EQ(state_in_list(store, "c"), LoadState::Ready);
  {
    std::lock_guard lock(released_mutex);
    EXPECT_EQ(released, (std::vector<std::string>{"b", "a"}));
  }
  // b asked again loads again (its loader kept) and unloads c.
  EXPECT_TRUE(store.request_load("b"));
  ASSERT_TRUE(store.wait_loaded("b", 20));
  EXPECT_EQ(state_in_list(store, "b"), LoadState::Ready);
  EXPECT_EQ(state_in_list(store, "c"), LoadState::Unloaded);
  EXPECT_EQ(snapshot_of(store, "b").grid->at(0, 0, 0), 2);
  EXPECT_EQ(ready_bytes(), 2 * one);
}

// The service with volume_cache_mb 2: three 64^3 volumes (1 MiB of float
// samples each) posted in turn; /v1/metrics reports the budget, the bytes
// of each ready volume and their total, and the first one posted is
// unloaded when the third is ready.
TEST(LoadPool, ServiceReportsTheBudgetAndUnloadsPastIt) {
  const fs::path data = testing::scratch_dir("service_budget");
  for (int n = 0; n < 3; ++n)
    save_volume(cube(64, static_cast<std::int16_t>(n)), data / ("v" + std::to_string(n) + ".nii"));
  std::unique_ptr<server::Server> s(start_data_server(data, [](server::ServerConfig& c) {
    apply_config_json(R"({"volume_cache_mb": 1})", &c, "test.json");
  }));
  const std::int64_t one = 64 * 64 * 64 * 2;  // int16 samples, held once: two fit in 1 MB
  std::vector<std::string> ids;
  for (int n = 0; n < 3; ++n) {
    auto r = post_json(*make_client(s->port()), "/v1/volumes", {{"path", "v" + std::to_string(n) + ".nii"}});
    ASSERT_TRUE(r && (r->status == 200 || r->status == 202)) << (r ? r->body : "no answer");
    ids.push_back(json::parse(r->body, nullptr, false).value("id", ""));
    ASSERT_EQ(wait_loaded(s->port(), ids.back(), 20).value("status", ""), "ready") << ids.back();
  }
  const json m = metrics(s->port());
  EXPECT_EQ(counter(m, "volumes", "budget_bytes"), 1 << 20);
  EXPECT_EQ(counter(m, "volumes", "reserved_bytes"), 0) << m.dump();  // no load in flight
  EXPECT_EQ(counter(m, "volumes", "bytes"), 2 * one) << m.dump();
  EXPECT_EQ(counter(m, "volumes", "ready"), 2);
  const json by_id = m["volumes"]["bytes_by_id"];
  EXPECT_FALSE(by_id.contains(ids[0])) << by_id.dump();
  EXPECT_EQ(by_id.value(ids[1], std::int64_t{0}), one) << by_id.dump();
  EXPECT_EQ(by_id.value(ids[2], std::int64_t{0}), one) << by_id.dump();
}

// A load that reports bytes shows them (read, total, the fraction) in its
// snapshot while it runs; ready, the volume reports its memory.
TEST(LoadPool, LoadsReportBytesRead) {
  std::promise<void> release;
  const std::shared_future<void> gate = release.get_future().share();
  VolumeStore store(VolumeStore::Options{.workers = 1, .timeout_s = 300, .stop_grace_s = 5, .root = nullptr});
  store.add_source("r", "r", "test", [gate](Progress* p) {
    p->update_bytes(500, 2000, "reading samples");
    gate.wait();
    return small_volume();
  });
  ASSERT_TRUE(wait_until([&] { return snapshot_of(store, "r").bytes_read == 500; }, 20));
  const VolumeSnapshot v = snapshot_of(store, "r");
  EXPECT_EQ(v.state, LoadState::Loading);
  EXPECT_EQ(v.bytes_total, 2000u);
  EXPECT_EQ(v.stage, "reading samples");
  EXPECT_DOUBLE_EQ(v.progress, 0.25);
  release.set_value();
  ASSERT_TRUE(store.wait_loaded("r", 20));
  EXPECT_EQ(snapshot_of(store, "r").bytes, server::grid_bytes(Grid::from_volume(small_volume())));
}

}  // namespace
}  // namespace isocast::faults
