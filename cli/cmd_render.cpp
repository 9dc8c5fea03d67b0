// `isocast render`: load a volume (or the built-in head phantom), render a
// scene and write the shaded PNG and/or the depth EXR.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "cli/command.h"
#include "io/error.h"
#include "io/image_io.h"
#include "io/load.h"
#include "render/grid.h"
#include "render/renderer.h"
#include "render/scene_json.h"
#include "render/shading.h"
#include "samples/phantoms.h"

namespace isocast::cli {
namespace {

struct RenderOptions {
  std::string input, scene, out, depth, series;
  bool stats = false;
  int repeat = 1;
  int threads = 0;
  double iso = std::nan("");
};

using Clock = std::chrono::steady_clock;
double ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

// The built-in default: the head phantom, or the first phantom there is.
Volume builtin_volume() {
  for (const PhantomInfo& p : phantom_list())
    if (p.name == "head") return make_phantom("head");
  return make_phantom(phantom_list().at(0).name);
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError(path, "cannot open the scene file");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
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
    s = parse_scene(read_text(opt.scene), base);
  } catch (const std::invalid_argument& e) {
    throw IoError(opt.scene, e.what());
  }
  if (have_iso) s.tissues[0].iso = static_cast<float>(opt.iso);
  return s;
}

// The nearest depth over all tissues (what the PNG shows).
std::vector<float> nearest_depth(const Frame& frame) {
  std::vector<float> d(frame.tissues.at(0).depth);
  for (const TissueBuffers& t : frame.tissues)
    for (std::size_t i = 0; i < d.size(); ++i) d[i] = std::min(d[i], t.depth[i]);
  return d;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void run_render(const RenderOptions& opt) {
  if (opt.out.empty() && opt.depth.empty() && !opt.stats)
    throw std::invalid_argument("nothing to do: give --out, --depth or --stats");
  // Load.
  const auto t0 = Clock::now();
  Volume volume;
  if (opt.input.empty()) {
    volume = builtin_volume();
  } else {
    LoadOptions load;
    if (!opt.series.empty()) load.series_uid = opt.series;
    volume = load_volume(opt.input, load);
  }
  const Grid grid = Grid::from_volume(volume);
  volume = Volume{};
  const auto t1 = Clock::now();
  // Scene, filter and shells.
  const Scene scene = make_scene(opt, grid);
  const Renderer renderer(grid, scene);
  // Render, N times when asked: the best and the median.
  std::vector<double> times;
  Frame frame;
  for (int i = 0; i < opt.repeat; ++i) {
    frame = renderer.render(opt.threads);
    times.push_back(frame.stats.render_ms);
  }
  // Encode.
  const auto t2 = Clock::now();
  if (!opt.out.empty()) write_png(shade(frame, renderer), opt.out);
  if (!opt.depth.empty()) write_depth_exr(nearest_depth(frame), frame.width, frame.height, opt.depth);
  const auto t3 = Clock::now();
  if (!opt.stats) return;
  const RenderStats& st = frame.stats;
  const nlohmann::json j{{"load_ms", ms(t0, t1)},
                         {"shell_ms", renderer.shell_ms()},
                         {"render_ms", *std::min_element(times.begin(), times.end())},
                         {"render_ms_median", median(times)},
                         {"encode_ms", ms(t2, t3)},
                         {"repeat", opt.repeat},
                         {"width", frame.width},
                         {"height", frame.height},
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
  cmd->add_option("--series", opt->series, "DICOM SeriesInstanceUID, when the folder holds several");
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
