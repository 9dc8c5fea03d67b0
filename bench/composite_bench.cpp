// Re-compositing (Bosma 2000, ch. 8.6, 8.7) against rendering afresh: the
// 256x256x113 "head" phantom at 512x512, three tissues (skin at 0.3
// opacity, bone, teeth), two depth layers, two cut planes. Re-composite:
// the check for missing layers (no ray: the planes are those of the render)
// plus the 2D compositor with a changed colour and opacity, as a viewer's
// slider does: one Compositor, so its kept stages (composite.h) are used.
// Fresh: the layers cast again (shells already built) and composited into
// a new image. The re-composite writes into one reused image, as a
// viewer's frame buffer. Targets: the re-composite >= 20x faster than the
// fresh render and < 5 ms. The other kinds of re-composite are measured
// beside it: a light dragged (geometry kept, N.L and beta looked up), a
// cut plane dragged (missing-layer check, the rays it needs, direct
// composite) and a first composite (direct, nothing kept).
#include <benchmark/benchmark.h>

#include <tbb/task_arena.h>

#include <cmath>
#include <memory>

#include "render/composite.h"
#include "render/filter.h"
#include "render/layers.h"
#include "samples/phantoms.h"

namespace isocast {
namespace {

struct Setup {
  Grid grid = Grid::from_volume(make_phantom("head"));
  Scene scene;
  std::unique_ptr<Filter> filter;
  std::unique_ptr<Field> field;
  std::unique_ptr<LayerRenderer> renderer;
  LayerFrame frame;

  Setup() {
    scene = default_scene(grid, -500);
    Tissue skin = scene.tissues[0], bone = skin, teeth = skin;
    skin.opacity = 0.3;
    skin.color = {1, 0.8, 0.7};
    bone.iso = 400;
    teeth.iso = 1300;
    teeth.use_hls = true;
    teeth.hue = 50;
    teeth.saturation = 0.6;
    scene.tissues = {skin, bone, teeth};
    scene.layers = 2;
    CutPlane right, top;
    right.point = {20, 0, 0};
    right.normal = {1, 0, 0};
    top.point = {0, 0, 60};
    top.normal = {0, 0, 1};
    scene.cut_planes = {right, top};
    filter = make_filter(scene.filter);
    field = std::make_unique<Field>(grid, *filter);
    renderer = std::make_unique<LayerRenderer>(grid, scene);
    frame = renderer->render();
  }
};

Setup& setup() {
  static Setup s;
  return s;
}

void BM_Recomposite(benchmark::State& state) {
  Setup& s = setup();
  Scene changed = s.scene;
  changed.tissues[0].opacity = 0.5;
  changed.tissues[1].color = {0.9, 0.9, 0.8};
  const Compositor compositor(s.field.get());
  std::int64_t rays = 0;
  Image8 img;  // one viewer buffer, re-composited into
  for (auto _ : state) {
    rays += s.renderer->update(&s.frame, changed);
    compositor.composite(s.frame, changed, &img);
    benchmark::DoNotOptimize(img.pixels.data());
  }
  state.counters["rays_cast"] = static_cast<double>(rays);
}
BENCHMARK(BM_Recomposite)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(1.0);
// The CPU column of these two: every thread's CPU time (the process), the
// fair figure on a loaded machine.
BENCHMARK(BM_Recomposite)->Name("BM_Recomposite_ProcessCPU")->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->MinTime(1.0);

// The parts of a re-composite: the missing-layer check alone, and the 2D
// compositor alone.
void BM_MissingLayers(benchmark::State& state) {
  Setup& s = setup();
  for (auto _ : state) benchmark::DoNotOptimize(missing_layers(s.frame, s.scene).size());
}
BENCHMARK(BM_MissingLayers)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->MinTime(0.5);

// The check with the frame's completeness mark removed: every pixel looked at.
void BM_MissingLayersFull(benchmark::State& state) {
  Setup& s = setup();
  LayerFrame f = s.frame;
  f.complete.reset();
  for (auto _ : state) benchmark::DoNotOptimize(missing_layers(f, s.scene).size());
}
BENCHMARK(BM_MissingLayersFull)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->MinTime(0.5);

// A first composite: a new Compositor each time, nothing kept.
void BM_CompositeDirect(benchmark::State& state) {
  Setup& s = setup();
  Image8 img;
  for (auto _ : state) {
    const Compositor compositor(s.field.get());
    compositor.composite(s.frame, s.scene, &img);
    benchmark::DoNotOptimize(img.pixels.data());
  }
}
BENCHMARK(BM_CompositeDirect)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(0.5);

// A directional light moved every frame: fragments kept, shading looked up.
void BM_RecompositeLightDrag(benchmark::State& state) {
  Setup& s = setup();
  Scene changed = s.scene;
  changed.light.type = LightType::Directional;
  const Compositor compositor(s.field.get());
  Image8 img;
  int i = 0;
  for (auto _ : state) {
    const double a = 0.01 * (i++ % 50);
    changed.light.direction = normalize(Vec3{std::sin(a), 1, std::cos(a) - 1});
    compositor.composite(s.frame, changed, &img);
    benchmark::DoNotOptimize(img.pixels.data());
  }
}
BENCHMARK(BM_RecompositeLightDrag)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(0.5);

// The right cut plane dragged 0.25 mm per frame, over 40 mm and again:
// range 0 towards the side it removes (each frame uncovers a strip whose
// rays were never cast: the full missing-layer check, those pairs cast,
// and a composite from nothing kept, the frame being new); range 1 back
// (it covers more: the check names nothing, the kept stages are used).
// rays_cast: per frame.
void BM_RecompositeCutPlaneDrag(benchmark::State& state) {
  Setup& s = setup();
  const double step = state.range(0) == 0 ? 0.25 : -0.25;
  LayerFrame frame = s.frame;
  Scene changed = s.scene;
  const Compositor compositor(s.field.get());
  Image8 img;
  std::int64_t rays = 0, frames = 0;
  int at = 0;
  for (auto _ : state) {
    if (at == 160) {
      state.PauseTiming();
      frame = s.frame;
      at = 0;
      state.ResumeTiming();
    }
    changed.cut_planes[0].point.x = s.scene.cut_planes[0].point.x + step * ++at;
    rays += s.renderer->update(&frame, changed);
    compositor.composite(frame, changed, &img);
    benchmark::DoNotOptimize(img.pixels.data());
    ++frames;
  }
  state.counters["rays_cast"] = static_cast<double>(rays) / static_cast<double>(frames);
}
BENCHMARK(BM_RecompositeCutPlaneDrag)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(0.5);

void BM_CompositeOnly(benchmark::State& state) {
  Setup& s = setup();
  const Compositor compositor(s.field.get());
  Image8 img;
  for (auto _ : state) {
    compositor.composite(s.frame, s.scene, &img);
    benchmark::DoNotOptimize(img.pixels.data());
  }
}
BENCHMARK(BM_CompositeOnly)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->MinTime(0.5);

// Re-composite and fresh render on one thread (a TBB arena of 1): the CPU
// cost without scheduling noise, so the ratio holds on a loaded machine.
void BM_Recomposite1(benchmark::State& state) {
  Setup& s = setup();
  Scene changed = s.scene;
  changed.tissues[0].opacity = 0.5;
  const Compositor compositor(s.field.get());
  Image8 img;
  tbb::task_arena one(1);
  for (auto _ : state)
    one.execute([&] {
      s.renderer->update(&s.frame, changed, 1);
      compositor.composite(s.frame, changed, &img);
      benchmark::DoNotOptimize(img.pixels.data());
    });
}
BENCHMARK(BM_Recomposite1)->Unit(benchmark::kMillisecond)->MinTime(1.0);

void BM_FreshRender1(benchmark::State& state) {
  Setup& s = setup();
  const Compositor compositor(s.field.get());
  tbb::task_arena one(1);
  for (auto _ : state)
    one.execute([&] {
      LayerFrame f = s.renderer->render(1);
      Image8 img = compositor.composite(f, s.scene);
      benchmark::DoNotOptimize(img.pixels.data());
    });
}
BENCHMARK(BM_FreshRender1)->Unit(benchmark::kMillisecond)->Iterations(2);

void BM_FreshRender(benchmark::State& state) {
  Setup& s = setup();
  const Compositor compositor(s.field.get());
  for (auto _ : state) {
    LayerFrame f = s.renderer->render();
    Image8 img = compositor.composite(f, s.scene);
    benchmark::DoNotOptimize(img.pixels.data());
  }
}
BENCHMARK(BM_FreshRender)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(3);
BENCHMARK(BM_FreshRender)->Name("BM_FreshRender_ProcessCPU")->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->Iterations(3);

}  // namespace
}  // namespace isocast

BENCHMARK_MAIN();
