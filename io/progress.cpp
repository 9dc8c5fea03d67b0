#include "io/progress.h"

#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>

namespace isocast {
namespace {

class TerminalBar final : public Progress {
 public:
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
    std::fprintf(stderr, "\r%-24.24s [%.*s%*s] %3d%%", last_stage_.c_str(), filled,
                 "##############################", width - filled, "", pct);
    std::fflush(stderr);
    shown_ = true;
  }
  void done() override {
    if (shown_) std::fprintf(stderr, "\r%*s\r", 64, "");
    shown_ = false;
  }
  ~TerminalBar() override { done(); }

 private:
  std::chrono::steady_clock::time_point last_{};
  int last_pct_ = -1;
  std::string last_stage_;
  bool shown_ = false;
};

class Silent final : public Progress {
 public:
  void update(double, std::string_view) override {}
};

}  // namespace

std::unique_ptr<Progress> make_terminal_progress() {
  if (isatty(STDERR_FILENO)) return std::make_unique<TerminalBar>();
  return std::make_unique<Silent>();
}

}  // namespace isocast
