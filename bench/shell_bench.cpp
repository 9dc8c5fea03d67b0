// Shell build time (Bosma 2000, ch. 8.1) on the 256x256x113 "head" phantom,
// against one plain pass over the samples (min/max: the memory-bandwidth
// floor), serial and TBB-parallel. Each shell benchmark reports
// ratio_serial_minmax and ratio_parallel_minmax: its time over that floor.
// Also the cost of one Field evaluation.
#include <benchmark/benchmark.h>
#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <chrono>
#include <memory>
#include <random>
#include <utility>
#include <vector>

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

std::pair<float, float> minmax_serial(const std::vector<float>& v) {
  float lo = v[0], hi = v[0];
  for (float x : v) {
    lo = std::min(lo, x);
    hi = std::max(hi, x);
  }
  return {lo, hi};
}

std::pair<float, float> minmax_parallel(const std::vector<float>& v) {
  using P = std::pair<float, float>;
  return tbb::parallel_reduce(
      tbb::blocked_range<std::size_t>(0, v.size(), 1 << 16), P{v[0], v[0]},
      [&](const tbb::blocked_range<std::size_t>& r, P p) {
        for (std::size_t n = r.begin(); n != r.end(); ++n) {
          p.first = std::min(p.first, v[n]);
          p.second = std::max(p.second, v[n]);
        }
        return p;
      },
      [](P a, P b) { return P{std::min(a.first, b.first), std::max(a.second, b.second)}; });
}

// Median of repeated timings, in ms.
template <class F>
double median_ms(F&& f, int runs = 21) {
  std::vector<double> t;
  for (int r = 0; r < runs; ++r) {
    const auto start = std::chrono::steady_clock::now();
    f();
    t.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  }
  std::nth_element(t.begin(), t.begin() + runs / 2, t.end());
  return t[runs / 2];
}

double floor_serial_ms() {
  static const double ms = median_ms([] { benchmark::DoNotOptimize(minmax_serial(head().v)); });
  return ms;
}

double floor_parallel_ms() {
  static const double ms = median_ms([] { benchmark::DoNotOptimize(minmax_parallel(head().v)); });
  return ms;
}

void BM_MinMaxSerial(benchmark::State& state) {
  for (auto _ : state) benchmark::DoNotOptimize(minmax_serial(head().v));
  state.SetBytesProcessed(state.iterations() * head().v.size() * sizeof(float));
}

void BM_MinMaxParallel(benchmark::State& state) {
  for (auto _ : state) benchmark::DoNotOptimize(minmax_parallel(head().v));
  state.SetBytesProcessed(state.iterations() * head().v.size() * sizeof(float));
}

// Shell of `isos` with `filter` on state.range(0) threads (0: all);
// counters: the median build time and its ratio to the min/max floors
// (measured on all threads), the fraction of cells in the shell.
void shell_bench(benchmark::State& state, const char* filter, std::vector<float> isos) {
  const Grid& g = head();
  const auto h = make_filter(filter);
  floor_serial_ms();
  floor_parallel_ms();
  std::unique_ptr<tbb::global_control> threads;
  if (state.range(0) > 0)
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, state.range(0));
  std::vector<double> ms;
  double in_shell = 0;
  for (auto _ : state) {
    const Shell s = Shell::build(g, *h, isos);
    ms.push_back(s.stats().build_ms);
    in_shell = static_cast<double>(s.stats().cells_in_shell) / s.stats().cells;
    benchmark::DoNotOptimize(s.stats());
  }
  std::nth_element(ms.begin(), ms.begin() + ms.size() / 2, ms.end());
  const double median = ms[ms.size() / 2];
  state.counters["build_ms"] = median;
  state.counters["ratio_serial_minmax"] = median / floor_serial_ms();
  state.counters["ratio_parallel_minmax"] = median / floor_parallel_ms();
  state.counters["in_shell"] = in_shell;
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
BENCHMARK_CAPTURE(shell_bench, trilinear_skin, "trilinear", {-500.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, trilinear_bone, "trilinear", {400.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, trilinear_3isos, "trilinear", {-500.f, 20.f, 400.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, catmull_rom_skin, "catmull-rom", {-500.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(shell_bench, catmull_rom_bone, "catmull-rom", {400.f})->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace isocast

BENCHMARK_MAIN();
