#include "tests/hostile_dicom/alloc_meter.h"

#include <atomic>
#include <cstdlib>
#include <new>

namespace {

std::atomic<std::size_t> g_live{0}, g_peak{0}, g_largest{0}, g_base{0};
// Each block carries its size in a header of one max_align_t.
constexpr std::size_t kHeader = alignof(std::max_align_t);

void raise_to(std::atomic<std::size_t>& a, std::size_t v) {
  for (std::size_t old = a.load(); v > old && !a.compare_exchange_weak(old, v);) {
  }
}

void* allocate(std::size_t n) noexcept {
  raise_to(g_largest, n);
  if (n > static_cast<std::size_t>(-1) - kHeader) return nullptr;
  auto* p = static_cast<unsigned char*>(std::malloc(n + kHeader));
  if (!p) return nullptr;
  *reinterpret_cast<std::size_t*>(p) = n;
  raise_to(g_peak, g_live += n);
  return p + kHeader;
}

void release(void* q) noexcept {
  if (!q) return;
  auto* p = static_cast<unsigned char*>(q) - kHeader;
  g_live -= *reinterpret_cast<std::size_t*>(p);
  std::free(p);
}

void* allocate_or_throw(std::size_t n) {
  if (void* p = allocate(n)) return p;
  throw std::bad_alloc();
}

}  // namespace

void* operator new(std::size_t n) { return allocate_or_throw(n); }
void* operator new[](std::size_t n) { return allocate_or_throw(n); }
void* operator new(std::size_t n, const std::nothrow_t&) noexcept { return allocate(n); }
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept { return allocate(n); }
void operator delete(void* p) noexcept { release(p); }
void operator delete[](void* p) noexcept { release(p); }
void operator delete(void* p, std::size_t) noexcept { release(p); }
void operator delete[](void* p, std::size_t) noexcept { release(p); }
void operator delete(void* p, const std::nothrow_t&) noexcept { release(p); }
void operator delete[](void* p, const std::nothrow_t&) noexcept { release(p); }

namespace isocast::testing::alloc_meter {

void reset() {
  g_base = g_live.load();
  g_peak = g_base.load();
  g_largest = 0;
}
std::size_t peak_bytes() { return g_peak.load() - g_base.load(); }
std::size_t largest_request() { return g_largest.load(); }

}  // namespace isocast::testing::alloc_meter
