// The instruction set the hot kernels use, chosen at run time: the default
// build targets baseline x86-64 (SSE2) so it runs on any x86-64 CPU, and a
// kernel with an AVX2 version (compiled with a function-level target, not
// -march) takes it only where the CPU has AVX2. Every version of a kernel
// gives the same bits (tested against each other), so the level changes
// speed only.
#pragma once

#include <optional>
#include <string_view>

namespace isocast::simd {

enum class Level { Sse2 = 0, Avx2 = 1 };

// What this CPU runs (cpuid; Sse2 on other architectures too, where the
// baseline kernels are portable C++).
Level detected();
// The level kernels use: detected(), capped by the environment variable
// ISOCAST_SIMD ("sse2" or "avx2"; read once; any other value is ignored
// with a warning on stderr), or by a ScopedCap.
Level active();
std::string_view name(Level level);
std::optional<Level> parse(std::string_view text);

// Caps active() for the object's lifetime (tests and benchmarks compare
// the paths); process-wide, not for concurrent use with another cap.
class ScopedCap {
 public:
  explicit ScopedCap(Level cap);
  ~ScopedCap();
  ScopedCap(const ScopedCap&) = delete;
  ScopedCap& operator=(const ScopedCap&) = delete;

 private:
  int previous_;
};

}  // namespace isocast::simd
