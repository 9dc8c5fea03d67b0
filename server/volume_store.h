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
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "io/file_access.h"
#include "core/geometry.h"
#include "core/progress.h"
#include "core/volume.h"
#include "render/grid.h"
#include "render/pipeline.h"

namespace isocast::server {

// Gone: the source changed since this id was given (its files, or the
// remote series); the id answers 410 and a new POST gets a new id.
enum class LoadState { Unloaded, Loading, Ready, Failed, Gone };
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
  std::optional<std::string> series_uid;  // DICOM SeriesInstanceUID
  std::optional<std::string> study_uid;   // DICOM StudyInstanceUID
  std::optional<long> series_number;      // DICOM SeriesNumber
  bool invert_display = false;            // MONOCHROME1: display inverted
};

struct VolumeSnapshot {
  std::string id, name, source;  // source: "phantom", "file" or "orthanc"
  LoadState state = LoadState::Unloaded;
  double progress = 0;
  std::string stage, error;          // error: also why a Gone volume went
  std::shared_ptr<const Grid> grid;  // set when Ready
  // Set when Ready: the one pipeline (render/pipeline.h) of its grid, whose
  // prepared fields and range trees every render of the volume shares. A
  // render holds it (shared ownership): unloading does not free it under one.
  std::shared_ptr<Pipeline> pipeline;
  std::shared_ptr<const VolumeInfo> info;
  // Memory while Ready: its samples (grid_bytes) and what its pipeline has
  // prepared (Pipeline::memory_bytes), as of the snapshot.
  std::uint64_t bytes = 0;
  // While Loading, for stages that report bytes: read so far, of, and the rate.
  std::uint64_t bytes_read = 0, bytes_total = 0;
  double bytes_per_second = 0;
};

// Which volume of a file or folder to load (POST /v1/volumes "series",
// "volume_index", "allow_nonuniform"; io/load.h LoadOptions). Part of the
// volume's id: each choice of the same path is its own volume.
struct LoadChoice {
  std::optional<std::string> series_uid;
  int volume_index = 0;
  bool allow_nonuniform = false;
  std::string key() const;  // "" for the default choice
};

class VolumeStore {
 public:
  struct Options {
    int workers = 2;          // loads at once (load_workers)
    double timeout_s = 300;   // a load running longer ends Failed (load_timeout_s)
    double stop_grace_s = 2;  // the destructor waits this long for running loads
    // At most this many volumes loading or loaded at once (max_volumes; 0:
    // no cap). A load past it first unloads the least recently used ready
    // volume (reloaded on demand); when every one is still loading, the
    // load is refused (request_load false, the volume stays unloaded).
    int max_loaded = 0;
    // The byte budget of the ready volumes and the loads in flight
    // (volume_cache_mb; 0: none). A loader that knows its samples' size
    // before allocating them (Progress::reserve: NIfTI, NRRD and DICOM from
    // their headers) reserves it first: the least recently used ready
    // volumes are unloaded (reloaded on demand) until the ready bytes plus
    // every reservation fit. The reservation becomes the grid's bytes when
    // the load finishes, and is dropped when it fails, is cancelled or times
    // out. When a load finishes past the budget (a loader that reserved
    // nothing, or more than it reserved) the least recently used other
    // ready volumes are unloaded likewise. A render that holds an unloaded
    // volume's grid keeps it (shared ownership): the memory is freed when
    // the last holder lets go. A single volume larger than the budget still
    // loads, after every other ready volume is unloaded.
    std::uint64_t budget_bytes = 0;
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
  // Registers a confined file or folder, queues its load and returns its
  // id: derived from its path relative to the data folder and the identity
  // of its files (io/load_identity.h). The load opens files only inside
  // Options::root (when set), and its errors name files relative to it.
  // The same id again while the files
  // the last load of this path read are unchanged; when they changed, that
  // volume is Gone and the path gets a new id.
  std::string add_file(const std::filesystem::path& resolved, const std::string& relative,
                       const LoadChoice& choice = {});
  // Registers a volume made by `loader` (run on a loader thread) under
  // `id`, queues its load and returns the id. `key` (when not empty) names
  // a remote series and `state` what its source said of it (instances,
  // LastUpdate, ETag; the id derives from it): a new id for the same key
  // makes the key's previous id Gone, naming both states. An empty state
  // (the source could not be asked) keeps the key's latest id, if any.
  std::string add_source(const std::string& id, const std::string& name, const std::string& source,
                         std::function<Volume(Progress*)> loader, const std::string& key = "",
                         const std::string& state = "");

  // Checks a Ready file or folder volume's source against what was stamped
  // when it was named and when its load read it (a stat of each file, a
  // re-listing of a folder): "" when unchanged (and for phantoms, remote
  // sources and volumes not Ready: they serve no data, and a failed load
  // keeps its error until its path is posted again), else why it is gone;
  // the volume is then Gone (its grid released). A Gone volume answers its
  // reason again.
  std::string verify(const std::string& id);
  // Called (outside the store's lock) with the id of each volume that goes
  // Gone, or is unloaded for max_loaded or the byte budget, so that what
  // was cached for it can be dropped. Setting it waits for a call in
  // progress on a loader thread; on_gone({}) before what the callback
  // touches is destroyed.
  void on_gone(std::function<void(const std::string& id)> callback);

  std::vector<VolumeSnapshot> list() const;
  std::uint64_t budget_bytes() const { return options_.budget_bytes; }
  // What the loads in flight reserved for their samples (Options::budget_bytes).
  std::uint64_t reserved_bytes() const;
  // Also marks the volume used now (max_loaded unloads the least recent).
  bool find(const std::string& id, VolumeSnapshot* out) const;
  // Queues the load of an Unloaded volume (no-op otherwise, true). False
  // when max_loaded volumes are all still loading: nothing is queued.
  bool request_load(const std::string& id);
  // Waits until the volume is Ready or Failed, at most `seconds`.
  bool wait_loaded(const std::string& id, double seconds);
  // Applies the byte budget again after `id`'s pipeline prepared more
  // (its bytes grew): the least recently used other ready volumes are
  // unloaded until the rest (and the reservations) fit, as when a load finishes.
  void fit_budget(const std::string& id);

 private:
  struct Entry;
  struct FileSource;
  std::string add_entry(const std::string& id, const std::string& name, const std::string& source,
                        std::function<Volume(Progress*)> loader, std::shared_ptr<const FileSource> file);
  std::string check(const std::string& id, bool rehash);
  bool make_gone_locked(Entry* e, const std::string& reason);
  void reset_locked(Entry* e);
  void drop_job_locked(Entry* e);
  bool make_room_locked(std::vector<std::string>* unloaded);
  void fit_budget_locked(const Entry* keep, std::vector<std::string>* unloaded);
  std::uint64_t reserved_bytes_locked() const;
  void unload_locked(Entry* e, std::vector<std::string>* unloaded);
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
  std::map<std::string, std::string> latest_;  // path relative to the data folder, or a source key -> id
  std::function<void(const std::string&)> on_gone_;
  std::atomic<bool> stop_{false};
  std::shared_ptr<Pool> pool_;                     // shared with the loader threads
  std::vector<std::shared_ptr<Worker>> workers_;   // the pool's threads (abandoned ones detached)
  std::thread watchdog_;                           // deadlines; last: started after the rest
};

// What a grid's samples occupy.
std::uint64_t grid_bytes(const Grid& grid);
// The default volume budget: half the machine's physical memory.
std::uint64_t default_volume_budget();

// The value histogram of a grid (bins equal-width over [min, max]).
Histogram histogram(const Grid& grid, int bins);

}  // namespace isocast::server
