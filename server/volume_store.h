// The volumes the service knows: built-in phantoms and files from the data
// folder, each loaded on a background thread into a render Grid, with its
// load status, progress, geometry and value histogram.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "io/geometry.h"
#include "io/progress.h"
#include "io/volume.h"
#include "render/grid.h"

namespace isocast::server {

enum class LoadState { Unloaded, Loading, Ready, Failed };
const char* to_string(LoadState s);

struct Histogram {
  float min = 0, max = 0;
  std::vector<std::int64_t> bins;  // equal-width bins over [min, max]
};

// What GET /v1/volumes/{id} reports, filled once loading has finished.
struct VolumeInfo {
  std::array<std::int64_t, 3> dims{0, 0, 0};
  Vec3 spacing;
  Mat4 affine = Mat4::identity();
  std::string modality, description, sample_type;
  std::vector<std::string> warnings;
  Histogram histogram;
  float default_iso = 0;
  bool has_window = false;
  double window_center = 0, window_width = 1;
};

struct VolumeSnapshot {
  std::string id, name, source;  // source: "phantom", "file" or "orthanc"
  LoadState state = LoadState::Unloaded;
  double progress = 0;
  std::string stage, error;
  std::shared_ptr<const Grid> grid;  // set when Ready
  std::shared_ptr<const VolumeInfo> info;
};

class VolumeStore {
 public:
  VolumeStore();
  ~VolumeStore();  // stops the loader (an interrupted load ends as Failed)
  VolumeStore(const VolumeStore&) = delete;
  VolumeStore& operator=(const VolumeStore&) = delete;

  // Registers a built-in phantom (loaded on first use) under its name.
  void add_phantom(const std::string& name);
  // Registers a confined file or folder under an id derived from its path
  // relative to the data folder, queues its load and returns the id (the
  // same id again for the same path).
  std::string add_file(const std::filesystem::path& resolved, const std::string& relative);
  // Registers a volume made by `loader` (run on the loader thread) under
  // `id`, queues its load and returns the id.
  std::string add_source(const std::string& id, const std::string& name, const std::string& source,
                         std::function<Volume(Progress*)> loader);

  std::vector<VolumeSnapshot> list() const;
  bool find(const std::string& id, VolumeSnapshot* out) const;
  // Queues the load of an Unloaded volume (no-op otherwise).
  void request_load(const std::string& id);
  // Waits until the volume is Ready or Failed, at most `seconds`.
  bool wait_loaded(const std::string& id, double seconds);

 private:
  struct Entry;
  void loader_loop();
  void load(Entry* e);

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::map<std::string, std::unique_ptr<Entry>> entries_;
  std::vector<std::string> order_;
  std::deque<std::string> queue_;
  std::atomic<bool> stop_{false};
  std::thread loader_;
};

// The value histogram of a grid (bins equal-width over [min, max]).
Histogram histogram(const Grid& grid, int bins);

}  // namespace isocast::server
