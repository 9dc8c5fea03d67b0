// Shading tables (ch. 8.4) against the closed-form Phong, HLS colour with
// the adapted saturation (ch. 8.5.2), and the scene's compositing fields.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>

#include "render/colour.h"
#include "render/scene_json.h"
#include "render/shading_tables.h"

namespace isocast {
namespace {

double angle(const Vec3& a, const Vec3& b) { return std::acos(std::clamp(dot(a, b), -1.0, 1.0)); }

Vec3 random_unit(std::mt19937& rng) {
  std::normal_distribution<double> g;
  for (;;) {
    const Vec3 v{g(rng), g(rng), g(rng)};
    if (length(v) > 1e-6) return normalize(v);
  }
}

// N.L is 1-Lipschitz and beta 2-Lipschitz in the normal's angle (R turns by
// twice the normal), and bilinear weights are a convex combination of the
// cell's four nodes: so the table is off by at most delta and 2 delta, delta
// the largest angle from the normal to its cell's nodes.
TEST(ShadingTable, MatchesClosedFormWithinCellAngle) {
  std::mt19937 rng(7);
  double worst_delta = 0;
  for (int light = 0; light < 4; ++light) {
    const Vec3 l = random_unit(rng), o = light == 0 ? l : random_unit(rng);
    const ShadingTable table(l, o);
    for (int i = 0; i < 4000; ++i) {
      const Vec3 n = random_unit(rng);
      int iu, iv;
      double fu, fv;
      ShadingTable::cell_of(n, &iu, &iv, &fu, &fv);
      double delta = 0;
      for (int c = 0; c < 4; ++c) delta = std::max(delta, angle(n, ShadingTable::node_normal(iu + (c & 1), iv + (c >> 1))));
      worst_delta = std::max(worst_delta, delta);
      const NormalShade exact = shade_normal(n, l, o);
      const NormalShade got = table.lookup(n);
      ASSERT_LE(std::abs(got.ndotl - exact.ndotl), delta + 1e-5) << i;
      ASSERT_LE(std::abs(got.beta - exact.beta), 2 * delta + 1e-5) << i;
    }
  }
  // 256 x 256 cells over the sphere: no node more than ~2 degrees away.
  EXPECT_LT(worst_delta, 0.035);
}

TEST(ShadingTable, HeadLightBetaIsTwiceTheNormalAngle) {
  const Vec3 l{0, 0, -1};
  const ShadingTable table(l, l);
  const NormalShade s = table.lookup(l);
  EXPECT_NEAR(s.ndotl, 1.0, 1e-6);
  EXPECT_NEAR(s.beta, 0.0, 1e-6);
  const double a = 0.3;
  const NormalShade exact = shade_normal({std::sin(a), 0, -std::cos(a)}, l, l);
  EXPECT_NEAR(exact.beta, 2 * a, 1e-6);
}

// Linear interpolation of f = S cos(beta)^n between nodes h apart is off by
// at most h^2/8 max|f''|, and |f''| = S n |(n-1) cos^(n-2) sin^2 - cos^n| <= S n^2.
TEST(PhongTable, MatchesClosedFormWithinInterpolationBound) {
  for (double n : {1.0, 10.0, 40.0, 100.0}) {
    Shading sh;
    sh.specular = 0.5;
    sh.exponent = n;
    const PhongTable table(sh);
    const double h = PhongTable::kStep;
    const double bound = h * h / 8 * sh.specular * n * n + 1e-6;
    for (int i = 0; i <= 2000; ++i) {
      const double beta = i * (M_PI / 2) / 2000;
      const double exact = sh.specular * std::pow(std::cos(beta), n);
      ASSERT_LE(std::abs(table.specular(static_cast<float>(beta)) - exact), bound) << n << " " << beta;
    }
    EXPECT_EQ(table.specular(2.0f), 0.f);  // past 90 degrees
    // I = A + D (N.L) + S cos(beta)^n (eq. 4.1); no specular when N.L <= 0.
    EXPECT_NEAR(table.intensity({0.5f, 0.f}), sh.ambient + sh.diffuse * 0.5 + sh.specular, 1e-6);
    EXPECT_NEAR(table.intensity({-0.5f, 0.f}), sh.ambient, 1e-6);
  }
}

TEST(Colour, AdaptedSaturationAsWritten) {
  EXPECT_DOUBLE_EQ(adapted_saturation(0.8, 0.25), 0.8 * 0.75);
  EXPECT_DOUBLE_EQ(adapted_saturation(0.8, 0.75), 0.8 * 0.75);
  EXPECT_DOUBLE_EQ(adapted_saturation(0.8, 0.5), 0.4);
  EXPECT_DOUBLE_EQ(adapted_saturation(0.8, 1.0), 0.8);
  EXPECT_DOUBLE_EQ(adapted_saturation(0.8, 0.0), 0.8);
}

// With it both HLS branches give m2 = g + s g (1 - g), m1 = g - s g (1 - g):
// for hue 0 (red) R = m2, G = B = m1, quadratic in g on all of [0, 1];
// black at g = 0, white at g = 1.
TEST(Colour, HlsIsQuadraticInGreyAndHighlightsWhite) {
  const double s = 0.9;
  for (int i = 0; i <= 1000; ++i) {
    const double g = i / 1000.0;
    const Rgb c = hls_colour(0, s, g);
    ASSERT_NEAR(c[0], g + s * g * (1 - g), 1e-12) << g;
    ASSERT_NEAR(c[1], g - s * g * (1 - g), 1e-12) << g;
    ASSERT_NEAR(c[2], g - s * g * (1 - g), 1e-12) << g;
  }
  for (double hue : {0.0, 45.0, 120.0, 200.0, 300.0}) {
    const Rgb w = hls_colour(hue, s, 1.0), b = hls_colour(hue, s, 0.0);
    for (int a = 0; a < 3; ++a) {
      EXPECT_DOUBLE_EQ(w[a], 1.0);
      EXPECT_DOUBLE_EQ(b[a], 0.0);
    }
    // Smooth: no jump at g = 0.5 between the two saturation branches.
    const Rgb lo = hls_colour(hue, s, 0.5 - 1e-9), hi = hls_colour(hue, s, 0.5 + 1e-9);
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(lo[a], hi[a], 1e-8);
  }
}

// The colour table: |d2/dg2| of each channel is at most 2 s, so linear
// interpolation between nodes h apart is off by at most 2 s h^2 / 8.
TEST(Colour, TableMatchesClosedForm) {
  const double s = 0.7, hue = 30;
  const ColourTable table(true, hue, s, {1, 1, 1});
  const double h = 1.0 / (ColourTable::kEntries - 1);
  for (int i = 0; i <= 5000; ++i) {
    const double g = i / 5000.0;
    float out[3];
    table.lookup(static_cast<float>(g), out);
    const Rgb c = hls_colour(hue, s, g);
    for (int a = 0; a < 3; ++a) ASSERT_NEAR(out[a], c[a], 2 * s * h * h / 8 + 1e-6) << g;
  }
  const ColourTable rgb(false, 0, 0, {0.5, 1, 0.25});
  float out[3];
  rgb.lookup(0.5f, out);
  EXPECT_NEAR(out[0], 0.25, 1e-6);
  EXPECT_NEAR(out[1], 0.5, 1e-6);
  EXPECT_NEAR(out[2], 0.125, 1e-6);
}

TEST(SceneJson, CompositingFieldsParseAndRoundTrip) {
  const Scene s = parse_scene(R"({"tissues": [
      {"iso": 5, "iso_high": 9, "hls": {"hue": 30, "saturation": 0.5}, "opacity": 0.25,
       "visible": false, "shading": {"ambient": 0.1, "diffuse": 0.6, "specular": 0.3, "exponent": 100}},
      {"iso": 12, "color": [0, 0, 1]}],
    "light": {"type": "directional", "direction": [0, 0, 2]},
    "cut_planes": [{"point": [1, 2, 3], "normal": [0, -3, 0], "face": "flat"}],
    "layers": 4})");
  ASSERT_EQ(s.tissues.size(), 2u);
  const Tissue& t = s.tissues[0];
  EXPECT_TRUE(t.has_iso_high);
  EXPECT_EQ(t.iso_high, 9.f);
  EXPECT_TRUE(t.use_hls);
  EXPECT_EQ(t.hue, 30);
  EXPECT_EQ(t.saturation, 0.5);
  EXPECT_EQ(t.opacity, 0.25);
  EXPECT_FALSE(t.visible);
  EXPECT_EQ(t.shading.exponent, 100);
  EXPECT_EQ(s.light.type, LightType::Directional);
  EXPECT_EQ(s.light.direction, (Vec3{0, 0, 1}));
  ASSERT_EQ(s.cut_planes.size(), 1u);
  EXPECT_EQ(s.cut_planes[0].normal, (Vec3{0, -1, 0}));
  EXPECT_EQ(s.cut_planes[0].face, CutFace::Flat);
  EXPECT_EQ(s.layers, 4);
  // Round trip: the JSON of the parsed scene parses to the same JSON.
  const std::string j = scene_to_json(s);
  EXPECT_EQ(scene_to_json(parse_scene(j)), j);
}

TEST(SceneJson, CompositingFieldsAreStrict) {
  auto error_of = [](const std::string& text) {
    try {
      parse_scene(text);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1, "opacity": 1.5}]})").rfind("tissues[0].opacity:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1, "iso_high": 0.5}]})").rfind("tissues[0].iso_high:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1, "hls": {"hue": 360}}]})").rfind("tissues[0].hls.hue:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1, "shading": {"shine": 1}}]})").rfind("tissues[0].shading.shine:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1, "color": [1, 1, 1], "hls": {"hue": 1}}]})").rfind("tissues[0]:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1}], "layers": 9})").rfind("layers:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1}], "light": {"type": "spot"}})").rfind("light.type:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1}], "light": {"type": "directional"}})").rfind("light.direction:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1}], "cut_planes": [{"point": [0, 0, 0], "normal": [0, 0, 0]}]})")
                .rfind("cut_planes[0].normal:", 0), 0u);
  EXPECT_EQ(error_of(R"({"tissues": [{"iso": 1}], "cut_planes": [{"point": [0, 0, 0]}]})").rfind("cut_planes[0].normal:", 0), 0u);
}

TEST(SceneJson, ChangesApplyByIndexAndAreStrict) {
  const Scene base = parse_scene(R"({"tissues": [{"iso": 1}, {"iso": 2, "opacity": 0.5}]})");
  const Scene s = apply_changes(base, R"({"tissues": [{"visible": false}, {"color": [1, 0, 0]}],
      "light": {"type": "point_at_eye"}, "cut_planes": [{"point": [0, 0, 0], "normal": [1, 0, 0]}]})");
  EXPECT_FALSE(s.tissues[0].visible);
  EXPECT_EQ(s.tissues[0].iso, 1.f);
  EXPECT_EQ(s.tissues[1].color[1], 0.0);
  EXPECT_EQ(s.tissues[1].opacity, 0.5);  // unchanged
  EXPECT_EQ(s.light.type, LightType::PointAtEye);
  EXPECT_EQ(s.cut_planes.size(), 1u);
  EXPECT_THROW(apply_changes(base, R"({"tissues": [{"iso": 3}]})"), std::invalid_argument);
  EXPECT_THROW(apply_changes(base, R"({"tissues": [{}, {}, {}]})"), std::invalid_argument);
  EXPECT_THROW(apply_changes(base, R"({"camera": {}})"), std::invalid_argument);
  EXPECT_THROW(apply_changes(base, "{"), std::invalid_argument);
}

}  // namespace
}  // namespace isocast
