// Progress reporting for long scans and loads. Library code takes a
// Progress* that may be null; the CLI passes a terminal bar.
#pragma once

#include <memory>
#include <string_view>

namespace isocast {

class Progress {
 public:
  virtual ~Progress() = default;
  // fraction in [0, 1]; stage is a short label ("reading slices").
  virtual void update(double fraction, std::string_view stage) = 0;
  virtual void done() {}
};

inline void report(Progress* p, double fraction, std::string_view stage) {
  if (p) p->update(fraction, stage);
}

// A bar on stderr when stderr is a terminal; otherwise reports nothing.
std::unique_ptr<Progress> make_terminal_progress();

}  // namespace isocast
