#include "core/progress.h"

#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>

namespace isocast {
namespace {

class TerminalBar final : public Progress {
 public:
  void update_bytes(std::uint64_t done, std::uint64_t total, std::string_view stage) override {
    const double rate = rate_.add(done, stage);
    std::string label(stage);
    if (rate > 0) label += " " + std::to_string(static_cast<long long>(rate / 1e6)) + " MB/s";
    update(total ? static_cast<double>(done) / static_cast<double>(total) : 0.0, label);
  }
  void update(double fraction, std::string_view stage) override {
    const auto now = std::chrono::steady_clock::now();
    const int pct = static_cast<int>(fraction * 100.0 + 0.5);
    if (pct == last_pct_ && stage == last_stage_) return;
    if (pct != 100 && now - last_ < std::chrono::milliseconds(50) && stage == last_stage_) return;
    last_ = now;
    last_pct_ = pct;
    last_stage_ = std::string(stage);
    const int width = 30;
    const int filled = pct * width / 100;
    std::fprintf(stderr, "\r%-36.36s [%.*s%*s] %3d%%", last_stage_.c_str(), filled,
                 "##############################", width - filled, "", pct);
    std::fflush(stderr);
    shown_ = true;
  }
  void done() override {
    if (shown_) std::fprintf(stderr, "\r%*s\r", 76, "");
    shown_ = false;
  }
  ~TerminalBar() override { done(); }

 private:
  std::chrono::steady_clock::time_point last_{};
  int last_pct_ = -1;
  std::string last_stage_;
  bool shown_ = false;
  ByteRate rate_;
};

class Silent final : public Progress {
 public:
  void update(double, std::string_view) override {}
};

}  // namespace

double ByteRate::add(std::uint64_t done, std::string_view stage) {
  const std::int64_t now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                               std::chrono::steady_clock::now().time_since_epoch()).count();
  if (!started_ || stage != stage_ || done < last_) {
    started_ = true;
    stage_ = stage;
    start_ns_ = now;
    first_ = done;
  }
  last_ = done;
  const double seconds = static_cast<double>(now - start_ns_) * 1e-9;
  return seconds > 1e-3 ? static_cast<double>(done - first_) / seconds : 0.0;
}

std::unique_ptr<Progress> make_terminal_progress() {
  if (isatty(STDERR_FILENO)) return std::make_unique<TerminalBar>();
  return std::make_unique<Silent>();
}

}  // namespace isocast
