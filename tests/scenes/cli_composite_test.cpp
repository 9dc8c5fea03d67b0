// `isocast composite` end to end: keep layers, re-composite them with and
// without changes, against the same scenes rendered in-process from scratch.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "io/image_io.h"
#include "io/load.h"
#include "render/composite.h"
#include "render/filter.h"
#include "render/layers.h"
#include "render/scene_json.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;

void write(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }
std::string read(const fs::path& p) {
  std::ostringstream s;
  s << std::ifstream(p).rdbuf();
  return s.str();
}

// A CT-like ball (1000 HU inside r = 10, -1000 outside) saved as NIfTI.
fs::path ball(const fs::path& dir) {
  const int n = 32;
  std::vector<float> v(n * n * n);
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) {
        const double r = std::sqrt((i - 15.5) * (i - 15.5) + (j - 15.5) * (j - 15.5) + (k - 15.5) * (k - 15.5));
        v[i + n * (j + n * k)] = static_cast<float>(std::round(1000 * std::tanh(10 - r)));
      }
  const auto path = dir / "ball.nii.gz";
  save_volume(Volume::from_float_compact({n, n, n}, std::move(v)), path);
  return path;
}

nlohmann::json stats_of(const std::string& out) {
  const auto line = out.substr(out.find('{'));
  return nlohmann::json::parse(line.substr(0, line.find('\n')));
}

// The scene rendered from scratch in-process; *rays: what re-compositing
// the kept (uncut) layers would re-cast.
Image8 fresh(const Grid& grid, const Scene& kept, const Scene& final_scene, std::int64_t* rays) {
  const LayerRenderer kept_renderer(grid, kept);
  const LayerFrame f0 = kept_renderer.render();
  *rays = static_cast<std::int64_t>(missing_layers(f0, final_scene).size());
  const auto filter = make_filter(final_scene.filter);
  const Field field(grid, *filter);
  const LayerRenderer r(grid, final_scene);
  return Compositor(&field).composite(r.render(), final_scene);
}

int max_diff(const Image8& a, const Image8& b) {
  EXPECT_EQ(a.width, b.width);
  EXPECT_EQ(a.height, b.height);
  EXPECT_EQ(a.channels, b.channels);
  if (a.pixels.size() != b.pixels.size()) return 256;
  int m = 0;
  for (std::size_t i = 0; i < a.pixels.size(); ++i) m = std::max(m, std::abs(int(a.pixels[i]) - int(b.pixels[i])));
  return m;
}

TEST(CliComposite, KeepThenRecompositeMatchesFreshRenders) {
  const fs::path dir = testing::scratch_dir("cli_composite");
  const std::string exe = testing::isocast_exe().string();
  const fs::path input = ball(dir);
  write(dir / "scene.json", R"({"width": 40, "height": 40, "layers": 1,
      "tissues": [{"iso": 0, "hls": {"hue": 10, "saturation": 0.7}}]})");
  std::string out;
  ASSERT_EQ(testing::run(exe + " composite --input " + input.string() + " --scene " + (dir / "scene.json").string() +
                             " --keep " + (dir / "kept").string(), &out), 0) << out;
  const Scene kept = parse_scene(read(dir / "kept" / "scene.json"));
  const Grid grid = Grid::from_volume(load_volume(input));
  // No changes: the kept buffers (EXR, float32) give back the fresh image.
  ASSERT_EQ(testing::run(exe + " composite " + (dir / "kept").string() + " --out " + (dir / "a.png").string() + " --stats", &out), 0) << out;
  EXPECT_EQ(stats_of(out)["rays_cast"], 0);
  EXPECT_TRUE(stats_of(out)["composite_ms"].is_number());
  std::int64_t rays = 0;
  EXPECT_EQ(max_diff(read_png(dir / "a.png"), fresh(grid, kept, kept, &rays)), 0);
  // A cut through the centre removing the camera's half: the one kept
  // layer is gone wherever the ball was hit, so exactly those rays re-cast.
  const Vec3 c = grid.to_world.transform_point({15.5, 15.5, 15.5});
  const Vec3 towards_camera = normalize(kept.camera.position - kept.camera.look_at);
  std::ostringstream changes;
  changes << R"({"light": {"type": "directional", "direction": [0.3, 0.2, 1]}, "cut_planes": [{"point": [)" << c.x
          << ", " << c.y << ", " << c.z << R"(], "normal": [)" << towards_camera.x << ", " << towards_camera.y << ", "
          << towards_camera.z << R"(], "window": [-1000, 1000]}]})";
  write(dir / "changes.json", changes.str());
  ASSERT_EQ(testing::run(exe + " composite " + (dir / "kept").string() + " --changes " + (dir / "changes.json").string() +
                             " --out " + (dir / "b.png").string() + " --stats", &out), 0) << out;
  const Scene changed = apply_changes(kept, changes.str());
  const Image8 expected = fresh(grid, kept, changed, &rays);
  EXPECT_GT(rays, 100);
  EXPECT_EQ(stats_of(out)["rays_cast"], rays);
  EXPECT_LE(max_diff(read_png(dir / "b.png"), expected), 1);
}

TEST(CliComposite, BadInputsFailWithTheFileNamed) {
  const fs::path dir = testing::scratch_dir("cli_composite_bad");
  const std::string exe = testing::isocast_exe().string();
  std::string out;
  EXPECT_EQ(testing::run(exe + " composite " + (dir / "nothing").string() + " --out " + (dir / "x.png").string(), &out), 1);
  EXPECT_NE(out.find("scene.json"), std::string::npos) << out;
  write(dir / "bad.json", R"({"tissues": [{"iso": 1, "opacity": 2}]})");
  EXPECT_EQ(testing::run(exe + " composite --scene " + (dir / "bad.json").string() + " --keep " + (dir / "k").string(), &out), 1);
  EXPECT_NE(out.find("tissues[0].opacity"), std::string::npos) << out;
  EXPECT_EQ(testing::run(exe + " composite", &out), 1);
}

}  // namespace
}  // namespace isocast
