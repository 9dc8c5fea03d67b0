// The volumes the service knows: built-in phantoms and files from the data
// folder, each loaded on a small pool of loader threads into a render Grid,
// with its load status, progress, geometry and value histogram.
//
// A load that runs past its deadline ends Failed; its thread is abandoned
// (told to stop, and left to end on its own when it is stuck in the
// kernel) and replaced, so the pool keeps serving. Loader threads share
// only reference-counted state with the store, so the store (and the
// process) can stop without waiting for a stuck load.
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

#include "io/file_access.h"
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
  struct Options {
    int workers = 2;          // loads at once (load_workers)
    double timeout_s = 300;   // a load running longer ends Failed (load_timeout_s)
    double stop_grace_s = 2;  // the destructor waits this long for running loads
    // add_file: every file a load opens must resolve inside this folder.
    std::shared_ptr<const InputRoot> root;
  };
  VolumeStore();
  explicit VolumeStore(Options options);
  // Stops the loaders: running loads are told to stop (and end Failed);
  // those that do not end within stop_grace_s are left behind, detached.
  ~VolumeStore();
  VolumeStore(const VolumeStore&) = delete;
  VolumeStore& operator=(const VolumeStore&) = delete;

  // Registers a built-in phantom (loaded on first use) under its name.
  void add_phantom(const std::string& name);
  // Registers a confined file or folder under an id derived from its path
  // relative to the data folder, queues its load and returns the id (the
  // same id again for the same path). The load opens files only inside
  // Options::root (when set), and its errors name files relative to it.
  std::string add_file(const std::filesystem::path& resolved, const std::string& relative);
  // Registers a volume made by `loader` (run on a loader thread) under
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
  struct Job;
  struct Pool;
  struct Worker;
  class JobProgress;
  static void worker_main(std::shared_ptr<Pool> pool, std::shared_ptr<Worker> self);
  static void run_job(Pool& pool, const std::shared_ptr<Job>& job);
  void start_worker();  // with mutex_ held
  void watchdog_loop();

  Options options_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::map<std::string, std::unique_ptr<Entry>> entries_;
  std::vector<std::string> order_;
  std::atomic<bool> stop_{false};
  std::shared_ptr<Pool> pool_;                     // shared with the loader threads
  std::vector<std::shared_ptr<Worker>> workers_;   // the pool's threads (abandoned ones detached)
  std::thread watchdog_;                           // deadlines; last: started after the rest
};

// The value histogram of a grid (bins equal-width over [min, max]).
Histogram histogram(const Grid& grid, int bins);

}  // namespace isocast::server
