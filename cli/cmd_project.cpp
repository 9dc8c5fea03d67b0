// `isocast project`: MPR, MIP, MinIP or closest vessel projection of a
// volume (or the built-in head phantom) to a windowed grey PNG and/or the
// float values (EXR).
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "cli/command.h"
#include "cli/inputs.h"
#include "io/error.h"
#include "io/image_io.h"
#include "io/load.h"
#include "render/grid.h"
#include "render/projection.h"
#include "render/projection_json.h"
#include "samples/phantoms.h"

namespace isocast::cli {
namespace {

struct ProjectOptions {
  std::string input, spec, out, values;
  VolumeChoice choice;
  bool stats = false;
  int threads = 0;
};

const char* mode_name(ProjectionMode m) {
  switch (m) {
    case ProjectionMode::Mpr: return "mpr";
    case ProjectionMode::Mip: return "mip";
    case ProjectionMode::MinIp: return "minip";
    case ProjectionMode::Cvp: return "cvp";
  }
  return "?";
}

void run_project(const ProjectOptions& opt) {
  if (opt.out.empty() && opt.values.empty() && !opt.stats)
    throw std::invalid_argument("nothing to do: give --out, --values or --stats");
  // The spec's text first (a missing file fails before any loading), then the volume.
  const std::string spec_text = read_text(opt.spec, "projection spec");
  Volume volume = load_input(opt.input, opt.choice);
  const std::optional<Window> volume_window = volume.window;
  const bool monochrome1 = volume.invert_display;
  const Grid grid = Grid::from_volume(std::move(volume));  // takes the samples
  volume = Volume{};
  // Spec (errors name the spec file and the field), then the projection.
  ProjectionSpec spec;
  try {
    spec = parse_projection(spec_text, grid);
  } catch (const std::invalid_argument& e) {
    throw IoError(opt.spec, e.what());
  }
  const ProjectionResult result = project(grid, spec, opt.threads);
  const Window window = spec.window ? *spec.window : default_window(grid, volume_window);
  if (!opt.out.empty()) {
    Image8 grey = to_grey(result, window);
    if (monochrome1) invert_grey(grey);  // the values (--values) stay as stored
    write_png(grey, opt.out);
  }
  if (!opt.values.empty()) write_depth_exr(result.values, result.width, result.height, opt.values);
  if (!opt.stats) return;
  const ProjectionStats& st = result.stats;
  const nlohmann::json j{{"mode", mode_name(spec.mode)},
                         {"width", result.width},
                         {"height", result.height},
                         {"project_ms", st.ms},
                         {"rays", st.rays},
                         {"cells_visited", st.cells_visited},
                         {"cells_skipped", st.cells_skipped},
                         {"samples", st.samples},
                         {"window_center", window.center},
                         {"window_width", window.width}};
  std::cout << j.dump() << std::endl;
}

void add_project_command(CLI::App& app) {
  auto opt = std::make_shared<ProjectOptions>();
  CLI::App* cmd = app.add_subcommand("project", "MPR, MIP, MinIP or closest vessel projection to PNG / EXR");
  cmd->add_option("--input", opt->input, "NIfTI / NRRD file or DICOM folder (default: head phantom)");
  cmd->add_option("--spec", opt->spec, "Projection JSON (render/projection_json.h)")->required();
  cmd->add_option("--out", opt->out, "Windowed grey image (PNG; black where nothing is projected)");
  cmd->add_option("--values", opt->values,
                  "Projected values (float32 EXR, one channel named Z as the depth buffers; NaN: nothing)");
  add_volume_choice(cmd, &opt->choice);
  cmd->add_flag("--stats", opt->stats, "Print one JSON line of timings and counters");
  cmd->add_option("--threads", opt->threads, "Worker threads (default: all cores)")->check(CLI::Range(0, 1024));
  cmd->callback([opt] { run_project(*opt); });
}

}  // namespace

ISOCAST_COMMAND("project", add_project_command);

}  // namespace isocast::cli
