// `isocast render` end to end: PNG, depth EXR, --stats, errors.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "io/image_io.h"
#include "io/load.h"
#include "tests/common/testing.h"

namespace isocast {
namespace {

std::string exe() { return testing::isocast_exe().string(); }

void write(const std::filesystem::path& p, const std::string& text) { std::ofstream(p) << text; }

// A small CT-like ball (1000 HU inside, -1000 outside) saved as NIfTI.
std::filesystem::path ball(const std::filesystem::path& dir) {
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

TEST(CliRender, WritesPngDepthAndStats) {
  const auto dir = testing::scratch_dir("cli_render");
  write(dir / "scene.json", R"({"width": 64, "height": 48, "tissues": [{"iso": 400, "name": "bone"}],
                                "accuracy": {"epsilon_mm": 0.01}})");
  std::string out;
  const std::string cmd = exe() + " render --input " + ball(dir).string() + " --scene " + (dir / "scene.json").string() + " --out " +
                          (dir / "a.png").string() + " --depth " + (dir / "a.exr").string() +
                          " --stats --repeat 3 --threads 2";
  ASSERT_EQ(testing::run(cmd, &out), 0) << out;
  const Image8 png = read_png(dir / "a.png");
  EXPECT_EQ(png.width, 64);
  EXPECT_EQ(png.height, 48);
  int w = 0, h = 0;
  const std::vector<float> depth = read_depth_exr(dir / "a.exr", &w, &h);
  ASSERT_EQ(w, 64);
  ASSERT_EQ(h, 48);
  // The stats line: one JSON object whose hits match the depth buffer.
  const auto line = out.substr(out.find('{'));
  const nlohmann::json st = nlohmann::json::parse(line.substr(0, line.find('\n')));
  std::int64_t hits = 0;
  for (std::size_t p = 0; p < depth.size(); ++p) {
    const bool hit = std::isfinite(depth[p]);
    hits += hit;
    // Shaded where hit, black background elsewhere.
    const int sum = png.pixels[3 * p] + png.pixels[3 * p + 1] + png.pixels[3 * p + 2];
    if (!hit) {
      EXPECT_EQ(sum, 0);
    }
  }
  EXPECT_GT(hits, 64 * 48 / 10);
  EXPECT_EQ(st.at("hits").get<std::int64_t>(), hits);
  EXPECT_EQ(st.at("rays").get<std::int64_t>(), 64 * 48);
  for (const char* key : {"load_ms", "shell_ms", "render_ms", "render_ms_median", "encode_ms"})
    EXPECT_GE(st.at(key).get<double>(), 0) << key;
  EXPECT_LE(st.at("render_ms").get<double>(), st.at("render_ms_median").get<double>());
  EXPECT_GT(st.at("samples").get<std::int64_t>(), 0);
  EXPECT_GT(st.at("bisections").get<std::int64_t>(), 0);
  // The kernels' SIMD level, capped by ISOCAST_SIMD (the same image).
  const std::string simd = st.at("simd").get<std::string>();
  EXPECT_TRUE(simd == "sse2" || simd == "avx2") << simd;
  ASSERT_EQ(testing::run("ISOCAST_SIMD=sse2 " + cmd, &out), 0) << out;
  EXPECT_NE(out.find("\"simd\":\"sse2\""), std::string::npos) << out;
  EXPECT_EQ(read_png(dir / "a.png").pixels, png.pixels);
  // --iso replaces the tissue's iso-value: nothing above the maximum.
  ASSERT_EQ(testing::run(cmd + " --iso 100000", &out), 0) << out;
  for (float d : read_depth_exr(dir / "a.exr", &w, &h)) EXPECT_TRUE(std::isinf(d));
}

TEST(CliRender, ErrorsNameTheProblem) {
  const auto dir = testing::scratch_dir("cli_render_errors");
  write(dir / "bad.json", R"({"tissues": [{"iso": 1}], "camera": {"projection": "perspective", "fov_deg": 200}})");
  std::string out;
  EXPECT_EQ(testing::run(exe() + " render --input " + ball(dir).string() + " --scene " +
                             (dir / "bad.json").string() + " --stats", &out), 1);
  EXPECT_NE(out.find("camera.fov_deg: must be in (0, 180)"), std::string::npos) << out;
  EXPECT_EQ(testing::run(exe() + " render --input " + (dir / "missing.nii").string() + " --stats", &out), 1);
  EXPECT_NE(out.find("missing.nii"), std::string::npos) << out;
  EXPECT_EQ(testing::run(exe() + " render", &out), 1);
  EXPECT_NE(out.find("nothing to do"), std::string::npos) << out;
}

}  // namespace
}  // namespace isocast
