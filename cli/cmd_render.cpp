// `isocast render`: load a volume (or the built-in head phantom), render a
// scene through the deferred pipeline (Bosma 2000, ch. 8.4 to 8.7: depth
// layers, then the re-compositor, so every scene field counts: tissues,
// opacity, layers, colours, HLS, shading, light, cut planes) and write the
// PNG, the depth EXR and/or the kept buffers (--keep DIR, as
// `isocast composite --keep`).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "cli/command.h"
#include "core/simd.h"
#include "cli/inputs.h"
#include "cli/keep.h"
#include "io/error.h"
#include "io/image_io.h"
#include "io/load.h"
#include <tbb/task_arena.h>

#include "render/grid.h"
#include "render/layers.h"
#include "render/pipeline.h"
#include "render/scene_json.h"
#include "samples/phantoms.h"

namespace isocast::cli {
namespace {

struct RenderOptions {
  std::string input, scene, out, depth, keep;
  VolumeChoice choice;
  bool stats = false;
  int repeat = 1;
  int threads = 0;
  double iso = std::nan("");
};

using Clock = std::chrono::steady_clock;
double ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

Scene make_scene(const RenderOptions& opt, const Grid& grid) {
  const bool have_iso = !std::isnan(opt.iso);
  if (have_iso && !std::isfinite(opt.iso)) throw std::invalid_argument("--iso: must be finite");
  Scene base = default_scene(grid, have_iso ? static_cast<float>(opt.iso) : default_iso(grid));
  if (opt.scene.empty()) return base;
  // The scene file fills in over the fitted default camera; it must list
  // its own tissues. --iso replaces the first tissue's iso-value.
  base.tissues.clear();
  Scene s;
  try {
    s = parse_scene(read_text(opt.scene, "scene file"), base);
  } catch (const std::invalid_argument& e) {
    throw IoError(opt.scene, e.what());
  }
  if (have_iso) s.tissues[0].iso = static_cast<float>(opt.iso);
  return s;
}

// The nearest kept crossing over all tissues (layer 0 of each, inside the
// cut planes).
std::vector<float> nearest_depth(const LayerFrame& frame) {
  std::vector<float> d(frame.tissues.at(0).depth.begin(), frame.tissues[0].depth.begin() + frame.pixels());
  for (const LayerBuffers& t : frame.tissues)
    for (std::size_t i = 0; i < d.size(); ++i) d[i] = std::min(d[i], t.depth[i]);
  return d;
}

// The re-compositor's RGBA is premultiplied over black: its RGB is the PNG.
Image8 rgb(const Image8& rgba) {
  Image8 out;
  out.width = rgba.width;
  out.height = rgba.height;
  out.channels = 3;
  out.pixels.resize(static_cast<std::size_t>(out.width) * out.height * 3);
  for (std::size_t p = 0; p < out.pixels.size() / 3; ++p)
    for (int c = 0; c < 3; ++c) out.pixels[3 * p + c] = rgba.pixels[4 * p + c];
  return out;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void run_render(const RenderOptions& opt) {
  if (opt.out.empty() && opt.depth.empty() && opt.keep.empty() && !opt.stats)
    throw std::invalid_argument("nothing to do: give --out, --depth, --keep or --stats");
  // Load.
  const auto t0 = Clock::now();
  SourceIdentity identity;
  if (!opt.keep.empty() && (opt.choice.volume_index != 0 || opt.choice.allow_nonuniform))
    throw std::invalid_argument("--keep records the input and --series only: not with --volume-index or --allow-nonuniform");
  Volume volume = load_input(opt.input, opt.choice, opt.keep.empty() ? nullptr : &identity);
  const bool monochrome1 = volume.invert_display;
  const auto grid_ptr = std::make_shared<const Grid>(Grid::from_volume(std::move(volume)));  // takes the samples
  const Grid& grid = *grid_ptr;
  volume = Volume{};
  const auto t1 = Clock::now();
  // The pipeline: the scene's filter prepared once (field, range tree,
  // compositor), then per frame what an iso change costs: the layer
  // renderer for the scene (the skips from the tree), the cast and the
  // composite. With --repeat N each repetition is such an iso change.
  Scene scene = make_scene(opt, grid);
  resolve_grey(&scene, monochrome1);  // MONOCHROME1: MPR faces inverted
  Pipeline pipeline(grid_ptr);
  double prepare_ms = 0;
  {
    tbb::task_arena arena(opt.threads > 0 ? opt.threads : tbb::task_arena::automatic);
    arena.execute([&] { pipeline.prepare(scene.filter, &prepare_ms); });
  }
  const auto t2 = Clock::now();
  std::vector<double> times, composite_times, setup_times, iso_times;
  LayerFrame frame;
  Image8 image;
  for (int i = 0; i < opt.repeat; ++i) {
    PipelineTimings pt;
    const auto f0 = Clock::now();
    frame = pipeline.render(scene, &image, opt.threads, &pt);
    iso_times.push_back(ms(f0, Clock::now()));
    times.push_back(pt.layers_ms);
    composite_times.push_back(pt.composite_ms);
    setup_times.push_back(pt.layers_setup_ms);
  }
  // Encode.
  const auto t3 = Clock::now();
  if (!opt.out.empty()) write_png(rgb(image), opt.out);
  if (!opt.depth.empty()) write_depth_exr(nearest_depth(frame), frame.width, frame.height, opt.depth);
  if (!opt.keep.empty()) write_kept(opt.keep, scene, frame, opt.input, opt.choice.series, identity);
  const auto t4 = Clock::now();
  if (!opt.stats) return;
  const LayerStats& st = frame.stats;
  const RangeTreeStats& tree = pipeline.prepare(scene.filter)->tree->stats();
  const nlohmann::json j{{"load_ms", ms(t0, t1)},
                         {"prepare_ms", prepare_ms},
                         {"tree_bytes", tree.bytes},
                         {"tree_sample_passes", tree.sample_passes},
                         {"sample_bytes", tree.sample_bytes},
                         {"scene_ms", ms(t1, t2) - prepare_ms},
                         {"shell_ms", *std::min_element(setup_times.begin(), setup_times.end())},
                         {"iso_change_ms", *std::min_element(iso_times.begin(), iso_times.end())},
                         {"iso_change_ms_median", median(iso_times)},
                         {"render_ms", *std::min_element(times.begin(), times.end())},
                         {"render_ms_median", median(times)},
                         {"composite_ms", *std::min_element(composite_times.begin(), composite_times.end())},
                         {"encode_ms", ms(t3, t4)},
                         {"repeat", opt.repeat},
                         {"simd", simd::name(simd::active())},
                         {"width", frame.width},
                         {"height", frame.height},
                         {"layers", frame.layers},
                         {"rays", st.rays},
                         {"hits", st.hits},
                         {"cells_visited", st.counters.cells_visited},
                         {"cells_skipped", st.counters.cells_skipped},
                         {"samples", st.counters.samples},
                         {"bisections", st.counters.bisections}};
  std::cout << j.dump() << std::endl;
}

void add_render_command(CLI::App& app) {
  auto opt = std::make_shared<RenderOptions>();
  CLI::App* cmd = app.add_subcommand("render", "Render iso-surfaces of a volume to PNG / EXR");
  cmd->add_option("--input", opt->input, "NIfTI / NRRD file or DICOM folder (default: head phantom)");
  cmd->add_option("--scene", opt->scene, "Scene JSON (default: anterior view of the whole volume)");
  cmd->add_option("--out", opt->out, "Shaded image (PNG)");
  cmd->add_option("--depth", opt->depth, "Depth of the nearest tissue, mm (EXR, channel Z)");
  cmd->add_option("--keep", opt->keep, "Keep the scene and the depth layers (EXR) in this folder, for isocast composite DIR");
  add_volume_choice(cmd, &opt->choice);
  cmd->add_flag("--stats", opt->stats, "Print one JSON line of timings and counters");
  cmd->add_option("--repeat", opt->repeat, "Render the frame N times (timings: best, median)")
      ->check(CLI::Range(1, 100000));
  cmd->add_option("--threads", opt->threads, "Worker threads (default: all cores)")
      ->check(CLI::Range(0, 1024));
  cmd->add_option("--iso", opt->iso, "Iso-value (replaces the first tissue's)");
  cmd->callback([opt] { run_render(*opt); });
}

}  // namespace

ISOCAST_COMMAND("render", add_render_command);

}  // namespace isocast::cli
