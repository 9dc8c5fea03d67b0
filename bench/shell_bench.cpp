// Shell build time (Bosma 2000, ch. 8.1) on the 256x256x113 "head" phantom,
// against one plain pass over the samples (min/max: the memory-bandwidth
// floor, vectorised), serial and TBB-parallel, as ratios of wall time and
// of process CPU time (the machine is shared: CPU time is the steadier).
// Also the cost of one Field evaluation.
#include <benchmark/benchmark.h>
#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <memory>
#include <random>
#include <utility>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "render/field.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/shell.h"
#include "samples/phantoms.h"

namespace isocast {
namespace {

const Grid& head() {
  static const Grid g = [] {
    PhantomOptions o;
    o.noise_sigma = 20;  // CT-like noise, so the shell is not artificially thin
    return Grid::from_volume(make_phantom("head", o));
  }();
  return g;
}

// Min/max of v[begin, end) in the grid's sample type, float four lanes at
// a time (SSE2 where available), so the floor is set by memory rather than
// by a scalar dependency chain.
std::pair<float, float> minmax_range(const float* v, std::size_t begin, std::size_t end) {
  float lo = v[begin], hi = v[begin];
  std::size_t n = begin;
#if defined(__SSE2__)
  __m128 l = _mm_set1_ps(lo), h = l;
  for (; n + 4 <= end; n += 4) {
    const __m128 x = _mm_loadu_ps(v + n);
    l = _mm_min_ps(l, x);
    h = _mm_max_ps(h, x);
  }
  float ls[4], hs[4];
  _mm_storeu_ps(ls, l);
  _mm_storeu_ps(hs, h);
  for (int c = 0; c < 4; ++c) {
    lo = std::min(lo, ls[c]);
    hi = std::max(hi, hs[c]);
  }
#endif
  for (; n < end; ++n) {
    lo = std::min(lo, v[n]);
    hi = std::max(hi, v[n]);
  }
  return {lo, hi};
}

// int16: a plain loop, which the compiler vectorises (integer min/max,
// unlike float's, has no NaN order to keep).
std::pair<float, float> minmax_range(const std::int16_t* v, std::size_t begin, std::size_t end) {
  std::int16_t lo = v[begin], hi = v[begin];
  for (std::size_t n = begin; n < end; ++n) {
    lo = std::min(lo, v[n]);
    hi = std::max(hi, v[n]);
  }
  return {lo, hi};
}

std::pair<float, float> minmax_serial(const Grid& g) {
  return g.visit([&](const auto* v) { return minmax_range(v, 0, static_cast<std::size_t>(g.size())); });
}

std::pair<float, float> minmax_parallel(const Grid& g) {
  using P = std::pair<float, float>;
  return g.visit([&](const auto* v) {
    const float first = v[0];
    return tbb::parallel_reduce(
        tbb::blocked_range<std::size_t>(0, static_cast<std::size_t>(g.size()), 1 << 16), P{first, first},
        [&](const tbb::blocked_range<std::size_t>& r, P p) {
          const P q = minmax_range(v, r.begin(), r.end());
          return P{std::min(p.first, q.first), std::max(p.second, q.second)};
        },
        [](P a, P b) { return P{std::min(a.first, b.first), std::max(a.second, b.second)}; });
  });
}

// CPU time of the whole process (every thread), in ms: on a shared,
// loaded machine a steadier measure of work than wall time.
double process_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

struct Timing {
  double wall_ms, cpu_ms;
};

// Medians of repeated wall and process-CPU timings.
template <class F>
Timing median_timing(F&& f, int runs = 21) {
  std::vector<double> wall, cpu;
  for (int r = 0; r < runs; ++r) {
    const auto start = std::chrono::steady_clock::now();
    const double c0 = process_cpu_ms();
    f();
    cpu.push_back(process_cpu_ms() - c0);
    wall.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  }
  std::nth_element(wall.begin(), wall.begin() + runs / 2, wall.end());
  std::nth_element(cpu.begin(), cpu.begin() + runs / 2, cpu.end());
  return {wall[runs / 2], cpu[runs / 2]};
}

const Timing& floor_serial() {
  static const Timing t = median_timing([] { benchmark::DoNotOptimize(minmax_serial(head())); });
  return t;
}

const Timing& floor_parallel() {
  static const Timing t = median_timing([] { benchmark::DoNotOptimize(minmax_parallel(head())); });
  return t;
}

void BM_MinMaxSerial(benchmark::State& state) {
  for (auto _ : state) benchmark::DoNotOptimize(minmax_serial(head()));
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * head().sample_bytes()));
}

void BM_MinMaxParallel(benchmark::State& state) {
  for (auto _ : state) benchmark::DoNotOptimize(minmax_parallel(head()));
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * head().sample_bytes()));
}

// Shell of `isos` with `filter` on state.range(0) threads (0: all).
// Counters: median build time, wall (build_ms) and process CPU (cpu_ms);
// their ratios to the min/max floors measured the same way (wall against
// the parallel pass, CPU against the serial pass); the fraction of cells
// in the shell.
void shell_bench(benchmark::State& state, const char* filter, std::vector<float> isos) {
  const Grid& g = head();
  const auto h = make_filter(filter);
  std::unique_ptr<tbb::global_control> threads;
  if (state.range(0) > 0)
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, state.range(0));
  std::vector<double> wall, cpu;
  double in_shell = 0;
  for (auto _ : state) {
    const double c0 = process_cpu_ms();
    const Shell s = Shell::build(g, *h, isos);
    cpu.push_back(process_cpu_ms() - c0);
    wall.push_back(s.stats().build_ms);
    in_shell = static_cast<double>(s.stats().cells_in_shell) / s.stats().cells;
    benchmark::DoNotOptimize(s.stats());
  }
  std::nth_element(wall.begin(), wall.begin() + wall.size() / 2, wall.end());
  std::nth_element(cpu.begin(), cpu.begin() + cpu.size() / 2, cpu.end());
  const double w = wall[wall.size() / 2], c = cpu[cpu.size() / 2];
  state.counters["build_ms"] = w;
  state.counters["cpu_ms"] = c;
  state.counters["wall_ratio_parallel_minmax"] = w / floor_parallel().wall_ms;
  state.counters["cpu_ratio_serial_minmax"] = c / floor_serial().cpu_ms;
  state.counters["in_shell"] = in_shell;
}

// The floors themselves, measured like the shells.
void BM_Floors(benchmark::State& state) {
  for (auto _ : state) benchmark::DoNotOptimize(minmax_serial(head()));
  state.counters["serial_wall_ms"] = floor_serial().wall_ms;
  state.counters["serial_cpu_ms"] = floor_serial().cpu_ms;
  state.counters["parallel_wall_ms"] = floor_parallel().wall_ms;
  state.counters["parallel_cpu_ms"] = floor_parallel().cpu_ms;
}

// Field::value / value_and_derivative at random points of the head: the
// per-sample cost of the traversal (trilinear has its own path).
void field_bench(benchmark::State& state, const char* filter, bool derivative) {
  const Grid& g = head();
  const auto h = make_filter(filter);
  const Field f(g, *h);
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> ux(0, g.nx - 1), uy(0, g.ny - 1), uz(0, g.nz - 1);
  std::vector<Vec3> p(4096);
  for (auto& x : p) x = {ux(rng), uy(rng), uz(rng)};
  std::size_t n = 0;
  for (auto _ : state) {
    const Vec3& q = p[n++ & 4095];
    if (derivative) {
      Vec3 d;
      benchmark::DoNotOptimize(f.value_and_derivative(q, &d));
      benchmark::DoNotOptimize(d);
    } else {
      benchmark::DoNotOptimize(f.value(q));
    }
  }
}

BENCHMARK_CAPTURE(field_bench, trilinear_value, "trilinear", false);
BENCHMARK_CAPTURE(field_bench, trilinear_value_and_derivative, "trilinear", true);
BENCHMARK_CAPTURE(field_bench, catmull_rom_value, "catmull-rom", false);
BENCHMARK_CAPTURE(field_bench, catmull_rom_value_and_derivative, "catmull-rom", true);

// Skin at -500 HU, bone at 400 HU (samples/phantoms.h).
BENCHMARK(BM_MinMaxSerial)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_MinMaxParallel)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Floors)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, trilinear_skin, "trilinear", {-500.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, trilinear_bone, "trilinear", {400.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, trilinear_3isos, "trilinear", {-500.f, 20.f, 400.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, catmull_rom_skin, "catmull-rom", {-500.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, catmull_rom_bone, "catmull-rom", {400.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace isocast

BENCHMARK_MAIN();
