// `isocast composite` end to end: keep layers, re-composite them with and
// without changes, against the same scenes rendered in-process from scratch.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <sys/stat.h>

#include <algorithm>
#include <cmath>
#include <cstring>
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

// The RGB of a premultiplied RGBA image (what `isocast render` writes).
Image8 rgb_of(const Image8& rgba) {
  Image8 out = rgba;
  out.channels = 3;
  out.pixels.clear();
  for (std::size_t p = 0; p < rgba.pixels.size() / 4; ++p)
    for (int c = 0; c < 3; ++c) out.pixels.push_back(rgba.pixels[4 * p + c]);
  return out;
}

std::vector<std::string> files_in(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

// `isocast render` honours every compositing field (opacity, layers, HLS,
// light, cut planes with an MPR face): its PNG is the in-process deferred
// pipeline's image; --keep writes exactly what `composite --keep` writes,
// and re-compositing that folder without changes gives the same image.
TEST(CliRender, HonoursTheSceneAndKeepsWhatCompositeKeeps) {
  const fs::path dir = testing::scratch_dir("cli_render_keep");
  const std::string exe = testing::isocast_exe().string();
  const fs::path input = ball(dir);
  const std::string scene_text = R"({"width": 40, "height": 36, "layers": 2,
      "tissues": [{"iso": 0, "color": [1, 0.8, 0.6], "opacity": 0.4},
                  {"iso": 900, "hls": {"hue": 200, "saturation": 0.8}, "shading": {"specular": 0.6, "exponent": 20}}],
      "light": {"type": "directional", "direction": [0.3, 0.4, 1]},
      "cut_planes": [{"point": [15.5, 15.5, 20], "normal": [0, 0, 1], "window": [-1000, 1000]}]})";
  write(dir / "scene.json", scene_text);
  std::string out;
  ASSERT_EQ(testing::run(exe + " render --input " + input.string() + " --scene " + (dir / "scene.json").string() +
                             " --out " + (dir / "r.png").string() + " --keep " + (dir / "r").string() + " --stats",
                         &out), 0) << out;
  const nlohmann::json st = stats_of(out);
  EXPECT_EQ(st["layers"], 2);
  EXPECT_TRUE(st["composite_ms"].is_number());
  const Scene scene = parse_scene(read(dir / "r" / "scene.json"));
  const Grid grid = Grid::from_volume(load_volume(input));
  std::int64_t rays = 0;
  const Image8 expected = fresh(grid, scene, scene, &rays);
  EXPECT_EQ(rays, 0);
  const Image8 png = read_png(dir / "r.png");
  EXPECT_EQ(max_diff(png, rgb_of(expected)), 0);
  // The fields count: the same scene with the outer tissue opaque and no
  // cut is another image.
  Scene plain = scene;
  plain.tissues[0].opacity = 1;
  plain.cut_planes.clear();
  EXPECT_GT(max_diff(png, rgb_of(fresh(grid, plain, plain, &rays))), 40);
  // One writer: composite --keep of the same scene writes the same files,
  // the same JSON and the same floats (the EXR headers carry a date).
  ASSERT_EQ(testing::run(exe + " composite --input " + input.string() + " --scene " + (dir / "scene.json").string() +
                             " --keep " + (dir / "c").string(), &out), 0) << out;
  const std::vector<std::string> names = files_in(dir / "r");
  EXPECT_EQ(names, files_in(dir / "c"));
  EXPECT_EQ(names.size(), 2 + 2 * (2 * 4 + 3));  // scene, keep; per tissue 2 layers x (depth, n_xyz), count, known
  for (const std::string& n : names) {
    if (n.ends_with(".json")) {
      EXPECT_EQ(read(dir / "r" / n), read(dir / "c" / n)) << n;
      continue;
    }
    int w = 0, h = 0, w2 = 0, h2 = 0;
    const std::vector<float> a = read_depth_exr(dir / "r" / n, &w, &h), b = read_depth_exr(dir / "c" / n, &w2, &h2);
    EXPECT_EQ(w, 40);
    EXPECT_EQ(h, 36);
    ASSERT_EQ(a.size(), b.size()) << n;
    EXPECT_EQ(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)), 0) << n;
  }
  // Re-compositing the kept folder without changes: the render's image (an
  // RGBA PNG keeps unassociated alpha, so a semi-transparent pixel read back
  // premultiplied may differ by one level).
  ASSERT_EQ(testing::run(exe + " composite " + (dir / "r").string() + " --out " + (dir / "a.png").string(), &out), 0)
      << out;
  EXPECT_LE(max_diff(rgb_of(read_png(dir / "a.png")), png), 1);
}

// A kept folder records its input's identity: once the input is replaced
// (another volume renamed over it), or rewritten in place keeping its size
// and modification time, composite refuses the folder, naming the file and
// the change, and writes no image.
TEST(CliComposite, RefusesAKeptFolderWhoseInputChanged) {
  const fs::path dir = testing::scratch_dir("cli_composite_identity");
  const std::string exe = testing::isocast_exe().string();
  const fs::path input = ball(dir);
  write(dir / "scene.json", R"({"width": 24, "height": 24, "tissues": [{"iso": 0}]})");
  std::string out;
  ASSERT_EQ(testing::run(exe + " render --input " + input.string() + " --scene " + (dir / "scene.json").string() +
                             " --keep " + (dir / "kept").string(), &out), 0) << out;
  ASSERT_EQ(testing::run(exe + " composite " + (dir / "kept").string() + " --out " + (dir / "a.png").string(), &out), 0)
      << out;
  // Rewritten in place with other bytes of the same size, mtime set back.
  struct stat before {};
  ASSERT_EQ(::stat(input.c_str(), &before), 0);
  std::string bytes = read(input);
  bytes[bytes.size() / 2] ^= 0x5a;
  {
    std::ofstream rewrite(input, std::ios::binary | std::ios::in | std::ios::out);
    rewrite.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  }
  const timespec times[2] = {{0, UTIME_OMIT}, before.st_mtim};
  ASSERT_EQ(::utimensat(AT_FDCWD, input.c_str(), times, 0), 0);
  struct stat after {};
  ASSERT_EQ(::stat(input.c_str(), &after), 0);
  ASSERT_EQ(after.st_size, before.st_size);
  ASSERT_EQ(after.st_ino, before.st_ino);
  ASSERT_EQ(after.st_mtim.tv_nsec, before.st_mtim.tv_nsec);
  EXPECT_EQ(testing::run(exe + " composite " + (dir / "kept").string() + " --out " + (dir / "b.png").string(), &out), 1)
      << out;
  EXPECT_NE(out.find("ball.nii.gz"), std::string::npos) << out;
  EXPECT_NE(out.find("ctime"), std::string::npos) << out;
  EXPECT_NE(out.find("changed since"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(dir / "b.png"));
  // The original bytes back (in place): still another write, still refused.
  bytes[bytes.size() / 2] ^= 0x5a;
  {
    std::ofstream rewrite(input, std::ios::binary | std::ios::in | std::ios::out);
    rewrite.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  }
  EXPECT_EQ(testing::run(exe + " composite " + (dir / "kept").string() + " --out " + (dir / "b.png").string(), &out), 1)
      << out;
  // Kept again: accepted; then another volume renamed over the input.
  ASSERT_EQ(testing::run(exe + " composite --input " + input.string() + " --keep " + (dir / "kept2").string(), &out), 0)
      << out;
  ASSERT_EQ(testing::run(exe + " composite " + (dir / "kept2").string() + " --out " + (dir / "c.png").string(), &out), 0)
      << out;
  save_volume(Volume::from_float_compact({8, 8, 8}, std::vector<float>(512, 5.0f)), input);
  EXPECT_EQ(testing::run(exe + " composite " + (dir / "kept2").string() + " --out " + (dir / "d.png").string(), &out), 1)
      << out;
  EXPECT_NE(out.find("ball.nii.gz"), std::string::npos) << out;
  EXPECT_NE(out.find("inode"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(dir / "d.png"));
  // Gone altogether.
  fs::remove(input);
  EXPECT_EQ(testing::run(exe + " composite " + (dir / "kept2").string() + " --out " + (dir / "d.png").string(), &out), 1)
      << out;
  EXPECT_NE(out.find("missing"), std::string::npos) << out;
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
