// `isocast bench`: the speed-accuracy trade-off of iso-surface volume
// rendering against fixed-step ray casting (Bosma 2000, section 4.3 and
// table 7.1), measured in one run on one dataset. Every method's depth is
// compared with the exact trilinear solution (exact mode, epsilon 1e-6 mm).
// Prints a table, writes CSV and an SVG chart (error against time).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "cli/command.h"
#include "cli/inputs.h"
#include "cli/svg_chart.h"
#include "io/error.h"
#include "io/load.h"
#include "render/filter.h"
#include "render/grid.h"
#include "render/pipeline.h"
#include "render/range_tree.h"
#include "render/scene.h"
#include "render/shell.h"
#include "samples/phantoms.h"

namespace isocast::cli {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point a) {
  return std::chrono::duration<double, std::milli>(Clock::now() - a).count();
}

struct BenchOptions {
  std::string input, csv, svg, name;
  VolumeChoice choice;
  double iso = std::nan("");
  std::vector<int> sizes{256, 512, 1024};
  std::vector<std::string> projections{"orthographic", "perspective"};
  std::vector<double> eps_voxels{0.1, 0.01, 0.001};
  std::vector<double> steps{1.0, 0.5, 0.1};
  int repeat = 5;
  int threads = 0;
};

struct Timing {
  double best = 0, median = 0;
};

template <class F>
Timing time_it(int repeat, F&& f) {
  // Slow configurations (fixed-step at s = 0.1 on 1024x1024) stop repeating
  // once they have used a few seconds.
  std::vector<double> t;
  double total = 0;
  for (int r = 0; r < std::max(1, repeat) && (r < 1 || total < 3000); ++r) {
    const auto t0 = Clock::now();
    f();
    t.push_back(ms_since(t0));
    total += t.back();
  }
  std::sort(t.begin(), t.end());
  return {t.front(), t[t.size() / 2]};
}

struct ErrorStats {
  double mean = 0, p99 = 0, max = 0;  // voxels
  std::int64_t compared = 0, misses = 0, extras = 0;
};

// Depth error against the reference, in voxels (of the smallest spacing).
ErrorStats depth_error(const std::vector<float>& depth, const std::vector<float>& ref, double voxel) {
  ErrorStats e;
  std::vector<double> err;
  err.reserve(depth.size());
  for (std::size_t i = 0; i < depth.size(); ++i) {
    const bool a = std::isfinite(depth[i]), b = std::isfinite(ref[i]);
    if (a && b) err.push_back(std::abs(static_cast<double>(depth[i]) - ref[i]) / voxel);
    else if (b) ++e.misses;
    else if (a) ++e.extras;
  }
  e.compared = static_cast<std::int64_t>(err.size());
  if (err.empty()) return e;
  double sum = 0;
  for (double x : err) sum += x;
  e.mean = sum / err.size();
  e.max = *std::max_element(err.begin(), err.end());
  const std::size_t k = std::min(err.size() - 1, static_cast<std::size_t>(0.99 * err.size()));
  std::nth_element(err.begin(), err.begin() + k, err.end());
  e.p99 = err[k];
  return e;
}

struct Row {
  std::string projection, method, param;
  int size = 0;
  Timing time;     // the cast of the layers (one layer)
  Timing iso_change;  // new scene -> image: skips from the tree, cast, composite
  ErrorStats error;
  double samples_per_ray = 0, cells_per_ray = 0;
};

Scene scene_for(const Grid& grid, float iso, int size, const std::string& projection) {
  Scene s = default_scene(grid, iso);
  s.width = s.height = size;
  // An oblique view (30 degrees azimuth, 20 elevation from anterior): rays
  // along grid lines would make every method exact (trilinear is linear
  // along an axis), which measures nothing.
  {
    const double az = 30 * M_PI / 180, el = 20 * M_PI / 180;
    const double dist = length(s.camera.look_at - s.camera.position);
    const Vec3 dir{std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), -std::sin(el)};
    s.camera.position = s.camera.look_at - dir * dist;
    // Fit the box's bounding sphere.
    const Vec3 diag = grid.to_world.transform_vector({grid.nx - 1.0, grid.ny - 1.0, grid.nz - 1.0});
    s.camera.height_mm = 1.02 * length(diag);
  }
  if (projection == "perspective") {
    // Same camera, a field of view that fits the grid box's nearest face.
    const double dist = length(s.camera.look_at - s.camera.position);
    const double half = 0.5 * s.camera.height_mm;
    s.camera.projection = Projection::Perspective;
    s.camera.fov_deg = 2 * std::atan(half / std::max(1e-3, dist * 0.6)) * 180 / M_PI;
  } else if (projection != "orthographic") {
    throw std::invalid_argument("--projections: unknown projection '" + projection + "'");
  }
  return s;
}

// Through the pipeline the CLI and the tests use (render/pipeline.h): the
// frame time is the cast of the layers by the scene's renderer; the iso
// change everything from a new scene to its image (LayerRenderer from the
// prepared tree, cast, composite).
Row measure(Pipeline& pipeline, const Scene& scene, const std::vector<float>& ref, double voxel,
            const BenchOptions& opt, std::string method, std::string param) {
  std::unique_ptr<LayerRenderer> renderer = pipeline.layers(scene);
  LayerFrame frame = renderer->render(opt.threads);  // warm-up, and the frame measured for error
  Row row;
  row.method = std::move(method);
  row.param = std::move(param);
  row.size = scene.width;
  row.time = time_it(opt.repeat, [&] { frame = renderer->render(opt.threads); });
  Image8 image;
  if (scene.traversal.method == Method::Iso)  // fixed-step: no structure to reuse
    row.iso_change = time_it(opt.repeat, [&] { pipeline.render(scene, &image, opt.threads); });
  row.error = depth_error(frame.tissues[0].depth, ref, voxel);
  const double rays = std::max<std::int64_t>(1, frame.stats.rays);
  row.samples_per_ray = frame.stats.counters.samples / rays;
  row.cells_per_ray = frame.stats.counters.cells_visited / rays;
  return row;
}

std::string fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

int run_bench(const BenchOptions& opt) {
  // Load the dataset.
  auto t0 = Clock::now();
  Volume volume;
  std::string dataset = opt.name;
  if (opt.input.empty()) {
    volume = make_phantom("head");
    if (dataset.empty()) dataset = "head phantom";
  } else {
    volume = load_volume(opt.input, load_options(opt.input, opt.choice));
    if (dataset.empty()) dataset = opt.input;
  }
  const auto grid_ptr = std::make_shared<const Grid>(Grid::from_volume(std::move(volume)));  // takes the samples
  const Grid& grid = *grid_ptr;
  Pipeline pipeline(grid_ptr);
  const double load_ms = ms_since(t0);
  const float iso = std::isnan(opt.iso) ? default_iso(grid) : static_cast<float>(opt.iso);
  const Vec3 sp = volume.spacing();
  const double voxel = std::min({sp.x, sp.y, sp.z});
  std::printf("isocast bench: %s, %dx%dx%d, spacing %.4g x %.4g x %.4g mm, iso %g, load %.0f ms\n",
              dataset.c_str(), grid.nx, grid.ny, grid.nz, sp.x, sp.y, sp.z, iso, load_ms);
  std::printf("errors in voxels of %.4g mm against the exact trilinear solution\n\n", voxel);

  // Shell build against one plain pass over the samples (memory bandwidth).
  auto trilinear = make_filter(FilterSpec{});
  float lo = 0, hi = 0;
  const Timing plain = time_it(opt.repeat, [&] {
    grid.visit([&](const auto* v) {
      const auto mm = std::minmax_element(v, v + grid.size());
      lo = *mm.first;
      hi = *mm.second;
    });
  });
  ShellStats shell_stats;
  const Timing shell = time_it(opt.repeat, [&] { shell_stats = Shell::build(grid, *trilinear, {iso}).stats(); });
  std::printf("shell (trilinear, one iso): %.2f ms best, %.2f ms median, %.1f MB, %.2f%% of cells; "
              "plain min/max pass %.2f ms (range %g..%g): ratio %.2f\n",
              shell.best, shell.median, shell_stats.bytes / 1e6,
              100.0 * shell_stats.cells_in_shell / std::max<std::int64_t>(1, shell_stats.cells),
              plain.best, lo, hi, shell.best / std::max(1e-9, plain.best));
  // The per-volume structure the frames use (built once per filter).
  RangeTreeStats tree_stats;
  const Timing tree = time_it(opt.repeat, [&] { tree_stats = RangeTree::build(grid, *trilinear).stats(); });
  std::printf("range tree (trilinear, per volume, every iso): %.2f ms best, %.2f ms median, %.3f MB = %.2f%% "
              "of the samples, %d levels; ratio to the plain pass %.2f\n\n",
              tree.best, tree.median, tree_stats.bytes / 1e6,
              100.0 * tree_stats.bytes / std::max<std::int64_t>(1, tree_stats.sample_bytes), tree_stats.levels,
              tree.best / std::max(1e-9, plain.best));
  pipeline.prepare(FilterSpec{});

  std::vector<Row> rows;
  std::printf("%-12s %5s %-10s %7s %10s %10s %10s %10s %10s %10s %7s %7s %8s\n", "projection", "size",
              "method", "param", "best_ms", "median_ms", "iso_ms", "mean_err", "p99_err", "max_err", "misses",
              "extras", "smp/ray");
  auto print = [](const Row& r) {
    std::printf("%-12s %5d %-10s %7s %10.2f %10.2f %10.2f %10.2e %10.2e %10.2e %7lld %7lld %8.1f\n",
                r.projection.c_str(), r.size, r.method.c_str(), r.param.c_str(), r.time.best,
                r.time.median, r.iso_change.best, r.error.mean, r.error.p99, r.error.max,
                static_cast<long long>(r.error.misses), static_cast<long long>(r.error.extras),
                r.samples_per_ray);
    std::fflush(stdout);
  };
  for (const std::string& proj : opt.projections) {
    for (int size : opt.sizes) {
      const Scene base = scene_for(grid, iso, size, proj);
      // The reference: exact trilinear roots, bisected to 1e-6 mm.
      Scene exact = base;
      exact.traversal.exact = true;
      exact.traversal.accuracy = Accuracy{-1, 1e-6};
      std::vector<float> ref;
      ref = pipeline.layers(exact)->render(opt.threads).tissues[0].depth;
      {
        Row row = measure(pipeline, exact, ref, voxel, opt, "exact", "1e-6mm");
        row.projection = proj;
        print(row);
        rows.push_back(row);
      }
      for (double e : opt.eps_voxels) {
        Scene s = base;
        s.traversal.accuracy = Accuracy{-1, e * voxel};
        Row row = measure(pipeline, s, ref, voxel, opt, "isocast", fmt("%g", e));
        row.projection = proj;
        print(row);
        rows.push_back(row);
      }
      for (double step : opt.steps) {
        Scene s = base;
        s.traversal.method = Method::FixedStep;
        s.traversal.step_voxels = step;
        Row row = measure(pipeline, s, ref, voxel, opt, "fixed-step", fmt("%g", step));
        row.projection = proj;
        print(row);
        rows.push_back(row);
      }
    }
  }

  // The targets of the renderer issue, as ratios measured in this run.
  auto find = [&](const std::string& proj, int size, const std::string& method,
                  const std::string& param) -> const Row* {
    for (const Row& r : rows)
      if (r.projection == proj && r.size == size && r.method == method && r.param == param) return &r;
    return nullptr;
  };
  std::printf("\n");
  for (const std::string& proj : opt.projections)
    for (int size : opt.sizes) {
      const Row* iso3 = find(proj, size, "isocast", "0.001");
      const Row* fs01 = find(proj, size, "fixed-step", "0.1");
      const Row* fs1 = find(proj, size, "fixed-step", "1");
      if (!iso3) continue;
      std::printf("%s %dx%d: isocast eps 0.001 voxel %.2f ms, iso change %.2f ms", proj.c_str(), size, size,
                  iso3->time.best, iso3->iso_change.best);
      if (fs01)
        std::printf("; %.1fx faster than fixed-step s=0.1 (p99 %.2e vs %.2e)",
                    fs01->time.best / iso3->time.best, iso3->error.p99, fs01->error.p99);
      if (fs1)
        std::printf("; %.1fx faster than fixed-step s=1 (p99 %.2e vs %.2e)",
                    fs1->time.best / iso3->time.best, iso3->error.p99, fs1->error.p99);
      std::printf("\n");
    }

  if (!opt.csv.empty()) {
    std::ofstream out(opt.csv);
    if (!out) throw IoError(opt.csv, "cannot write the CSV file");
    out << "dataset,projection,size,method,param,best_ms,median_ms,mean_err_vox,p99_err_vox,"
           "max_err_vox,compared,misses,extras,samples_per_ray,cells_per_ray,iso_change_ms\n";
    for (const Row& r : rows)
      out << '"' << dataset << "\"," << r.projection << ',' << r.size << ',' << r.method << ','
          << r.param << ',' << r.time.best << ',' << r.time.median << ',' << r.error.mean << ','
          << r.error.p99 << ',' << r.error.max << ',' << r.error.compared << ',' << r.error.misses
          << ',' << r.error.extras << ',' << r.samples_per_ray << ',' << r.cells_per_ray << ','
          << r.iso_change.best << '\n';
    out << "\"" << dataset << "\",shell,0,shell-build,trilinear," << shell.best << ','
        << shell.median << ",,,,,,,,,\n";
    out << "\"" << dataset << "\",tree,0,range-tree,trilinear," << tree.best << ',' << tree.median
        << ",,,,,,,,,\n";
    out << "\"" << dataset << "\",shell,0,plain-pass,minmax," << plain.best << ',' << plain.median
        << ",,,,,,,,,\n";
  }
  if (!opt.svg.empty()) {
    // One curve per method (mean error solid, p99 dashed) at the largest
    // size of the first projection.
    const std::string proj = opt.projections.front();
    const int size = opt.sizes.back();
    Chart chart;
    chart.title = "Depth error against render time, " + dataset + ", " + proj + " " +
                  std::to_string(size) + "x" + std::to_string(size);
    chart.x_label = "render time per frame (ms, best of " + std::to_string(opt.repeat) + ")";
    chart.y_label = "depth error vs exact trilinear (voxels)";
    const char* colors[] = {"#1f77b4", "#d62728"};
    int c = 0;
    for (const char* method : {"isocast", "fixed-step"}) {
      ChartSeries mean{std::string(method) + " mean", colors[c], false, {}, {}, {}};
      ChartSeries p99{std::string(method) + " p99", colors[c], true, {}, {}, {}};
      for (const Row& r : rows)
        if (r.projection == proj && r.size == size && r.method == method) {
          mean.x.push_back(r.time.best);
          mean.y.push_back(r.error.mean);
          mean.labels.push_back((std::string(method) == "isocast" ? "eps " : "s ") + r.param);
          p99.x.push_back(r.time.best);
          p99.y.push_back(r.error.p99);
        }
      chart.series.push_back(mean);
      chart.series.push_back(p99);
      ++c;
    }
    std::ofstream out(opt.svg);
    if (!out) throw IoError(opt.svg, "cannot write the SVG file");
    out << chart_to_svg(chart);
  }
  return 0;
}

void add_bench_command(CLI::App& app) {
  auto opt = std::make_shared<BenchOptions>();
  CLI::App* sub = app.add_subcommand(
      "bench", "Measure render time against depth error: isocast vs fixed-step ray casting");
  sub->add_option("--input", opt->input, "Volume to render (default: the head phantom)");
  add_volume_choice(sub, &opt->choice);
  sub->add_option("--name", opt->name, "Dataset name for the table and CSV");
  sub->add_option("--iso", opt->iso, "Iso-value (default: 400 HU when in range)");
  sub->add_option("--sizes", opt->sizes, "Image sizes (square)")->delimiter(',');
  sub->add_option("--projections", opt->projections, "orthographic, perspective")->delimiter(',');
  sub->add_option("--eps", opt->eps_voxels, "isocast epsilons (voxels)")->delimiter(',');
  sub->add_option("--steps", opt->steps, "fixed-step steps (voxels)")->delimiter(',');
  sub->add_option("--repeat", opt->repeat, "Timed renders per configuration")->check(CLI::Range(1, 1000));
  sub->add_option("--threads", opt->threads, "Render threads (0: all cores)");
  sub->add_option("--csv", opt->csv, "Write the table as CSV");
  sub->add_option("--svg", opt->svg, "Write the error-against-time chart as SVG");
  sub->callback([opt] { exit_code() = run_bench(*opt); });
}

}  // namespace
ISOCAST_COMMAND("bench", add_bench_command);
}  // namespace isocast::cli
