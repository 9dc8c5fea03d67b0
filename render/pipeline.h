// The one pipeline from a volume to a picture (Bosma 2000, ch. 8):
// volume -> prepared field and acceleration structure (per filter: the
// filter, its Field and the iso-independent RangeTree, built once and
// shared by every tissue and iso-value) -> layer frame (LayerRenderer, per
// scene: an iso change costs only this) -> compositor (per filter, keeping
// its stages between frames). `isocast render`, `composite` and `bench` and
// the tests go through it, so the bench times what users run; the service
// holds one Pipeline per loaded volume (server/volume_store.h) and renders
// and re-casts through layers(), its compositors over the prepared field.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "core/image.h"
#include "render/composite.h"
#include "render/field.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/layers.h"
#include "render/range_tree.h"
#include "render/scene.h"
#include "render/shell.h"

namespace isocast {

// What a frame cost, in ms: layers_setup_ms is the scene's part of an iso
// change (per-tissue skips from the tree; shells for a filter that is not
// trilinear), layers_ms the cast, composite_ms the compositor.
struct PipelineTimings {
  double prepare_ms = 0;       // this call's share of preparing the filter (0 when it was ready)
  double layers_setup_ms = 0;
  double layers_ms = 0;
  double composite_ms = 0;
  double total_ms() const { return prepare_ms + layers_setup_ms + layers_ms + composite_ms; }
};

class Pipeline {
 public:
  // The prepared field of one filter. Immutable once made; shared.
  struct Prepared {
    std::unique_ptr<Filter> filter;
    std::unique_ptr<Field> field;           // refers to the pipeline's grid
    std::shared_ptr<const RangeTree> tree;  // built with `filter`
    std::unique_ptr<Compositor> compositor; // field for cut faces; keeps its stages (thread-safe)
    double build_ms = 0;
  };

  explicit Pipeline(std::shared_ptr<const Grid> grid);
  const Grid& grid() const { return *grid_; }
  const std::shared_ptr<const Grid>& grid_ptr() const { return grid_; }

  // The filter's prepared field, built on first use (std::invalid_argument
  // for an unknown filter). Thread-safe; *built_ms, if given, gets the
  // time this call spent building (0 when it was ready).
  std::shared_ptr<const Prepared> prepare(const FilterSpec& filter, double* built_ms = nullptr);

  // A layer renderer for the scene on its filter's prepared field
  // (LayerRenderer's errors for a bad scene).
  std::unique_ptr<LayerRenderer> layers(const Scene& scene, PipelineTimings* timings = nullptr);
  // The per-tissue shells of the per-cell test: one per tissue in scene
  // order, each Shell::build_inclusive(grid, filter, LayerRenderer::shell_isos(tissue)).
  using CellShells = std::function<std::vector<std::shared_ptr<const Shell>>(const Filter& filter)>;
  // The same, with the shells from `cell_shells` (e.g. a cache of them)
  // instead of built for this renderer; called only when the scene needs
  // shells besides the tree: the iso method with a filter other than
  // trilinear (whose cells the corners bound). The frame is the same byte
  // for byte.
  std::unique_ptr<LayerRenderer> layers(const Scene& scene, PipelineTimings* timings, const CellShells& cell_shells);

  // Layers, then the image: the whole frame for a scene. threads <= 0:
  // every core. The frame and image are the same for any thread count.
  LayerFrame render(const Scene& scene, Image8* image, int threads = 0, PipelineTimings* timings = nullptr);

  // The bytes of what has been prepared (the range trees' bounds), beside
  // the grid's samples: what a volume budget counts for the pipeline.
  std::uint64_t memory_bytes() const;

 private:
  std::shared_ptr<const Grid> grid_;
  mutable std::mutex mutex_;
  std::map<std::string, std::shared_ptr<const Prepared>> prepared_;  // by filter key
};

}  // namespace isocast
