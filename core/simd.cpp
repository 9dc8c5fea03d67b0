#include "core/simd.h"

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>

namespace isocast::simd {
namespace {

constexpr int kNoCap = 1 << 30;
std::atomic<int> g_cap{kNoCap};

Level from_environment() {
  Level level = detected();
  if (const char* env = std::getenv("ISOCAST_SIMD")) {
    if (const std::optional<Level> cap = parse(env)) level = std::min(level, *cap);
    else std::fprintf(stderr, "isocast: ISOCAST_SIMD=%s ignored (sse2 or avx2)\n", env);
  }
  return level;
}

}  // namespace

Level detected() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  static const Level level = __builtin_cpu_supports("avx2") ? Level::Avx2 : Level::Sse2;
  return level;
#else
  return Level::Sse2;
#endif
}

Level active() {
  static const Level level = from_environment();
  return static_cast<Level>(std::min(static_cast<int>(level), g_cap.load(std::memory_order_relaxed)));
}

std::string_view name(Level level) { return level == Level::Avx2 ? "avx2" : "sse2"; }

std::optional<Level> parse(std::string_view text) {
  if (text == "sse2") return Level::Sse2;
  if (text == "avx2") return Level::Avx2;
  return std::nullopt;
}

ScopedCap::ScopedCap(Level cap) : previous_(g_cap.exchange(static_cast<int>(cap))) {}
ScopedCap::~ScopedCap() { g_cap.store(previous_); }

}  // namespace isocast::simd
