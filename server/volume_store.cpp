#include "server/volume_store.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "io/load.h"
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
  }
  return "unknown";
}

struct VolumeStore::Entry {
  VolumeSnapshot snap;
  std::function<Volume(Progress*)> loader;  // null for phantoms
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
    snap_->progress = std::clamp(fraction, 0.0, 1.0);
    snap_->stage = std::string(stage);
  }

 private:
  std::mutex* mutex_;
  VolumeSnapshot* snap_;
  const std::atomic<bool>* stop_;
};

// A short, URL-safe id for a relative path: its slug plus a hash.
std::string file_id(const std::string& relative) {
  std::string slug;
  for (char c : relative) {
    const bool ok = std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' || c == '.';
    slug += ok ? c : '-';
  }
  if (slug.size() > 40) slug = slug.substr(slug.size() - 40);
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : relative) h = (h ^ c) * 1099511628211ull;
  char buf[9];
  std::snprintf(buf, sizeof buf, "%08llx", static_cast<unsigned long long>(h & 0xffffffffull));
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
  return add_source(file_id(relative), relative, "file", [resolved, root](Progress* progress) {
    LoadOptions options;
    options.progress = progress;
    try {
      return load_volume(resolved, options);
    } catch (const std::exception& e) {
      std::string message = e.what();
      if (root.size() > 1)
        for (std::size_t at = message.find(root); at != std::string::npos; at = message.find(root, at))
          message.erase(at, root.size());
      throw std::runtime_error(message);
    }
  });
}

std::string VolumeStore::add_source(const std::string& id, const std::string& name,
                                    const std::string& source, std::function<Volume(Progress*)> loader) {
  {
    std::lock_guard lock(mutex_);
    if (!entries_.count(id)) {
      auto e = std::make_unique<Entry>();
      e->snap.id = id;
      e->snap.name = name;
      e->snap.source = source;
      e->loader = std::move(loader);
      entries_[id] = std::move(e);
      order_.push_back(id);
    } else if (Entry* e = entries_[id].get(); e->snap.state == LoadState::Failed) {
      // Asked again after a failure (files put back, server reachable
      // again): a fresh attempt, not the cached failure.
      e->snap.state = LoadState::Unloaded;
      e->snap.error.clear();
      e->snap.progress = 0;
      e->snap.stage.clear();
      e->loader = std::move(loader);
    }
  }
  request_load(id);
  return id;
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
    return e->snap.state == LoadState::Ready || e->snap.state == LoadState::Failed;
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
  EntryProgress progress(&mutex_, &e->snap, &stop_);
  try {
    progress.update(0, "loading");
    Volume v = e->loader ? e->loader(&progress) : make_phantom(e->snap.name);
    progress.update(1, "preparing");
    auto grid = std::make_shared<const Grid>(Grid::from_volume(v));
    auto info = std::make_shared<const VolumeInfo>(describe_volume(v, *grid));
    std::lock_guard lock(mutex_);
    e->snap.grid = std::move(grid);
    e->snap.info = std::move(info);
    e->snap.state = LoadState::Ready;
    e->snap.progress = 1;
    e->snap.stage = "ready";
  } catch (const std::exception& ex) {
    std::lock_guard lock(mutex_);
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
