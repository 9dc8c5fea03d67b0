// Progress reporting for long scans and loads. Library code takes a
// Progress* that may be null; the CLI passes a terminal bar.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

namespace isocast {

class Progress {
 public:
  virtual ~Progress() = default;
  // fraction in [0, 1]; stage is a short label ("reading slices").
  virtual void update(double fraction, std::string_view stage) = 0;
  // `done` of `total` bytes of the stage read (or decoded) so far, for a
  // rate: by default the fraction done/total of update().
  virtual void update_bytes(std::uint64_t done, std::uint64_t total, std::string_view stage) {
    update(total ? static_cast<double>(done) / static_cast<double>(total) : 0.0, stage);
  }
  virtual void done() {}
  // The load knows, from its headers, how many bytes its volume's samples
  // will take (the final buffer: dims x bytes per sample of the type the
  // headers give; a DICOM series whose values overflow int16 ends float32,
  // twice that) and is about to allocate them. Called once per load, before
  // that allocation; a budgeted store (server/volume_store.h) makes room
  // first. May throw to abort the load (a cancelled one). Default: nothing.
  virtual void reserve(std::uint64_t bytes) { (void)bytes; }
};

inline void report(Progress* p, double fraction, std::string_view stage) {
  if (p) p->update(fraction, stage);
}
inline void report_reserve(Progress* p, std::uint64_t bytes) {
  if (p) p->reserve(bytes);
}
inline void report_bytes(Progress* p, std::uint64_t done, std::uint64_t total, std::string_view stage) {
  if (p) p->update_bytes(done, total, stage);
}

// Bytes per second of a stage: from its first report to the latest.
class ByteRate {
 public:
  // Returns the rate so far (0 until some time has passed); a new stage
  // (or done going back) restarts the clock.
  double add(std::uint64_t done, std::string_view stage);

 private:
  std::int64_t start_ns_ = 0;
  std::uint64_t first_ = 0, last_ = 0;
  std::string stage_;
  bool started_ = false;
};

// A bar on stderr when stderr is a terminal (with MB/s for stages that
// report bytes); otherwise reports nothing.
std::unique_ptr<Progress> make_terminal_progress();

}  // namespace isocast
