#include "render/pipeline.h"

#include <tbb/task_arena.h>

#include <chrono>
#include <cstdio>
#include <stdexcept>

namespace isocast {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Filters whose parameters differ are different fields.
std::string filter_key(const FilterSpec& f) {
  char b[128];
  std::snprintf(b, sizeof b, "|%.17g|%.17g|%.17g", f.B, f.C, f.a);
  return f.name + b;
}

}  // namespace

Pipeline::Pipeline(std::shared_ptr<const Grid> grid) : grid_(std::move(grid)) {
  if (!grid_) throw std::invalid_argument("pipeline: no grid");
}

std::shared_ptr<const Pipeline::Prepared> Pipeline::prepare(const FilterSpec& spec, double* built_ms) {
  if (built_ms) *built_ms = 0;
  const std::string key = filter_key(spec);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (auto it = prepared_.find(key); it != prepared_.end()) return it->second;
  }
  // Built without the lock (the build runs TBB tasks, which may call
  // prepare() themselves); the first one stored wins.
  const auto t0 = std::chrono::steady_clock::now();
  auto p = std::make_shared<Prepared>();
  p->filter = make_filter(spec);
  p->field = std::make_unique<Field>(*grid_, *p->filter);
  p->tree = std::make_shared<const RangeTree>(RangeTree::build(*grid_, *p->filter));
  p->compositor = std::make_unique<Compositor>(p->field.get());
  p->build_ms = ms_since(t0);
  std::lock_guard<std::mutex> lock(mutex_);
  const auto [it, inserted] = prepared_.emplace(key, p);
  if (built_ms && inserted) *built_ms = p->build_ms;
  return it->second;
}

std::unique_ptr<LayerRenderer> Pipeline::layers(const Scene& scene, PipelineTimings* timings) {
  return layers(scene, timings, {});
}

std::unique_ptr<LayerRenderer> Pipeline::layers(const Scene& scene, PipelineTimings* timings,
                                                const CellShells& cell_shells) {
  double built = 0;
  const auto prepared = prepare(scene.filter, &built);
  const auto t0 = std::chrono::steady_clock::now();
  std::unique_ptr<LayerRenderer> r;
  // The trilinear filter's per-cell test is its corners: no shell.
  if (cell_shells && LayerRenderer::uses_shells(scene) && prepared->filter->taps() != 2)
    r = std::make_unique<LayerRenderer>(*grid_, scene, prepared->tree, cell_shells(*prepared->filter));
  else
    r = std::make_unique<LayerRenderer>(*grid_, scene, prepared->tree);
  if (timings) {
    timings->prepare_ms += built;
    timings->layers_setup_ms += ms_since(t0);
  }
  return r;
}

LayerFrame Pipeline::render(const Scene& scene, Image8* image, int threads, PipelineTimings* timings) {
  PipelineTimings local;
  PipelineTimings& t = timings ? *timings : local;
  tbb::task_arena arena(threads > 0 ? threads : tbb::task_arena::automatic);
  std::unique_ptr<LayerRenderer> renderer;
  arena.execute([&] { renderer = layers(scene, &t); });
  LayerFrame frame = renderer->render(threads);
  t.layers_ms += frame.stats.render_ms;
  const auto prepared = prepare(scene.filter);
  CompositeStats cs;
  arena.execute([&] { prepared->compositor->composite(frame, scene, image, &cs); });
  t.composite_ms += cs.composite_ms;
  return frame;
}

std::uint64_t Pipeline::memory_bytes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::uint64_t b = 0;
  for (const auto& [key, p] : prepared_)
    if (p->tree) b += static_cast<std::uint64_t>(p->tree->stats().bytes);
  return b;
}

}  // namespace isocast
