// One frame of depth layers on the range tree (render/range_tree.h: skips
// from the tree, cells by their corners) against the shell path (per-tissue
// shells built for the iso-value, macro-cell chessboard skipping), and an
// iso change on each (what it builds, then the frame). The head phantom at
// 512x512, bone at 400 HU, one thread and all; a volume of one's own with
// ISOCAST_BENCH_INPUT=PATH (NIfTI / NRRD / DICOM folder) and ISOCAST_BENCH_ISO.
//   build/bench/layers_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_reduce.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <cstdlib>
#include <ctime>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "io/load.h"
#include "render/layers.h"
#include "render/range_tree.h"
#include "render/traverse.h"
#include "render/shell.h"
#include "samples/phantoms.h"

namespace isocast {
namespace {

struct Setup {
  Grid grid;
  Scene scene;
  std::unique_ptr<Filter> filter;
  std::shared_ptr<const RangeTree> tree;
  Setup() {
    const char* input = std::getenv("ISOCAST_BENCH_INPUT");
    grid = Grid::from_volume(input ? load_volume(input, LoadOptions{}) : make_phantom("head"));
    const char* iso = std::getenv("ISOCAST_BENCH_ISO");
    scene = default_scene(grid, iso ? std::stof(iso) : 400.f);
    filter = make_filter(scene.filter);
    tree = std::make_shared<const RangeTree>(RangeTree::build(grid, *filter));
  }
  std::vector<std::shared_ptr<const Shell>> shells() const {
    return {std::make_shared<const Shell>(Shell::build_inclusive(grid, *filter, LayerRenderer::shell_isos(scene.tissues[0])))};
  }
};

const Setup& setup() {
  static const Setup s;
  return s;
}

// CPU time of the whole process (every worker thread), per iteration, as
// the counter "process_cpu_ms": with 2 threads the "CPU" column counts the
// calling thread only.
double process_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}
template <class F>
void timed(benchmark::State& state, F&& frame) {
  const double c0 = process_cpu_ms();
  for (auto _ : state) frame();
  state.counters["process_cpu_ms"] = (process_cpu_ms() - c0) / static_cast<double>(state.iterations());
}

void BM_FrameTree(benchmark::State& state) {
  const Setup& s = setup();
  const LayerRenderer r(s.grid, s.scene, s.tree);
  timed(state, [&] { benchmark::DoNotOptimize(r.render(static_cast<int>(state.range(0)))); });
}
// The same volume and iso seen obliquely (30 degrees azimuth, 20
// elevation, orthographic, as docs/bench's tables): rays along no grid axis.
void BM_FrameTreeOblique(benchmark::State& state) {
  const Setup& s = setup();
  Scene scene = s.scene;
  const double az = 30 * M_PI / 180, el = 20 * M_PI / 180;
  const Vec3 centre = scene.camera.look_at;
  const double dist = length(scene.camera.position - centre);
  scene.camera.position = centre + Vec3{-std::sin(az) * std::cos(el), -std::cos(az) * std::cos(el), std::sin(el)} * dist;
  const LayerRenderer r(s.grid, scene, s.tree);
  timed(state, [&] { benchmark::DoNotOptimize(r.render(static_cast<int>(state.range(0)))); });
}
void BM_FrameShells(benchmark::State& state) {
  const Setup& s = setup();
  const LayerRenderer r(s.grid, s.scene, s.shells());
  for (auto _ : state) benchmark::DoNotOptimize(r.render(static_cast<int>(state.range(0))));
}
// An iso change: the renderer for the new scene (tree: skips only; shells:
// shells built), then its frame.
void BM_IsoChangeTree(benchmark::State& state) {
  const Setup& s = setup();
  tbb::task_arena arena(static_cast<int>(state.range(0)));
  for (auto _ : state)
    arena.execute([&] { benchmark::DoNotOptimize(LayerRenderer(s.grid, s.scene, s.tree).render(static_cast<int>(state.range(0)))); });
}
void BM_IsoChangeShells(benchmark::State& state) {
  const Setup& s = setup();
  tbb::task_arena arena(static_cast<int>(state.range(0)));
  for (auto _ : state)
    arena.execute([&] { benchmark::DoNotOptimize(LayerRenderer(s.grid, s.scene, s.shells()).render(static_cast<int>(state.range(0)))); });
}
void BM_TreeBuild(benchmark::State& state) {
  const Setup& s = setup();
  tbb::task_arena arena(static_cast<int>(state.range(0)));
  for (auto _ : state) arena.execute([&] { benchmark::DoNotOptimize(RangeTree::build(s.grid, *s.filter)); });
}

// One pass over the samples at memory bandwidth (their min and max, as the
// tree's brick fold does, over every thread): the floor the tree build is
// counted against.
void BM_SamplePass(benchmark::State& state) {
  const Setup& s = setup();
  tbb::task_arena arena(static_cast<int>(state.range(0)));
  const std::size_t rows = static_cast<std::size_t>(s.grid.ny) * s.grid.nz;
  for (auto _ : state)
    arena.execute([&] {
      s.grid.visit([&](const auto* v) {
        using T = std::remove_cv_t<std::remove_pointer_t<decltype(v)>>;
        const T m = tbb::parallel_reduce(
            tbb::blocked_range<std::size_t>(0, rows, 64), T{},
            [&](const tbb::blocked_range<std::size_t>& r, T acc) {
              for (std::size_t row = r.begin(); row != r.end(); ++row)
                for (int x = 0; x < s.grid.nx; ++x) {
                  const T y = v[row * s.grid.nx + x];
                  acc = y > acc ? y : acc;
                }
              return acc;
            },
            [](T a, T b) { return a > b ? a : b; });
        benchmark::DoNotOptimize(m);
      });
    });
}
// The per-iso skip alone (with the trilinear cell masks' slots), the
// set-up of an iso change before the cast; counters: kept bricks, bytes.
void BM_RangeSkip(benchmark::State& state) {
  const Setup& s = setup();
  const std::vector<float> isos = LayerRenderer::shell_isos(s.scene.tissues[0]);
  std::size_t kept = 0, bytes = 0;
  for (auto _ : state) {
    const RangeSkip skip(*s.tree, isos, &s.grid);
    kept = skip.kept_count();
    bytes = skip.bytes();
  }
  state.counters["kept_bricks"] = static_cast<double>(kept);
  state.counters["skip_bytes"] = static_cast<double>(bytes);
  state.counters["tree_bytes"] = static_cast<double>(s.tree->stats().bytes);
  state.counters["sample_bytes"] = static_cast<double>(s.tree->stats().sample_bytes);
}

BENCHMARK(BM_FrameTree)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_FrameTreeOblique)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_FrameShells)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_IsoChangeTree)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_IsoChangeShells)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_TreeBuild)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_SamplePass)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_RangeSkip)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace isocast

BENCHMARK_MAIN();
