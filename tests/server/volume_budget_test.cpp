// The volume budget counts the load in flight (server/volume_store.h,
// Options::budget_bytes): a loader that reports its samples' size
// (Progress::reserve) before allocating them has the least recently used
// ready volumes unloaded first, until the ready bytes plus the reservation
// fit; the reservation becomes the ready volume's bytes, or is dropped when
// the load fails, times out or is cancelled, and unloads nothing more. The
// loaders (NIfTI, NRRD, DICOM) report the exact size once, before they
// read a sample.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <future>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "core/progress.h"
#include "io/load.h"
#include "samples/dicom_writer.h"
#include "server/volume_store.h"
#include "tests/common/testing.h"

namespace isocast::server {
namespace {

// 32^3 int16 samples: 64 KiB, held once by the grid.
constexpr std::uint64_t kOne = 32 * 32 * 32 * sizeof(std::int16_t);

Volume volume_of(std::int64_t slabs, std::int16_t value) {
  const std::size_t n = static_cast<std::size_t>(32 * 32 * 32 * slabs);
  return Volume::from_int16({32, 32, 32 * slabs}, std::vector<std::int16_t>(n, value));
}

// A store with one loader thread and a byte budget, recording what it unloads.
struct Budgeted {
  explicit Budgeted(std::uint64_t budget, double timeout_s = 300)
      : store(VolumeStore::Options{.workers = 1, .timeout_s = timeout_s, .stop_grace_s = 5, .max_loaded = 0,
                                   .budget_bytes = budget, .root = nullptr}) {
    store.on_gone([this](const std::string& id) {
      std::lock_guard lock(mutex);
      released.push_back(id);
    });
  }
  ~Budgeted() { store.on_gone({}); }
  // A volume of `slabs` x kOne loaded to Ready, then used (the most recent).
  void load(const std::string& id, std::int64_t slabs, std::int16_t value) {
    store.add_source(id, id, "test", [slabs, value](Progress* p) {
      report_reserve(p, static_cast<std::uint64_t>(slabs) * kOne);
      return volume_of(slabs, value);
    });
    ASSERT_TRUE(store.wait_loaded(id, 20)) << id;
    ASSERT_EQ(state(id), LoadState::Ready) << id;
    VolumeSnapshot s;
    store.find(id, &s);
  }
  LoadState state(const std::string& id) const {
    for (const VolumeSnapshot& v : store.list())  // list() does not mark a volume used
      if (v.id == id) return v.state;
    ADD_FAILURE() << id << " not listed";
    return LoadState::Gone;
  }
  std::uint64_t ready_bytes() const {
    std::uint64_t total = 0;
    for (const VolumeSnapshot& v : store.list())
      if (v.state == LoadState::Ready) total += v.bytes;
    return total;
  }
  std::vector<std::string> unloaded() {
    std::lock_guard lock(mutex);
    return released;
  }
  std::mutex mutex;
  std::vector<std::string> released;
  VolumeStore store;  // last: its loader threads call on_gone until it is gone
};

// A loader that reserves `bytes`, says so, waits for `gate`, then returns a
// volume of `slabs` (or throws, when `fail`).
// The loader shares only the promises' states: an abandoned one may outlive this.
struct Gated {
  std::shared_ptr<std::promise<void>> reserved_promise = std::make_shared<std::promise<void>>();
  std::promise<void> open_promise;
  std::shared_future<void> reserved = reserved_promise->get_future().share();
  std::shared_future<void> gate = open_promise.get_future().share();
  std::function<Volume(Progress*)> loader(std::uint64_t bytes, std::int64_t slabs, bool fail = false) {
    return [said = reserved_promise, gate = gate, bytes, slabs, fail](Progress* p) {
      report_reserve(p, bytes);
      said->set_value();
      gate.wait();
      if (fail) throw std::runtime_error("the test's loader failed");
      return volume_of(slabs, 9);
    };
  }
  bool wait_reserved() { return reserved.wait_for(std::chrono::seconds(20)) == std::future_status::ready; }
  void open() { open_promise.set_value(); }
};

// Budget 4 x kOne, a, b, c ready (3 x kOne, a the least recently used): a
// load reserving 2 x kOne unloads a only (3 + 2 > 4, 2 + 2 = 4) before it
// allocates; ready it holds exactly its reservation, reserved back to 0.
TEST(VolumeBudget, ReservationUnloadsTheLeastRecentlyUsedBeforeTheLoadAllocates) {
  Budgeted b(4 * kOne);
  b.load("a", 1, 1);
  b.load("b", 1, 2);
  b.load("c", 1, 3);
  EXPECT_EQ(b.ready_bytes(), 3 * kOne);
  EXPECT_EQ(b.store.reserved_bytes(), 0u);
  Gated g;
  b.store.add_source("big", "big", "test", g.loader(2 * kOne, 2));
  ASSERT_TRUE(g.wait_reserved());
  // The loader is blocked after reserving: a is gone already, b and c fit.
  EXPECT_EQ(b.store.reserved_bytes(), 2 * kOne);
  EXPECT_EQ(b.state("a"), LoadState::Unloaded);
  EXPECT_EQ(b.state("b"), LoadState::Ready);
  EXPECT_EQ(b.state("c"), LoadState::Ready);
  EXPECT_EQ(b.state("big"), LoadState::Loading);
  EXPECT_EQ(b.ready_bytes(), 2 * kOne);
  EXPECT_EQ(b.unloaded(), std::vector<std::string>{"a"});
  g.open();
  ASSERT_TRUE(b.store.wait_loaded("big", 20));
  EXPECT_EQ(b.state("big"), LoadState::Ready);
  EXPECT_EQ(b.store.reserved_bytes(), 0u);
  EXPECT_EQ(b.ready_bytes(), 4 * kOne);
  EXPECT_EQ(b.state("b"), LoadState::Ready);
  EXPECT_EQ(b.state("c"), LoadState::Ready);
  EXPECT_EQ(b.unloaded(), std::vector<std::string>{"a"});
  // a asked again reserves 1 x kOne: b, now the least recently used, goes.
  EXPECT_TRUE(b.store.request_load("a"));
  ASSERT_TRUE(b.store.wait_loaded("a", 20));
  EXPECT_EQ(b.state("a"), LoadState::Ready);
  EXPECT_EQ(b.state("b"), LoadState::Unloaded);
  EXPECT_EQ(b.ready_bytes(), 4 * kOne);
  EXPECT_EQ(b.unloaded(), (std::vector<std::string>{"a", "b"}));
}

// A volume larger than the whole budget still loads, after every ready
// volume is unloaded for its reservation.
TEST(VolumeBudget, AVolumeLargerThanTheBudgetUnloadsEverythingAndLoads) {
  Budgeted b(2 * kOne);
  b.load("a", 1, 1);
  b.load("b", 1, 2);
  Gated g;
  b.store.add_source("huge", "huge", "test", g.loader(3 * kOne, 3));
  ASSERT_TRUE(g.wait_reserved());
  EXPECT_EQ(b.store.reserved_bytes(), 3 * kOne);
  EXPECT_EQ(b.ready_bytes(), 0u);
  EXPECT_EQ(b.unloaded(), (std::vector<std::string>{"a", "b"}));
  g.open();
  ASSERT_TRUE(b.store.wait_loaded("huge", 20));
  EXPECT_EQ(b.state("huge"), LoadState::Ready);
  EXPECT_EQ(b.ready_bytes(), 3 * kOne);
  EXPECT_EQ(b.store.reserved_bytes(), 0u);
}

// A load that fails after reserving, one cancelled (its source changed:
// the id is Gone) and one past its deadline each leave nothing reserved
// and unload nothing more than the reservation did.
TEST(VolumeBudget, FailedCancelledAndTimedOutLoadsDropTheirReservation) {
  Budgeted b(4 * kOne, /*timeout_s=*/0.3);
  b.load("a", 1, 1);
  b.load("b", 1, 2);
  b.load("c", 1, 3);
  {
    Gated g;
    b.store.add_source("fails", "fails", "test", g.loader(2 * kOne, 2, /*fail=*/true));
    ASSERT_TRUE(g.wait_reserved());
    EXPECT_EQ(b.store.reserved_bytes(), 2 * kOne);
    g.open();
    ASSERT_TRUE(b.store.wait_loaded("fails", 20));
    EXPECT_EQ(b.state("fails"), LoadState::Failed);
    EXPECT_EQ(b.store.reserved_bytes(), 0u);
    EXPECT_EQ(b.unloaded(), std::vector<std::string>{"a"});
    EXPECT_EQ(b.state("b"), LoadState::Ready);
    EXPECT_EQ(b.state("c"), LoadState::Ready);
  }
  {
    // b and c fit next to 2 x kOne: nothing is unloaded this time.
    Gated g;
    b.store.add_source("old", "old", "test", g.loader(2 * kOne, 2), "series", "state 1");
    ASSERT_TRUE(g.wait_reserved());
    EXPECT_EQ(b.store.reserved_bytes(), 2 * kOne);
    // The series changed at its source: "old" is Gone, its load cancelled.
    b.store.add_source("new", "new", "test", [](Progress*) { return volume_of(1, 5); }, "series", "state 2");
    EXPECT_EQ(b.state("old"), LoadState::Gone);
    EXPECT_EQ(b.store.reserved_bytes(), 0u);
    g.open();  // its loader returns, and publishes nothing
    ASSERT_TRUE(b.store.wait_loaded("new", 20));
    EXPECT_EQ(b.state("new"), LoadState::Ready);
    EXPECT_EQ(b.state("old"), LoadState::Gone);
    EXPECT_EQ(b.store.reserved_bytes(), 0u);
    EXPECT_EQ(b.ready_bytes(), 3 * kOne);  // b, c, new
    EXPECT_EQ(b.unloaded(), (std::vector<std::string>{"a", "old"}));
  }
  {
    // Past load_timeout_s while blocked after reserving 1 x kOne (fits).
    Gated g;
    b.store.add_source("slow", "slow", "test", g.loader(kOne, 1));
    ASSERT_TRUE(g.wait_reserved());
    ASSERT_TRUE(b.store.wait_loaded("slow", 20));
    EXPECT_EQ(b.state("slow"), LoadState::Failed);
    EXPECT_EQ(b.store.reserved_bytes(), 0u);
    g.open();  // its abandoned thread ends and publishes nothing
    EXPECT_EQ(b.ready_bytes(), 3 * kOne);
    EXPECT_EQ(b.unloaded(), (std::vector<std::string>{"a", "old"}));
  }
}

// A render holding a volume's grid (as VolumeSnapshot::grid) keeps reading
// it, unchanged, while the volume is unloaded for another's reservation.
TEST(VolumeBudget, AHeldGridStaysReadableWhileUnloadedForAReservation) {
  Budgeted b(2 * kOne);
  b.load("a", 1, 7);
  VolumeSnapshot held;
  ASSERT_TRUE(b.store.find("a", &held));
  ASSERT_TRUE(held.grid);
  Gated g;
  b.store.add_source("next", "next", "test", g.loader(2 * kOne, 2));
  ASSERT_TRUE(g.wait_reserved());
  EXPECT_EQ(b.state("a"), LoadState::Unloaded);
  auto all_seven = [&] {
    const std::vector<float> s = held.grid->to_float();
    return s.size() == 32u * 32 * 32 && std::all_of(s.begin(), s.end(), [](float x) { return x == 7; });
  };
  EXPECT_TRUE(all_seven()) << "the held grid changed while its volume was unloaded";
  g.open();
  ASSERT_TRUE(b.store.wait_loaded("next", 20));
  EXPECT_EQ(b.state("next"), LoadState::Ready);
  EXPECT_TRUE(all_seven()) << "the held grid changed after the next volume loaded";
}

// What a load tells its Progress: every stage, and each reservation.
class Recorder : public Progress {
 public:
  void update(double, std::string_view stage) override { events.emplace_back(stage); }
  void update_bytes(std::uint64_t, std::uint64_t, std::string_view stage) override { events.emplace_back(stage); }
  void reserve(std::uint64_t bytes) override {
    reserved.push_back(bytes);
    events.emplace_back("reserve");
  }
  // The reservation came before any stage that reads or decodes samples.
  bool reserved_before_samples() const {
    const auto r = std::find(events.begin(), events.end(), "reserve");
    for (auto e = events.begin(); e != r; ++e)
      if (e->find("samples") != std::string::npos || e->find("slices") != std::string::npos) return false;
    return r != events.end();
  }
  std::vector<std::string> events;
  std::vector<std::uint64_t> reserved;
};

std::uint64_t reserved_by_load(const std::filesystem::path& path, Recorder* r) {
  LoadOptions options;
  options.progress = r;
  const Volume v = load_volume(path, options);
  EXPECT_EQ(r->reserved.size(), 1u) << path;
  EXPECT_TRUE(r->reserved_before_samples()) << path;
  EXPECT_EQ(r->reserved.empty() ? 0 : r->reserved.front(),
            static_cast<std::uint64_t>(v.dims[0] * v.dims[1] * v.dims[2]) *
                (v.type() == SampleType::Int16 ? 2 : 4))
      << path;
  return r->reserved.empty() ? 0 : r->reserved.front();
}

// NIfTI (plain and gzip), NRRD and a DICOM series reserve dims x bytes per
// sample of what they store, once, before they read a sample.
TEST(VolumeBudget, LoadersReserveTheirSamplesOnceBeforeReadingThem) {
  const std::filesystem::path dir = testing::scratch_dir("reserve");
  std::vector<std::int16_t> i16(20 * 30 * 40);
  for (std::size_t n = 0; n < i16.size(); ++n) i16[n] = static_cast<std::int16_t>(n % 1000 - 500);
  const Volume ints = Volume::from_int16({20, 30, 40}, i16);
  std::vector<float> f32(12 * 10 * 8);
  for (std::size_t n = 0; n < f32.size(); ++n) f32[n] = 0.25f * static_cast<float>(n);
  const Volume floats = Volume::from_float({12, 10, 8}, f32);
  save_volume(ints, dir / "i.nii");
  save_volume(floats, dir / "f.nii.gz");
  save_volume(ints, dir / "i.nrrd");
  write_dicom_series(ints, dir / "dicom");
  Recorder nii, gz, nrrd, dcm;
  EXPECT_EQ(reserved_by_load(dir / "i.nii", &nii), 20u * 30 * 40 * 2);
  EXPECT_EQ(reserved_by_load(dir / "f.nii.gz", &gz), 12u * 10 * 8 * 4);
  EXPECT_EQ(reserved_by_load(dir / "i.nrrd", &nrrd), 20u * 30 * 40 * 2);
  EXPECT_EQ(reserved_by_load(dir / "dicom", &dcm), 20u * 30 * 40 * 2);
}

}  // namespace
}  // namespace isocast::server
