// `isocast project` end to end: the PNG and values EXR equal an in-process
// projection of the same volume and spec; --stats; errors name file and field.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "io/image_io.h"
#include "io/load.h"
#include "render/grid.h"
#include "render/projection.h"
#include "render/projection_json.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

std::string exe() { return testing::isocast_exe().string(); }

void write(const std::filesystem::path& p, const std::string& text) { std::ofstream(p) << text; }

// A 24^3 volume with a bright voxel and a ramp, saved as NIfTI.
std::filesystem::path volume_file(const std::filesystem::path& dir) {
  const int n = 24;
  std::vector<float> v(n * n * n);
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) v[i + n * (j + n * k)] = static_cast<float>(i + 2 * j + 3 * k);
  v[5 + n * (7 + n * 9)] = 900;
  const auto path = dir / "vol.nii.gz";
  save_volume(Volume::from_float_compact({n, n, n}, std::move(v)), path);
  return path;
}

void expect_same_values(const std::vector<float>& a, const std::vector<float>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t p = 0; p < a.size(); ++p) {
    if (std::isnan(b[p])) EXPECT_TRUE(std::isnan(a[p])) << p;
    else EXPECT_EQ(a[p], b[p]) << p;
  }
}

TEST(CliProject, WritesPngValuesAndStats) {
  const auto dir = testing::scratch_dir("cli_project");
  const auto vol = volume_file(dir);
  for (const std::string spec_text :
       {R"({"mode": "mip", "width": 40, "height": 30, "window": {"lo": 0, "hi": 900}})",
        R"({"mode": "mpr", "width": 32, "height": 32, "plane": {"orientation": "coronal", "pixel_mm": 0.75}})",
        R"({"mode": "cvp", "threshold": 100, "width": 20, "height": 20})"}) {
    write(dir / "spec.json", spec_text);
    std::string out;
    const std::string cmd = exe() + " project --input " + vol.string() + " --spec " + (dir / "spec.json").string() +
                            " --out " + (dir / "p.png").string() + " --values " + (dir / "p.exr").string() +
                            " --stats --threads 2";
    ASSERT_EQ(testing::run(cmd, &out), 0) << out;
    // The same projection in process.
    const Volume volume = load_volume(vol);
    const Grid grid = Grid::from_volume(volume);
    const ProjectionSpec spec = parse_projection(spec_text, grid);
    const ProjectionResult ref = project(grid, spec);
    int w = 0, h = 0;
    const std::vector<float> values = read_depth_exr(dir / "p.exr", &w, &h);
    EXPECT_EQ(w, spec.width);
    EXPECT_EQ(h, spec.height);
    expect_same_values(values, ref.values);
    const Image8 png = read_png(dir / "p.png");
    const Window window = spec.window ? *spec.window : default_window(grid, volume.window);
    EXPECT_EQ(png.pixels, to_grey(ref, window).pixels) << spec_text;
    // The stats line.
    const auto line = out.substr(out.find('{'));
    const nlohmann::json st = nlohmann::json::parse(line.substr(0, line.find('\n')));
    EXPECT_EQ(st["width"], spec.width);
    EXPECT_EQ(st["rays"], ref.stats.rays);
    EXPECT_EQ(st["cells_visited"], ref.stats.cells_visited);
    EXPECT_EQ(st["samples"], ref.stats.samples);
    EXPECT_EQ(st["window_center"], window.center);
  }
}

TEST(CliProject, DefaultsToTheHeadPhantom) {
  const auto dir = testing::scratch_dir("cli_project_default");
  write(dir / "spec.json", R"({"mode": "mip", "width": 24, "height": 24})");
  std::string out;
  ASSERT_EQ(testing::run(exe() + " project --spec " + (dir / "spec.json").string() + " --values " +
                             (dir / "v.exr").string(),
                         &out),
            0)
      << out;
  const Grid grid = Grid::from_volume(make_phantom("head"));
  const ProjectionResult ref = project(grid, parse_projection(R"({"mode": "mip", "width": 24, "height": 24})", grid));
  int w = 0, h = 0;
  expect_same_values(read_depth_exr(dir / "v.exr", &w, &h), ref.values);
}

TEST(CliProject, ErrorsNameTheFileAndField) {
  const auto dir = testing::scratch_dir("cli_project_errors");
  const auto spec = dir / "bad.json";
  write(spec, R"({"mode": "mip", "slab": {"near": 5, "far": 1}})");
  std::string out;
  const std::string input = " --input " + volume_file(dir).string();
  EXPECT_NE(testing::run(exe() + " project" + input + " --spec " + spec.string() + " --stats", &out), 0);
  EXPECT_NE(out.find(spec.string() + ": slab.far:"), std::string::npos) << out;
  EXPECT_NE(testing::run(exe() + " project --spec " + (dir / "missing.json").string() + " --stats", &out), 0);
  EXPECT_NE(out.find("missing.json"), std::string::npos) << out;
  write(spec, R"({"mode": "mip"})");
  EXPECT_NE(testing::run(exe() + " project" + input + " --spec " + spec.string(), &out), 0);
  EXPECT_NE(out.find("nothing to do"), std::string::npos) << out;
}

}  // namespace
}  // namespace isocast
