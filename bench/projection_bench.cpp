// MIP 512x512 of the 256x256x113 "head" phantom (Bosma 2000, ch. 3.3.1),
// with and without the range-tree skipping of section 8.1's closing
// paragraph; the range tree is built once outside the loop (as the
// server's volume pipeline keeps it per volume and filter). The views: the default anterior
// view of the whole volume, and an oblique one. Also MinIP and CVP with
// skipping, and the cost of building the tree. One thread (a TBB arena of
// 1): the CPU cost without scheduling noise, so ratios hold on a loaded
// machine; the counters give cells visited per ray.
#include <benchmark/benchmark.h>

#include "render/projection.h"
#include "render/scene.h"
#include "samples/phantoms.h"

namespace isocast {
namespace {

struct Setup {
  Grid grid = Grid::from_volume(make_phantom("head"));
  RangeTree tree = RangeTree::build(grid, *make_filter(FilterSpec{}));
  CameraSpec anterior = default_scene(grid, 0).camera;
  CameraSpec oblique;
  Setup() {
    oblique = anterior;
    const Vec3 dir = normalize(Vec3{0.4, -1, 0.3});
    oblique.position = anterior.look_at + dir * length(anterior.position - anterior.look_at);
    oblique.up = {0, 0, 1};
  }
};

Setup& setup() {
  static Setup s;
  return s;
}

void run(benchmark::State& state, ProjectionMode mode, bool skip, bool oblique_view) {
  Setup& s = setup();
  ProjectionSpec spec;
  spec.mode = mode;
  spec.width = spec.height = 512;
  spec.camera = oblique_view ? s.oblique : s.anterior;
  spec.skip = skip;
  spec.threshold = 300;  // CVP: bone
  ProjectionStats st;
  for (auto _ : state) {
    const ProjectionResult r = project(s.grid, spec, 1, skip ? &s.tree : nullptr);
    st = r.stats;
    benchmark::DoNotOptimize(r.values.data());
  }
  state.counters["cells_visited_per_ray"] = static_cast<double>(st.cells_visited) / st.rays;
  state.counters["cells_skipped_per_ray"] = static_cast<double>(st.cells_skipped) / st.rays;
  state.counters["samples_per_ray"] = static_cast<double>(st.samples) / st.rays;
}

void BM_Mip_Skip(benchmark::State& state) { run(state, ProjectionMode::Mip, true, false); }
void BM_Mip_NoSkip(benchmark::State& state) { run(state, ProjectionMode::Mip, false, false); }
void BM_MipOblique_Skip(benchmark::State& state) { run(state, ProjectionMode::Mip, true, true); }
void BM_MipOblique_NoSkip(benchmark::State& state) { run(state, ProjectionMode::Mip, false, true); }
void BM_MinIp_Skip(benchmark::State& state) { run(state, ProjectionMode::MinIp, true, false); }
void BM_Cvp_Skip(benchmark::State& state) { run(state, ProjectionMode::Cvp, true, false); }

BENCHMARK(BM_Mip_Skip)->Unit(benchmark::kMillisecond)->MinTime(1.0);
BENCHMARK(BM_Mip_NoSkip)->Unit(benchmark::kMillisecond)->MinTime(1.0);
BENCHMARK(BM_MipOblique_Skip)->Unit(benchmark::kMillisecond)->MinTime(1.0);
BENCHMARK(BM_MipOblique_NoSkip)->Unit(benchmark::kMillisecond)->MinTime(1.0);
BENCHMARK(BM_MinIp_Skip)->Unit(benchmark::kMillisecond)->MinTime(1.0);
BENCHMARK(BM_Cvp_Skip)->Unit(benchmark::kMillisecond)->MinTime(1.0);

void BM_BuildRangeTree(benchmark::State& state) {
  Setup& s = setup();
  const auto filter = make_filter(FilterSpec{});
  for (auto _ : state) {
    const RangeTree r = RangeTree::build(s.grid, *filter);
    benchmark::DoNotOptimize(r.levels());
  }
}
BENCHMARK(BM_BuildRangeTree)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->MinTime(0.5);

}  // namespace
}  // namespace isocast

BENCHMARK_MAIN();
