// Sort-last merge cost (issue 17, docs/SCALING.md): three slabs' per-tissue
// depth layers of one 512x512 view merged by depth (render/layer_merge.h),
// against copying one frame (the bytes the merge writes) in the same run. The head phantom, skin (-500 HU) and bone (400 HU), 2 layers;
// the slabs are thirds of the grid along z, each cast with the other
// slabs' side cut away as a node holding that slab casts it. The setup also
// reports how the merge compares with the frame cast through the whole
// grid (pairs with the same crossing count, largest depth difference).
//   build/bench/layer_merge_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include "render/layer_merge.h"
#include "render/layers.h"
#include "samples/phantoms.h"

namespace isocast {
namespace {

struct Setup {
  Grid grid;
  LayerFrame whole, slabs[3];
  double equal_pairs = 0, max_depth_diff_mm = 0;
  std::size_t bytes = 0;
  Setup() {
    grid = Grid::from_volume(make_phantom("head"));
    Scene s = default_scene(grid, 400.f);
    s.width = s.height = 512;
    s.layers = 2;
    Tissue skin = s.tissues[0];
    skin.iso = -500.f;
    s.tissues.insert(s.tissues.begin(), skin);
    whole = LayerRenderer(grid, s).render();
    // Thirds along the grid's k axis, as world planes through its slices.
    const Mat4& m = grid.to_world;
    const Vec3 axis = normalize(Vec3{m(0, 2), m(1, 2), m(2, 2)});
    auto at = [&](double k) { return Vec3{m(0, 2) * k + m(0, 3), m(1, 2) * k + m(1, 3), m(2, 2) * k + m(2, 3)}; };
    const double k1 = (grid.nz - 1) / 3.0 + 0.37, k2 = 2 * (grid.nz - 1) / 3.0 + 0.37;
    const CutPlane up1{at(k1), axis}, down1{at(k1), -1.0 * axis}, up2{at(k2), axis}, down2{at(k2), -1.0 * axis};
    const std::vector<CutPlane> planes[3] = {{up1}, {down1, up2}, {down2}};
    for (int i = 0; i < 3; ++i) {
      Scene c = s;
      c.cut_planes = planes[i];
      slabs[i] = LayerRenderer(grid, c).render();
    }
    const LayerFrame merged = merge_slab_layers({&slabs[0], &slabs[1], &slabs[2]});
    std::size_t same = 0, total = 0;
    for (std::size_t t = 0; t < whole.tissues.size(); ++t)
      for (std::size_t p = 0; p < whole.pixels(); ++p) {
        const LayerBuffers &a = merged.tissues[t], &b = whole.tissues[t];
        ++total;
        if (a.count[p] != b.count[p]) continue;
        ++same;
        for (int l = 0; l < b.count[p]; ++l)
          max_depth_diff_mm = std::max(max_depth_diff_mm,
                                       std::fabs(double(a.depth[l * whole.pixels() + p]) - b.depth[l * whole.pixels() + p]));
      }
    equal_pairs = double(same) / double(total);
    for (const LayerFrame& f : slabs)
      for (const LayerBuffers& b : f.tissues)
        bytes += (b.depth.size() + b.normal.size() + b.known_lo.size() + b.known_hi.size()) * sizeof(float) + b.count.size();
    std::printf("layer_merge_bench: 3 slabs of %zu MB each; merged vs whole: %.6f of (pixel, tissue) pairs with the same "
                "count, largest depth difference %.4g mm (epsilon %.4g mm)\n",
                bytes / 3 >> 20, equal_pairs, max_depth_diff_mm, s.traversal.accuracy.epsilon_mm);
  }
};

const Setup& setup() {
  static const Setup s;
  return s;
}

void BM_MergeThreeSlabs(benchmark::State& state) {
  const Setup& s = setup();
  for (auto _ : state) benchmark::DoNotOptimize(merge_slab_layers({&s.slabs[0], &s.slabs[1], &s.slabs[2]}));
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * s.bytes));
  state.counters["equal_pairs"] = s.equal_pairs;
  state.counters["max_diff_mm"] = s.max_depth_diff_mm;
}

// The baseline: one frame copied (allocated and written, as the merge's
// result is): the bytes the merge writes, without reading the slabs.
void BM_CopyOneFrame(benchmark::State& state) {
  const Setup& s = setup();
  for (auto _ : state) {
    LayerFrame copy = s.whole;
    benchmark::DoNotOptimize(copy.tissues.data());
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * s.bytes / 3));
}

BENCHMARK(BM_MergeThreeSlabs)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_CopyOneFrame)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace isocast

BENCHMARK_MAIN();
