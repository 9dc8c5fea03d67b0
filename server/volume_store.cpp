#include "server/volume_store.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "io/load.h"
#include "io/load_identity.h"
#include "io/progress.h"
#include "render/scene.h"
#include "samples/phantoms.h"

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
};

struct VolumeStore::Entry {
  VolumeSnapshot snap;
  std::function<Volume(Progress*)> loader;  // null for phantoms
  std::shared_ptr<const FileSource> file;   // null for phantoms and remote sources
  std::uint64_t generation = 0;             // a load publishes only into its own generation
  std::string remote_state;                 // remote sources: what the source said when named
};

namespace {

// Forwards loader progress into the entry; aborts the load when stopping.
class EntryProgress : public Progress {
 public:
  EntryProgress(std::mutex* m, VolumeSnapshot* snap, const std::atomic<bool>* stop)
      : mutex_(m), snap_(snap), stop_(stop) {}
  void update(double fraction, std::string_view stage) override {
    if (stop_->load()) throw std::runtime_error("the server is stopping");
    std::lock_guard lock(*mutex_);
    if (snap_->state == LoadState::Gone) return;
    snap_->progress = std::clamp(fraction, 0.0, 1.0);
    snap_->stage = std::string(stage);
  }

 private:
  std::mutex* mutex_;
  VolumeSnapshot* snap_;
  const std::atomic<bool>* stop_;
};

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
  info.sample_type = to_string(v.type());
  info.warnings = v.warnings;
  info.histogram = histogram(grid, 128);
  info.default_iso = default_iso(grid);
  if (v.window) {
    info.has_window = true;
    info.window_center = v.window->center;
    info.window_width = v.window->width;
  }
  return info;
}

}  // namespace

Histogram histogram(const Grid& grid, int bins) {
  Histogram h;
  h.bins.assign(std::max(bins, 1), 0);
  if (grid.v.empty()) return h;
  h.min = grid.min_value();
  h.max = grid.max_value();
  const double width = h.max > h.min ? (static_cast<double>(h.max) - h.min) / h.bins.size() : 1.0;
  const auto last = static_cast<std::int64_t>(h.bins.size()) - 1;
  for (float x : grid.v) {
    const auto b = static_cast<std::int64_t>((x - h.min) / width);
    ++h.bins[std::clamp<std::int64_t>(b, 0, last)];
  }
  return h;
}

VolumeStore::VolumeStore() : loader_([this] { loader_loop(); }) {}

VolumeStore::~VolumeStore() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  loader_.join();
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

std::string VolumeStore::add_file(const std::filesystem::path& resolved, const std::string& relative) {
  // The data folder's absolute path, which clients never see: errors name
  // files relative to it.
  const std::string full = resolved.string();
  std::string root;
  if (full.size() > relative.size() && full.compare(full.size() - relative.size(), relative.size(), relative) == 0)
    root = full.substr(0, full.size() - relative.size());
  // The last volume of this path keeps its id while what it read is
  // unchanged (headers hashed again, not only a stat); the files it read
  // are stamped into the new identity otherwise (a NIfTI .img, an NRRD
  // data file).
  std::string previous;
  std::shared_ptr<const FileSource> before;
  {
    std::lock_guard lock(mutex_);
    if (auto it = latest_.find("file\n" + relative); it != latest_.end()) {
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
  file->root = root;
  file->relative = relative;
  const std::string id = file_id(relative, file->named.digest());
  std::shared_ptr<ReadLog> log = file->read;
  return add_entry(id, relative, "file", [resolved, root, log](Progress* progress) {
    LoadOptions options;
    options.progress = progress;
    options.read_log = log.get();
    try {
      return load_volume(resolved, options);
    } catch (const std::exception& e) {
      std::string message = e.what();
      if (root.size() > 1)
        for (std::size_t at = message.find(root); at != std::string::npos; at = message.find(root, at))
          message.erase(at, root.size());
      throw std::runtime_error(message);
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
    if (file) latest_["file\n" + file->relative] = id;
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
  std::lock_guard lock(mutex_);
  on_gone_ = std::move(callback);
}

// Back to Unloaded, for a fresh load (a load still running is not published).
void VolumeStore::reset_locked(Entry* e) {
  e->snap.state = LoadState::Unloaded;
  e->snap.error.clear();
  e->snap.progress = 0;
  e->snap.stage.clear();
  ++e->generation;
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
  e->snap.info.reset();
  ++e->generation;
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

std::vector<VolumeSnapshot> VolumeStore::list() const {
  std::lock_guard lock(mutex_);
  std::vector<VolumeSnapshot> out;
  for (const std::string& id : order_) out.push_back(entries_.at(id)->snap);
  return out;
}

bool VolumeStore::find(const std::string& id, VolumeSnapshot* out) const {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(id);
  if (it == entries_.end()) return false;
  *out = it->second->snap;
  return true;
}

void VolumeStore::request_load(const std::string& id) {
  {
    std::lock_guard lock(mutex_);
    auto it = entries_.find(id);
    if (it == entries_.end() || it->second->snap.state != LoadState::Unloaded) return;
    it->second->snap.state = LoadState::Loading;
    it->second->snap.stage = "queued";
    queue_.push_back(id);
  }
  cv_.notify_all();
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

void VolumeStore::loader_loop() {
  for (;;) {
    Entry* e = nullptr;
    {
      std::unique_lock lock(mutex_);
      cv_.wait(lock, [this] { return stop_ || !queue_.empty(); });
      if (stop_) return;
      e = entries_.at(queue_.front()).get();
      queue_.pop_front();
    }
    load(e);
    cv_.notify_all();
  }
}

// Loads one volume (outside the lock: entries are never removed) and
// publishes its grid and description.
void VolumeStore::load(Entry* e) {
  std::uint64_t generation = 0;
  {
    std::lock_guard lock(mutex_);
    generation = e->generation;
  }
  EntryProgress progress(&mutex_, &e->snap, &stop_);
  try {
    progress.update(0, "loading");
    Volume v = e->loader ? e->loader(&progress) : make_phantom(e->snap.name);
    progress.update(1, "preparing");
    auto grid = std::make_shared<const Grid>(Grid::from_volume(v));
    auto info = std::make_shared<const VolumeInfo>(describe_volume(v, *grid));
    std::lock_guard lock(mutex_);
    if (e->generation != generation) return;  // gone (source changed) or asked again meanwhile
    e->snap.grid = std::move(grid);
    e->snap.info = std::move(info);
    e->snap.state = LoadState::Ready;
    e->snap.progress = 1;
    e->snap.stage = "ready";
  } catch (const std::exception& ex) {
    std::lock_guard lock(mutex_);
    if (e->generation != generation) return;
    e->snap.state = LoadState::Failed;
    // Bounded: a series of many broken files can make a long message.
    constexpr std::size_t kMaxError = 2000;
    std::string error = ex.what();
    if (error.size() > kMaxError)
      error = error.substr(0, kMaxError) + "... (" + std::to_string(error.size() - kMaxError) + " more characters)";
    e->snap.error = std::move(error);
    e->snap.stage = "failed";
  }
}

}  // namespace isocast::server
