// `isocast composite`: the deferred pipeline from the command line
// (Bosma 2000, ch. 8.4 to 8.7).
//   isocast composite --input PATH --scene scene.json --keep DIR
//     renders depth layers and writes the scene, the buffers (EXR) and the
//     input's path into DIR;
//   isocast composite DIR --changes changes.json --out image.png [--stats]
//     re-composites them with new colours, opacity, visibility, shading,
//     light or cut planes, casting rays only where the kept layers run out.
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <string>

#include "cli/command.h"
#include "cli/inputs.h"
#include "cli/keep.h"
#include "io/error.h"
#include "io/image_io.h"
#include "io/load.h"
#include "render/composite.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/layers.h"
#include "render/pipeline.h"
#include "render/scene_json.h"
#include "samples/phantoms.h"

namespace isocast::cli {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

struct CompositeOptions {
  std::string dir, input, series, scene, keep, changes, out;
  bool stats = false;
  int threads = 0;
};

double ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

// The head phantom when no input is given (as `isocast render`).

// Mode 1: render the layers and keep them.
void run_keep(const CompositeOptions& opt) {
  SourceIdentity identity;
  Volume volume = load_input(opt.input, opt.series, &identity);
  Pipeline pipeline(std::make_shared<const Grid>(Grid::from_volume(std::move(volume))));  // takes the samples
  const Grid& grid = pipeline.grid();
  Scene base = default_scene(grid, default_iso(grid));
  Scene scene = base;
  if (!opt.scene.empty()) {
    base.tissues.clear();
    try {
      scene = parse_scene(read_text(opt.scene, "scene file"), base);
    } catch (const std::invalid_argument& e) {
      throw IoError(opt.scene, e.what());
    }
  }
  resolve_grey(&scene, volume.invert_display);  // MONOCHROME1: MPR faces inverted; kept resolved
  const LayerFrame frame = pipeline.layers(scene)->render(opt.threads);
  write_kept(opt.keep, scene, frame, opt.input, opt.series, identity);
  if (opt.stats)
    std::cout << nlohmann::json{{"rays", frame.stats.rays}, {"hits", frame.stats.hits},
                                {"render_ms", frame.stats.render_ms}}.dump()
              << std::endl;
}

// Mode 2: re-composite the kept layers with changes.
void run_recomposite(const CompositeOptions& opt) {
  if (opt.out.empty()) throw std::invalid_argument("--out: required to re-composite");
  const fs::path dir = opt.dir;
  const fs::path scene_path = dir / "scene.json";
  Scene stored;
  try {
    stored = parse_scene(read_text(scene_path, "kept scene"));
  } catch (const std::invalid_argument& e) {
    throw IoError(scene_path.string(), e.what());
  }
  // Refused when the input changed since the layers were kept.
  const KeptInput kept = read_kept_input(dir);
  Scene scene = stored;
  if (!opt.changes.empty()) {
    try {
      scene = apply_changes(stored, read_text(opt.changes, "changes file"));
    } catch (const std::invalid_argument& e) {
      throw IoError(opt.changes, e.what());
    }
  }
  LayerFrame frame = read_kept_frame(dir, stored);
  // The volume only when a cut face samples it or layers must be re-cast.
  bool need_volume = !missing_layers(frame, scene).empty();
  for (const CutPlane& p : scene.cut_planes) need_volume = need_volume || p.face != CutFace::None;
  // Through the pipeline: the stored scene's filter prepared once (field,
  // range tree, compositor), its layer renderer for the re-cast.
  std::unique_ptr<Pipeline> pipeline;
  std::shared_ptr<const Pipeline::Prepared> prepared;
  std::int64_t rays_cast = 0;
  const auto t0 = Clock::now();
  if (need_volume) {
    pipeline = std::make_unique<Pipeline>(std::make_shared<const Grid>(Grid::from_volume(load_input(kept.input, kept.series))));
    prepared = pipeline->prepare(stored.filter);
  }
  const auto t1 = Clock::now();
  if (pipeline && !missing_layers(frame, scene).empty())
    rays_cast = pipeline->layers(stored)->update(&frame, scene, opt.threads);
  const auto t2 = Clock::now();
  CompositeStats stats;
  const Image8 image = prepared ? prepared->compositor->composite(frame, scene, &stats)
                                : Compositor(nullptr).composite(frame, scene, &stats);
  write_png(image, opt.out);
  if (opt.stats)
    std::cout << nlohmann::json{{"rays_cast", rays_cast},
                                {"composite_ms", stats.composite_ms},
                                {"recast_ms", ms(t1, t2)},
                                {"load_ms", ms(t0, t1)},
                                {"width", image.width},
                                {"height", image.height}}.dump()
              << std::endl;
}

void run_composite(const CompositeOptions& opt) {
  if (!opt.keep.empty()) {
    if (!opt.dir.empty() || !opt.changes.empty() || !opt.out.empty())
      throw std::invalid_argument("--keep: renders layers; re-composite them in a second call (DIR --changes --out)");
    run_keep(opt);
    return;
  }
  if (opt.dir.empty()) throw std::invalid_argument("give --keep DIR to render layers, or DIR to re-composite them");
  if (!opt.input.empty() || !opt.scene.empty())
    throw std::invalid_argument("--input/--scene: only with --keep (DIR holds its scene and input)");
  run_recomposite(opt);
}

void add_composite_command(CLI::App& app) {
  auto opt = std::make_shared<CompositeOptions>();
  CLI::App* cmd = app.add_subcommand("composite", "Keep depth layers, or re-composite kept layers without rays");
  cmd->add_option("dir", opt->dir, "Folder of kept layers to re-composite");
  cmd->add_option("--input", opt->input, "NIfTI / NRRD file or DICOM folder (default: head phantom)");
  cmd->add_option("--series", opt->series, "DICOM SeriesInstanceUID, when the folder holds several");
  cmd->add_option("--scene", opt->scene, "Scene JSON (with \"layers\", \"light\", \"cut_planes\")");
  cmd->add_option("--keep", opt->keep, "Render depth layers and keep them in this folder");
  cmd->add_option("--changes", opt->changes, "Changes JSON: \"tissues\", \"cut_planes\", \"light\"");
  cmd->add_option("--out", opt->out, "Re-composited image (RGBA PNG)");
  cmd->add_flag("--stats", opt->stats, "Print one JSON line (re-composite: rays_cast, composite_ms)");
  cmd->add_option("--threads", opt->threads, "Worker threads for casting (default: all cores)")
      ->check(CLI::Range(0, 1024));
  cmd->callback([opt] { run_composite(*opt); });
}

}  // namespace

ISOCAST_COMMAND("composite", add_composite_command);

}  // namespace isocast::cli
