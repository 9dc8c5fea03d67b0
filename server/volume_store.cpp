#include "server/volume_store.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <optional>
#include <stdexcept>
#include <tuple>

#include <unistd.h>

#include "io/load.h"
#include "io/load_identity.h"
#include "core/progress.h"
#include "render/scene.h"
#include "samples/phantoms.h"
#include "server/lru_cache.h"

namespace isocast::server {

const char* to_string(LoadState s) {
  switch (s) {
    case LoadState::Unloaded: return "unloaded";
    case LoadState::Loading: return "loading";
    case LoadState::Ready: return "ready";
    case LoadState::Failed: return "failed";
    case LoadState::Gone: return "gone";
  }
  return "unknown";
}

// A file or folder volume's source: stamped when named (the id derives
// from it) and by the loader as it read each file.
struct VolumeStore::FileSource {
  SourceIdentity named;
  std::shared_ptr<ReadLog> read;
  std::filesystem::path root;  // the data folder: changes are named relative to it
  std::string relative;
  std::string choice;  // LoadChoice::key()
};

using Clock = std::chrono::steady_clock;

struct VolumeStore::Entry {
  VolumeSnapshot snap;
  std::function<Volume(Progress*)> loader;  // null for phantoms
  std::shared_ptr<const FileSource> file;   // null for phantoms and remote sources
  std::string remote_state;                 // remote sources: what the source said when named
  std::uint64_t attempt = 0;                // of the load queued or running
  std::shared_ptr<Job> job;                 // that load, while Loading
  std::optional<Clock::time_point> running_since;  // while a loader thread runs it
  // While Loading: the bytes its loader reserved for its samples before
  // allocating them (Progress::reserve), counted against the budget until
  // the load ends (then its grid's bytes count instead, or nothing).
  std::uint64_t reserved = 0;
  mutable Clock::time_point last_used{};    // last found: the least recent is unloaded first (max_loaded)
};

// One load attempt, shared by the store and the loader thread running it
// (which may outlive the store when it is stuck).
struct VolumeStore::Job {
  enum Cancel : int { None = 0, TimedOut = 1, Stopping = 2 };
  std::string id, name;
  std::uint64_t attempt = 0;
  std::function<Volume(Progress*)> loader;  // null: the phantom `name`
  std::atomic<int> cancel{None};
};

// What the store and its loader threads share.
struct VolumeStore::Pool {
  std::mutex mutex;             // guards the members below and every Worker's fields
  std::condition_variable cv;   // pending work, stop, a thread ending
  std::deque<std::shared_ptr<Job>> pending;
  bool stop = false;
  // The store while it exists: loader threads reach it only through this
  // pointer, holding store_mutex, so the destructor can cut them off.
  std::mutex store_mutex;
  VolumeStore* store = nullptr;
};

struct VolumeStore::Worker {
  std::thread thread;         // touched by the store only (under its mutex_)
  std::shared_ptr<Job> job;   // the job it runs
  bool abandoned = false;     // replaced: ends after its job
  bool ended = false;         // its thread function is returning
};

// Forwards loader progress into the entry; aborts the load (throws) once
// the load is cancelled: past its deadline, or the store stopping.
class VolumeStore::JobProgress : public Progress {
 public:
  JobProgress(Pool& pool, const Job& job) : pool_(pool), job_(job) {}
  void update(double fraction, std::string_view stage) override {
    check();
    with_entry([&](VolumeStore&, Entry& e) {
      e.snap.progress = std::clamp(fraction, 0.0, 1.0);
      e.snap.stage = std::string(stage);
    });
  }
  void update_bytes(std::uint64_t done, std::uint64_t total, std::string_view stage) override {
    check();
    const double rate = rate_.add(done, stage);
    with_entry([&](VolumeStore&, Entry& e) {
      e.snap.progress = total ? std::clamp(static_cast<double>(done) / static_cast<double>(total), 0.0, 1.0) : 0.0;
      e.snap.stage = std::string(stage);
      e.snap.bytes_read = done;
      e.snap.bytes_total = total;
      e.snap.bytes_per_second = rate;
    });
  }
  // The loader knows its samples' size and is about to allocate them: the
  // least recently used ready volumes are unloaded first, until the ready
  // ones and every reservation fit the budget (this thread, the store's lock).
  void reserve(std::uint64_t bytes) override {
    check();
    std::vector<std::string> unloaded;
    std::function<void(const std::string&)> notify;
    {
      // Held while on_gone runs, as in finish().
      std::lock_guard link(pool_.store_mutex);
      with_entry_linked([&](VolumeStore& s, Entry& e) {
        e.reserved = bytes;
        s.fit_budget_locked(&e, &unloaded);
        notify = s.on_gone_;
      });
      if (notify)
        for (const std::string& id : unloaded) notify(id);
    }
    check();  // cancelled meanwhile: the reservation went with the attempt
  }
  void check() const {
    if (job_.cancel == Job::Stopping) throw std::runtime_error("the server is stopping");
    if (job_.cancel == Job::TimedOut) throw std::runtime_error("the load ran past its deadline");
  }
  // The load starts: its deadline runs from now.
  void begin() {
    with_entry([&](VolumeStore& s, Entry& e) {
      e.running_since = Clock::now();
      e.snap.stage = "loading";
      s.cv_.notify_all();  // the watchdog learns the new deadline
    });
    check();
  }
  void finish(std::shared_ptr<const Grid> grid, std::shared_ptr<const VolumeInfo> info, std::string error) {
    std::vector<std::string> unloaded;
    std::function<void(const std::string&)> notify;
    // The link stays held while on_gone runs (outside the store's lock):
    // the store cannot go meanwhile.
    std::lock_guard link(pool_.store_mutex);
    with_entry_linked([&](VolumeStore& s, Entry& e) {
      e.job.reset();
      e.running_since.reset();
      e.reserved = 0;  // the grid's bytes count from now on, or nothing
      if (error.empty()) {
        e.snap.bytes = grid_bytes(*grid);
        e.snap.pipeline = std::make_shared<Pipeline>(grid);
        e.snap.grid = std::move(grid);
        e.snap.info = std::move(info);
        e.snap.state = LoadState::Ready;
        e.snap.progress = 1;
        e.snap.stage = "ready";
        s.fit_budget_locked(&e, &unloaded);
        notify = s.on_gone_;
      } else {
        e.snap.state = LoadState::Failed;
        e.snap.error = std::move(error);
        e.snap.stage = "failed";
      }
      s.cv_.notify_all();
    });
    if (notify)
      for (const std::string& id : unloaded) notify(id);
  }

 private:
  // Runs f(store, entry) under the store's lock when the store still exists
  // and the entry still waits for this attempt (not failed past its
  // deadline, not asked again meanwhile).
  template <class F>
  void with_entry(F f) {
    std::lock_guard link(pool_.store_mutex);
    with_entry_linked(f);
  }
  // The same with pool_.store_mutex already held.
  template <class F>
  void with_entry_linked(F f) {
    VolumeStore* s = pool_.store;
    if (!s) return;
    std::lock_guard lock(s->mutex_);
    const auto it = s->entries_.find(job_.id);
    if (it == s->entries_.end()) return;
    Entry& e = *it->second;
    if (e.attempt == job_.attempt && e.snap.state == LoadState::Loading) f(*s, e);
  }

  Pool& pool_;
  const Job& job_;
  ByteRate rate_;
};

namespace {

// A short, URL-safe id for a relative path and the identity of its files:
// the path's slug plus a hash of both.
std::string file_id(const std::string& relative, std::uint64_t identity) {
  std::string slug;
  for (char c : relative) {
    const bool ok = std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' || c == '.';
    slug += ok ? c : '-';
  }
  if (slug.size() > 40) slug = slug.substr(slug.size() - 40);
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : relative) h = (h ^ c) * 1099511628211ull;
  for (int b = 0; b < 8; ++b) h = (h ^ ((identity >> (8 * b)) & 0xff)) * 1099511628211ull;
  char buf[13];
  std::snprintf(buf, sizeof buf, "%012llx", static_cast<unsigned long long>(h & 0xffffffffffffull));
  return "f-" + slug + "-" + buf;
}

VolumeInfo describe_volume(const Volume& v, const Grid& grid) {
  VolumeInfo info;
  info.dims = v.dims;
  info.spacing = v.spacing();
  info.affine = v.affine;
  info.modality = v.modality;
  info.description = v.series_description;
  info.sample_type = to_string(grid.type());
  info.warnings = v.warnings;
  info.histogram = histogram(grid, 128);
  info.default_iso = default_iso(grid);
  info.series_uid = v.series_uid;
  info.study_uid = v.study_uid;
  info.series_number = v.series_number;
  info.invert_display = v.invert_display;
  if (v.window) {
    info.has_window = true;
    info.window_center = v.window->center;
    info.window_width = v.window->width;
  }
  return info;
}

}  // namespace

std::uint64_t grid_bytes(const Grid& grid) { return grid.sample_bytes(); }

std::uint64_t default_volume_budget() {
  const long pages = ::sysconf(_SC_PHYS_PAGES), size = ::sysconf(_SC_PAGESIZE);
  if (pages <= 0 || size <= 0) return std::uint64_t{4} << 30;
  return static_cast<std::uint64_t>(pages) * static_cast<std::uint64_t>(size) / 2;
}

Histogram histogram(const Grid& grid, int bins) {
  Histogram h;
  h.bins.assign(std::max(bins, 1), 0);
  if (grid.empty()) return h;
  std::tie(h.min, h.max) = grid.range();
  const double width = h.max > h.min ? (static_cast<double>(h.max) - h.min) / h.bins.size() : 1.0;
  const auto last = static_cast<std::int64_t>(h.bins.size()) - 1;
  grid.visit([&](const auto* v) {
    for (std::int64_t n = 0; n < grid.size(); ++n) {
      const auto b = static_cast<std::int64_t>((static_cast<float>(v[n]) - h.min) / width);
      ++h.bins[std::clamp<std::int64_t>(b, 0, last)];
    }
  });
  return h;
}

VolumeStore::VolumeStore() : VolumeStore(Options{}) {}

VolumeStore::VolumeStore(Options options) : options_(std::move(options)), pool_(std::make_shared<Pool>()) {
  options_.workers = std::max(1, options_.workers);
  pool_->store = this;
  {
    std::lock_guard lock(mutex_);
    for (int n = 0; n < options_.workers; ++n) start_worker();
  }
  watchdog_ = std::thread([this] { watchdog_loop(); });
}

VolumeStore::~VolumeStore() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  watchdog_.join();
  // Queued loads are dropped, running ones told to stop ...
  {
    std::lock_guard lock(pool_->mutex);
    pool_->stop = true;
    pool_->pending.clear();
    for (const auto& w : workers_)
      if (w->job) {
        int none = Job::None;
        w->job->cancel.compare_exchange_strong(none, Job::Stopping);
      }
  }
  pool_->cv.notify_all();
  // ... and get a little while to end (they end Failed) ...
  {
    std::unique_lock lock(pool_->mutex);
    pool_->cv.wait_for(lock, std::chrono::duration<double>(options_.stop_grace_s), [this] {
      return std::all_of(workers_.begin(), workers_.end(), [](const auto& w) { return w->ended; });
    });
  }
  // ... then the threads lose the store: one stuck in the kernel is left behind.
  {
    std::lock_guard link(pool_->store_mutex);
    pool_->store = nullptr;
  }
  for (const auto& w : workers_) {
    bool ended = false;
    {
      std::lock_guard lock(pool_->mutex);
      ended = w->ended;
    }
    if (ended) w->thread.join();
    else w->thread.detach();
  }
}

void VolumeStore::start_worker() {
  auto w = std::make_shared<Worker>();
  w->thread = std::thread(worker_main, pool_, w);
  workers_.push_back(std::move(w));
}

void VolumeStore::worker_main(std::shared_ptr<Pool> pool, std::shared_ptr<Worker> self) {
  for (;;) {
    std::shared_ptr<Job> job;
    {
      std::unique_lock lock(pool->mutex);
      pool->cv.wait(lock, [&] { return pool->stop || !pool->pending.empty(); });
      if (pool->stop) break;
      job = pool->pending.front();
      pool->pending.pop_front();
      self->job = job;
    }
    run_job(*pool, job);
    std::lock_guard lock(pool->mutex);
    self->job.reset();
    if (self->abandoned) break;  // its replacement serves the queue
  }
  std::lock_guard lock(pool->mutex);
  self->ended = true;
  pool->cv.notify_all();
}

// Loads one volume (outside every lock) and publishes its grid and
// description, or its error.
void VolumeStore::run_job(Pool& pool, const std::shared_ptr<Job>& job) {
  JobProgress progress(pool, *job);
  std::shared_ptr<const Grid> grid;
  std::shared_ptr<const VolumeInfo> info;
  std::string error;
  try {
    progress.begin();
    {
      Volume v = job->loader ? job->loader(&progress) : make_phantom(job->name);
      progress.update(1, "preparing");
      // The grid takes the samples (one copy); v keeps its header fields.
      grid = std::make_shared<const Grid>(Grid::from_volume(std::move(v)));
      info = std::make_shared<const VolumeInfo>(describe_volume(v, *grid));
    }
    progress.check();
  } catch (const std::exception& ex) {
    // Bounded: a series of many broken files can make a long message.
    constexpr std::size_t kMaxError = 2000;
    error = ex.what();
    if (error.size() > kMaxError)
      error = error.substr(0, kMaxError) + "... (" + std::to_string(error.size() - kMaxError) + " more characters)";
    if (error.empty()) error = "the load failed";
  } catch (...) {
    error = "the load failed (an unknown error)";
  }
  progress.finish(std::move(grid), std::move(info), std::move(error));
}

// Fails the loads that run past their deadline and replaces their threads.
void VolumeStore::watchdog_loop() {
  const auto timeout = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(options_.timeout_s));
  std::unique_lock lock(mutex_);
  while (!stop_) {
    const auto now = Clock::now();
    auto next = now + std::chrono::seconds(1);
    bool failed = false;
    for (auto& [id, e] : entries_) {
      if (e->snap.state != LoadState::Loading || !e->running_since) continue;
      const auto deadline = *e->running_since + timeout;
      if (deadline > now) {
        next = std::min(next, deadline);
        continue;
      }
      char seconds[32];
      std::snprintf(seconds, sizeof seconds, "%g", options_.timeout_s);
      e->snap.state = LoadState::Failed;
      e->snap.error = "the load did not finish within " + std::string(seconds) + " s (load_timeout_s; it was at \"" +
                      e->snap.stage + "\") and was abandoned";
      e->snap.stage = "failed";
      e->running_since.reset();
      e->reserved = 0;
      failed = true;
      const std::shared_ptr<Job> job = std::move(e->job);
      if (!job) continue;
      int none = Job::None;
      job->cancel.compare_exchange_strong(none, Job::TimedOut);
      // Its thread may be stuck for good: left to end on its own, replaced.
      std::lock_guard pool_lock(pool_->mutex);
      for (auto w = workers_.begin(); w != workers_.end(); ++w)
        if ((*w)->job == job) {
          (*w)->abandoned = true;
          (*w)->thread.detach();
          workers_.erase(w);
          start_worker();
          break;
        }
    }
    if (failed) cv_.notify_all();  // wait_loaded
    cv_.wait_until(lock, next);
  }
}

void VolumeStore::add_phantom(const std::string& name) {
  std::lock_guard lock(mutex_);
  if (entries_.count(name)) return;
  auto e = std::make_unique<Entry>();
  e->snap.id = e->snap.name = name;
  e->snap.source = "phantom";
  entries_[name] = std::move(e);
  order_.push_back(name);
}

std::string LoadChoice::key() const {
  if (!series_uid && volume_index == 0 && !allow_nonuniform) return "";
  return "\nseries=" + series_uid.value_or("") + "\nvolume_index=" + std::to_string(volume_index) +
         "\nallow_nonuniform=" + (allow_nonuniform ? "1" : "0");
}

std::string VolumeStore::add_file(const std::filesystem::path& resolved, const std::string& relative,
                                  const LoadChoice& choice) {
  // The data folder's absolute path, which clients never see: errors name
  // files relative to it.
  const std::string full = resolved.string();
  std::string root_text;
  if (full.size() > relative.size() && full.compare(full.size() - relative.size(), relative.size(), relative) == 0)
    root_text = full.substr(0, full.size() - relative.size());
  // The last volume of this path keeps its id while what it read is
  // unchanged (headers hashed again, not only a stat); the files it read
  // are stamped into the new identity otherwise (a NIfTI .img, an NRRD
  // data file).
  std::string previous;
  std::shared_ptr<const FileSource> before;
  {
    std::lock_guard lock(mutex_);
    if (auto it = latest_.find("file\n" + relative + choice.key()); it != latest_.end()) {
      previous = it->second;
      before = entries_.at(previous)->file;
    }
  }
  std::vector<std::filesystem::path> also;
  if (!previous.empty()) {
    if (check(previous, true).empty()) {
      {
        std::lock_guard lock(mutex_);
        // Asked again after a failure with the files unchanged: a fresh
        // attempt, not the cached failure.
        if (Entry* e = entries_.at(previous).get(); e->snap.state == LoadState::Failed) reset_locked(e);
      }
      request_load(previous);
      return previous;
    }
    if (before)
      for (const FileStamp& f : before->read->files()) also.push_back(f.path);
  }
  auto file = std::make_shared<FileSource>();
  file->named = identify(resolved, also);
  file->read = std::make_shared<ReadLog>();
  file->root = root_text;
  file->relative = relative;
  file->choice = choice.key();
  const std::string id =
      file_id(relative, file->named.digest() ^ (file->choice.empty() ? 0 : fnv1a(file->choice)));
  std::shared_ptr<ReadLog> log = file->read;
  // Files open only inside the data folder (options_.root).
  std::shared_ptr<const InputRoot> root = options_.root;
  return add_entry(id, relative, "file", [resolved, root, log, choice](Progress* progress) {
    LoadOptions options;
    options.series_uid = choice.series_uid;
    options.volume_index = choice.volume_index;
    options.allow_nonuniform = choice.allow_nonuniform;
    options.progress = progress;
    options.read_log = log.get();
    options.root = root.get();
    try {
      Volume v = load_volume(resolved, options);
      if (root)
        for (std::string& w : v.warnings) w = root->relative_message(w);
      return v;
    } catch (const std::exception& e) {
      throw std::runtime_error(root ? root->relative_message(e.what()) : e.what());
    }
  }, std::move(file));
}

std::string VolumeStore::add_source(const std::string& id, const std::string& name, const std::string& source,
                                    std::function<Volume(Progress*)> loader, const std::string& key,
                                    const std::string& state) {
  std::string went;
  std::function<void(const std::string&)> notify;
  if (!key.empty()) {
    std::lock_guard lock(mutex_);
    auto it = latest_.find("source\n" + key);
    if (it != latest_.end() && it->second != id) {
      Entry* e = entries_.at(it->second).get();
      const bool usable = e->snap.state != LoadState::Failed && e->snap.state != LoadState::Gone;
      // Not known to have changed: the latest id stands.
      if (state.empty() && usable) return it->second;
      if (!state.empty()) {
        const std::string reason = "the series changed at its source since volume \"" + it->second +
                                   "\" was loaded (then: " + (e->remote_state.empty() ? "unknown" : e->remote_state) +
                                   "; now: " + state + "): POST /v1/volumes again for the new data's id";
        if (make_gone_locked(e, reason)) went = it->second;
      }
    }
    latest_["source\n" + key] = id;
    notify = on_gone_;
  }
  if (!went.empty() && notify) notify(went);
  add_entry(id, name, source, std::move(loader), nullptr);
  std::lock_guard lock(mutex_);
  entries_.at(id)->remote_state = state;
  return id;
}

std::string VolumeStore::add_entry(const std::string& id, const std::string& name, const std::string& source,
                                   std::function<Volume(Progress*)> loader, std::shared_ptr<const FileSource> file) {
  {
    std::lock_guard lock(mutex_);
    if (file) latest_["file\n" + file->relative + file->choice] = id;
    if (!entries_.count(id)) {
      auto e = std::make_unique<Entry>();
      e->snap.id = id;
      e->snap.name = name;
      e->snap.source = source;
      e->loader = std::move(loader);
      e->file = std::move(file);
      entries_[id] = std::move(e);
      order_.push_back(id);
    } else if (Entry* e = entries_[id].get(); e->snap.state == LoadState::Failed || e->snap.state == LoadState::Gone) {
      // Asked again after a failure (files put back, server reachable
      // again), or a source back to exactly the identity of this id: a
      // fresh attempt, not the cached failure.
      reset_locked(e);
      e->loader = std::move(loader);
      if (file) e->file = std::move(file);
    }
  }
  request_load(id);
  return id;
}

void VolumeStore::on_gone(std::function<void(const std::string& id)> callback) {
  // The link first: a loader thread calls the callback holding it, so the
  // callback is not replaced (or cleared) while it runs.
  std::lock_guard link(pool_->store_mutex);
  std::lock_guard lock(mutex_);
  on_gone_ = std::move(callback);
}

// Forgets the entry's load: a running one is cancelled and, as the entry no
// longer waits for its attempt, publishes nothing.
void VolumeStore::drop_job_locked(Entry* e) {
  if (e->job) {
    int none = Job::None;
    e->job->cancel.compare_exchange_strong(none, Job::TimedOut);
  }
  e->job.reset();
  e->running_since.reset();
  e->reserved = 0;
}

// Back to Unloaded, for a fresh load (a load still running is not published).
void VolumeStore::reset_locked(Entry* e) {
  e->snap.state = LoadState::Unloaded;
  e->snap.error.clear();
  e->snap.progress = 0;
  e->snap.stage.clear();
  e->snap.bytes_read = e->snap.bytes_total = 0;
  e->snap.bytes_per_second = 0;
  drop_job_locked(e);
}

// Marks e Gone (its grid released: renders in flight hold their own
// reference); false when it already was.
bool VolumeStore::make_gone_locked(Entry* e, const std::string& reason) {
  if (e->snap.state == LoadState::Gone) return false;
  e->snap.state = LoadState::Gone;
  e->snap.error = reason;
  e->snap.stage = "gone";
  e->snap.progress = 0;
  e->snap.grid.reset();
  e->snap.pipeline.reset();
  e->snap.info.reset();
  e->snap.bytes = 0;
  drop_job_locked(e);
  return true;
}

// Only a Ready volume has data to serve: the others are checked when their
// path is posted again (rehash), so a failed load keeps its error.
std::string VolumeStore::verify(const std::string& id) { return check(id, false); }

std::string VolumeStore::check(const std::string& id, bool rehash) {
  std::shared_ptr<const FileSource> file;
  {
    std::lock_guard lock(mutex_);
    auto it = entries_.find(id);
    if (it == entries_.end()) return "";
    if (it->second->snap.state == LoadState::Gone) return it->second->snap.error;
    if (!rehash && it->second->snap.state != LoadState::Ready) return "";
    file = it->second->file;
  }
  if (!file) return "";
  // Outside the lock: stats (and a folder listing) of the files as named
  // and as the load read them.
  SourceIdentity now = file->named;
  now.add(file->read->files());
  const std::vector<SourceChange> changes = find_changes(now, rehash);
  if (changes.empty()) return "";
  const std::string reason = "the source of volume \"" + id + "\" changed since it was loaded (" +
                             describe_changes(changes, file->root) + "): POST /v1/volumes {\"path\": \"" +
                             file->relative + "\"} again for the new data's id";
  bool went = false;
  std::function<void(const std::string&)> notify;
  std::string error;
  {
    std::lock_guard lock(mutex_);
    Entry* e = entries_.at(id).get();
    went = make_gone_locked(e, reason);
    error = e->snap.error;
    notify = on_gone_;
  }
  if (went && notify) notify(id);
  return error;
}

namespace {
// A ready volume's bytes now: its samples and its pipeline's structures.
void refresh_bytes(VolumeSnapshot* s) {
  if (s->state == LoadState::Ready && s->grid)
    s->bytes = grid_bytes(*s->grid) + (s->pipeline ? s->pipeline->memory_bytes() : 0);
}
}  // namespace

std::vector<VolumeSnapshot> VolumeStore::list() const {
  std::lock_guard lock(mutex_);
  std::vector<VolumeSnapshot> out;
  for (const std::string& id : order_) {
    refresh_bytes(&entries_.at(id)->snap);
    out.push_back(entries_.at(id)->snap);
  }
  return out;
}

bool VolumeStore::find(const std::string& id, VolumeSnapshot* out) const {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(id);
  if (it == entries_.end()) return false;
  it->second->last_used = Clock::now();
  refresh_bytes(&it->second->snap);
  *out = it->second->snap;
  return true;
}

bool VolumeStore::request_load(const std::string& id) {
  auto job = std::make_shared<Job>();
  std::vector<std::string> unloaded;
  std::function<void(const std::string&)> notify;
  {
    std::lock_guard lock(mutex_);
    auto it = entries_.find(id);
    if (stop_ || it == entries_.end() || it->second->snap.state != LoadState::Unloaded) return true;
    if (!make_room_locked(&unloaded)) return false;
    Entry& e = *it->second;
    e.snap.state = LoadState::Loading;
    e.snap.stage = "queued";
    e.last_used = Clock::now();
    job->id = id;
    job->name = e.snap.name;
    job->attempt = ++e.attempt;
    job->loader = e.loader;
    e.job = job;
    notify = on_gone_;
  }
  if (notify)
    for (const std::string& u : unloaded) notify(u);
  {
    std::lock_guard lock(pool_->mutex);
    pool_->pending.push_back(std::move(job));
  }
  pool_->cv.notify_all();
  return true;
}

// Below max_loaded volumes loading or ready: unloads the least recently
// used ready ones (their ids into *unloaded); false when all are loading.
bool VolumeStore::make_room_locked(std::vector<std::string>* unloaded) {
  if (options_.max_loaded <= 0) return true;
  int loaded = 0;
  for (const auto& [key, e] : entries_)
    if (e->snap.state == LoadState::Loading || e->snap.state == LoadState::Ready) ++loaded;
  while (loaded >= options_.max_loaded) {
    Entry* lru = nullptr;
    for (const auto& [key, e] : entries_)
      if (e->snap.state == LoadState::Ready && (!lru || e->last_used < lru->last_used)) lru = e.get();
    if (!lru) return false;
    unload_locked(lru, unloaded);
    --loaded;
  }
  return true;
}

// Back to Unloaded with its loader and identity: asked again, it loads
// again (renders in flight keep their own reference to the grid).
void VolumeStore::unload_locked(Entry* e, std::vector<std::string>* unloaded) {
  e->snap.grid.reset();
  e->snap.pipeline.reset();
  e->snap.info.reset();
  e->snap.bytes = 0;
  reset_locked(e);
  unloaded->push_back(e->snap.id);
}

// Unloads the least recently used ready volumes other than `keep` until
// the ready ones and the loads' reservations fit Options::budget_bytes (or
// no other ready volume is left).
void VolumeStore::fit_budget_locked(const Entry* keep, std::vector<std::string>* unloaded) {
  if (options_.budget_bytes == 0) return;
  std::uint64_t total = reserved_bytes_locked();
  for (const auto& [key, e] : entries_)
    if (e->snap.state == LoadState::Ready) {
      refresh_bytes(&e->snap);
      total += e->snap.bytes;
    }
  while (total > options_.budget_bytes) {
    Entry* lru = nullptr;
    for (const auto& [key, e] : entries_)
      if (e.get() != keep && e->snap.state == LoadState::Ready && (!lru || e->last_used < lru->last_used))
        lru = e.get();
    if (!lru) return;
    total -= lru->snap.bytes;
    unload_locked(lru, unloaded);
  }
}

std::uint64_t VolumeStore::reserved_bytes_locked() const {
  std::uint64_t total = 0;
  for (const auto& [key, e] : entries_)
    if (e->snap.state == LoadState::Loading) total += e->reserved;
  return total;
}

std::uint64_t VolumeStore::reserved_bytes() const {
  std::lock_guard lock(mutex_);
  return reserved_bytes_locked();
}

void VolumeStore::fit_budget(const std::string& id) {
  std::vector<std::string> unloaded;
  std::function<void(const std::string&)> notify;
  {
    std::lock_guard lock(mutex_);
    const auto it = entries_.find(id);
    if (it == entries_.end() || it->second->snap.state != LoadState::Ready) return;
    fit_budget_locked(it->second.get(), &unloaded);
    notify = on_gone_;
  }
  if (notify)
    for (const std::string& u : unloaded) notify(u);
}

bool VolumeStore::wait_loaded(const std::string& id, double seconds) {
  std::unique_lock lock(mutex_);
  auto it = entries_.find(id);
  if (it == entries_.end()) return false;
  const Entry* e = it->second.get();
  return cv_.wait_for(lock, std::chrono::duration<double>(seconds), [e] {
    return e->snap.state == LoadState::Ready || e->snap.state == LoadState::Failed ||
           e->snap.state == LoadState::Gone;
  });
}

}  // namespace isocast::server
