// Depth layers and the re-compositor: every re-composite operation (light,
// colour, opacity, visibility, cut plane, transparency) against a render of
// the same final scene from scratch, pixel by pixel (<= 1 level of the
// 8-bit output), with the rays each one casts counted.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <memory>
#include <thread>

#include "render/composite.h"
#include "render/filter.h"
#include "render/layers.h"

namespace isocast {
namespace {

constexpr int kN = 40;          // grid samples per axis, 1 mm, identity affine
constexpr double kC = 19.5;     // sphere centre (index = world)
constexpr int kPx = 49;         // image size: pixel 24 looks through the centre
constexpr double kEye = -60;    // camera y
// F = 20 - r: nested spheres, outer (iso 5) r = 15, inner (iso 12) r = 8.
Grid spheres() {
  std::vector<float> v(kN * kN * kN);
  for (int k = 0; k < kN; ++k)
    for (int j = 0; j < kN; ++j)
      for (int i = 0; i < kN; ++i)
        v[i + kN * (j + kN * k)] = static_cast<float>(20 - length(Vec3{i - kC, j - kC, k - kC}));
  return Grid::make(kN, kN, kN, std::move(v));
}

Scene base_scene(int layers) {
  Scene s;
  s.width = s.height = kPx;
  s.camera.projection = Projection::Orthographic;
  s.camera.position = {kC, kEye, kC};
  s.camera.look_at = {kC, kC, kC};
  s.camera.up = {0, 0, 1};
  s.camera.height_mm = 40;
  Tissue outer, inner;
  outer.iso = 5;
  outer.name = "outer";
  outer.color = {1, 0.8, 0.6};
  inner.iso = 12;
  inner.name = "inner";
  inner.use_hls = true;
  inner.hue = 210;
  inner.saturation = 0.8;
  s.tissues = {outer, inner};
  s.layers = layers;
  return s;
}

struct Rendered {
  std::unique_ptr<LayerRenderer> renderer;
  LayerFrame frame;
};

Rendered render(const Grid& grid, const Scene& scene) {
  Rendered r{std::make_unique<LayerRenderer>(grid, scene), {}};
  r.frame = r.renderer->render();
  return r;
}

class Composite : public ::testing::Test {
 public:
  Composite() : grid_(spheres()), filter_(make_filter(FilterSpec{})), field_(grid_, *filter_), compositor_(&field_) {}

  Image8 composite(const LayerFrame& f, const Scene& s) const { return compositor_.composite(f, s); }
  // The final scene rendered from scratch and composited.
  Image8 fresh(const Scene& s) const { return composite(render(grid_, s).frame, s); }

  // Largest channel difference; also counts pixels that differ at all.
  static int max_diff(const Image8& a, const Image8& b, int* differing = nullptr) {
    EXPECT_EQ(a.pixels.size(), b.pixels.size());
    int m = 0, n = 0;
    for (std::size_t i = 0; i < a.pixels.size(); ++i) {
      const int d = std::abs(int(a.pixels[i]) - int(b.pixels[i]));
      m = std::max(m, d);
      n += d > 0;
    }
    if (differing) *differing = n;
    return m;
  }

  Grid grid_;
  std::unique_ptr<Filter> filter_;
  Field field_;
  Compositor compositor_;
};

std::size_t centre() { return static_cast<std::size_t>(kPx / 2) * kPx + kPx / 2; }

TEST_F(Composite, LayersAreTheSuccessiveCrossings) {
  const Scene s = base_scene(3);
  const Rendered r = render(grid_, s);
  const std::size_t p = centre(), pixels = r.frame.pixels();
  // Trilinear F = 20 - r is off by at most 3/(8 r) (|Hessian| <= 1/r, unit
  // cells) where |grad F| = 1: so the depth, plus 2 epsilon of refinement.
  const double dist = kC - kEye;
  const double radius[2] = {15, 8};
  for (int t = 0; t < 2; ++t) {
    const LayerBuffers& b = r.frame.tissues[t];
    ASSERT_EQ(b.count[p], 2) << t;  // in and out; no third crossing
    const double tol = 3 / (8 * (radius[t] - 1)) + 2e-3;
    EXPECT_NEAR(b.depth[p], dist - radius[t], tol);
    EXPECT_NEAR(b.depth[pixels + p], dist + radius[t], tol);
    EXPECT_TRUE(std::isinf(b.depth[2 * pixels + p]));
    // Normals face the viewer (ray direction +y): -y at both crossings.
    EXPECT_NEAR(b.normal[3 * p + 1], -1, 1e-3);
    EXPECT_NEAR(b.normal[3 * (pixels + p) + 1], -1, 1e-3);
    EXPECT_EQ(b.known_hi[p], std::numeric_limits<float>::infinity());  // all known
  }
  EXPECT_EQ(r.frame.stats.rays, 2 * kPx * kPx);
  // A corner pixel misses both spheres.
  EXPECT_EQ(r.frame.tissues[0].count[0], 0);
}

TEST_F(Composite, LayersAreThreadInvariant) {
  const Scene s = base_scene(2);
  const LayerRenderer r(grid_, s);
  const LayerFrame a = r.render(1), b = r.render(2);
  for (int t = 0; t < 2; ++t) {
    EXPECT_EQ(a.tissues[t].depth, b.tissues[t].depth);
    EXPECT_EQ(a.tissues[t].normal, b.tissues[t].normal);
    EXPECT_EQ(a.tissues[t].count, b.tissues[t].count);
  }
}

// One stored render re-composited with a change against the changed scene
// rendered from scratch; the change must show (the images differ from the
// unchanged one) and cost no ray.
void expect_recomposite_matches(const Composite& fx, const Scene& before, const Scene& after) {
  Rendered stored = render(fx.grid_, before);
  const Image8 old_image = fx.composite(stored.frame, before);
  EXPECT_EQ(stored.renderer->update(&stored.frame, after), 0);  // no ray
  const Image8 re = fx.composite(stored.frame, after);
  int changed = 0;
  EXPECT_LE(Composite::max_diff(re, fx.fresh(after)), 1);
  Composite::max_diff(re, old_image, &changed);
  EXPECT_GT(changed, 50);
}

TEST_F(Composite, LightChangeMatchesFreshRender) {
  const Scene before = base_scene(1);
  Scene after = before;
  after.light.type = LightType::Directional;
  after.light.direction = normalize(Vec3{1, 1, -1});
  expect_recomposite_matches(*this, before, after);
}

TEST_F(Composite, ColourAndShadingChangeMatchesFreshRender) {
  const Scene before = base_scene(1);
  Scene after = before;
  after.tissues[0].use_hls = true;
  after.tissues[0].hue = 20;
  after.tissues[0].saturation = 0.9;
  after.tissues[0].shading.exponent = 100;
  after.tissues[0].shading.specular = 0.6;
  expect_recomposite_matches(*this, before, after);
}

TEST_F(Composite, VisibilityChangeMatchesFreshRender) {
  const Scene before = base_scene(2);
  Scene after = before;
  after.tissues[0].visible = false;  // the inner sphere shows
  expect_recomposite_matches(*this, before, after);
}

TEST_F(Composite, OpacityChangeMatchesFreshRender) {
  const Scene before = base_scene(2);
  Scene after = before;
  after.tissues[0].opacity = 0.3;
  expect_recomposite_matches(*this, before, after);
}

TEST_F(Composite, PointLightAtEyeEqualsHeadLightForParallelRays) {
  // Orthographic: every ray is the view direction, so the per-pixel light of
  // endoscopy and the head light agree (up to the shading table).
  Scene head = base_scene(1), eye = head;
  eye.light.type = LightType::PointAtEye;
  const Rendered r = render(grid_, head);
  EXPECT_LE(max_diff(composite(r.frame, head), composite(r.frame, eye)), 1);
}

// Transparency order (fig. 9.3): unlit flat colours, outer red at 0.4
// over inner opaque blue. Through the centre: red 0.4, then blue; in the
// ring outside the inner sphere: red 0.4 twice (in and out).
TEST_F(Composite, TransparencyBlendsFrontToBack) {
  Scene s = base_scene(2);
  for (Tissue& t : s.tissues) t.shading = {1, 0, 0, 1};  // I = A = 1
  s.tissues[0].color = {1, 0, 0};
  s.tissues[0].opacity = 0.4;
  s.tissues[1].use_hls = false;
  s.tissues[1].color = {0, 0, 1};
  const Image8 img = fresh(s);
  ASSERT_EQ(img.channels, 4);
  const std::uint8_t* c = &img.pixels[4 * centre()];
  EXPECT_EQ(c[0], 102);  // 255 * 0.4
  EXPECT_EQ(c[1], 0);
  EXPECT_EQ(c[2], 153);  // 255 * 0.6
  EXPECT_EQ(c[3], 255);
  const std::uint8_t* ring = &img.pixels[4 * (static_cast<std::size_t>(kPx / 2) * kPx + kPx / 2 + 12)];  // x = 12 mm
  EXPECT_EQ(ring[0], 163);  // 255 * (0.4 + 0.6 * 0.4)
  EXPECT_EQ(ring[2], 0);
  EXPECT_EQ(ring[3], 163);
  // Drawn in the wrong order the blue would hide the red.
}

Scene with_cut(Scene s, CutFace face) {
  CutPlane p;
  p.point = {kC, kC, kC};
  p.normal = {0, -1, 0};  // removes the half towards the camera
  p.face = face;
  p.has_window = true;
  p.window_lo = 0;
  p.window_hi = 20;
  s.cut_planes = {p};
  return s;
}

// Layers enough (3 kept, 2 crossings): the cut costs no ray.
TEST_F(Composite, CutPlaneWithEnoughLayersCastsNoRay) {
  for (CutFace face : {CutFace::None, CutFace::Mpr, CutFace::Flat}) {
    const Scene before = base_scene(3), after = with_cut(before, face);
    expect_recomposite_matches(*this, before, after);
  }
}

// The MPR face through the centre: F there is the mean of the eight corner
// samples, all at r = sqrt(3)/2, through the window [0, 20] and white.
TEST_F(Composite, CutFaceShowsTheFieldOnThePlane) {
  const Scene s = with_cut(base_scene(1), CutFace::Mpr);
  const Image8 img = fresh(s);
  const double g = (20 - std::sqrt(0.75)) / 20;
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(img.pixels[4 * centre() + c], 255 * g, 1.0);
}

// Inverted (MONOCHROME1 shows low values bright): the window read from its
// top, g' = (hi - value) / (hi - lo) = 1 - g, at the same pixel.
TEST_F(Composite, InvertedCutFaceReadsTheWindowFromItsTop) {
  Scene s = with_cut(base_scene(1), CutFace::Mpr);
  s.cut_planes[0].invert = true;
  const Image8 img = fresh(s);
  const double g = (20 - std::sqrt(0.75)) / 20;
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(img.pixels[4 * centre() + c], 255 * (1 - g), 1.0);
  // Where no face is drawn the image is the one without inversion.
  s.cut_planes[0].invert = false;
  const Image8 plain = fresh(s);
  int faces = 0;
  for (std::size_t p = 0; p < img.pixels.size() / 4; ++p) {
    bool same = true;
    for (int c = 0; c < 4; ++c) same = same && img.pixels[4 * p + c] == plain.pixels[4 * p + c];
    if (same) continue;
    ++faces;
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(int(img.pixels[4 * p + c]) + int(plain.pixels[4 * p + c]), 255, 2) << "pixel " << p;
  }
  // The face is the disc of the outer sphere (r = 15 mm) on the plane, in
  // 40/49 mm pixels: about pi (15 * 49 / 40)^2 = 1060 of them, less the
  // few whose grey is 127.5 either way.
  EXPECT_GT(faces, 900);
}

// One layer kept: the cut removes the front crossing of every pixel that
// has one, and those (pixel, tissue) pairs, and only those, are cast again.
TEST_F(Composite, CutPlaneRecastsOnlyWhereLayersRunOut) {
  const Scene before = base_scene(1), after = with_cut(before, CutFace::None);
  Rendered stored = render(grid_, before);
  std::int64_t expected = 0;
  for (const LayerBuffers& b : stored.frame.tissues)
    for (std::size_t p = 0; p < stored.frame.pixels(); ++p) expected += b.count[p] == 1 && b.depth[p] < kC - kEye;
  EXPECT_GT(expected, 500);
  EXPECT_EQ(missing_layers(stored.frame, after).size(), static_cast<std::size_t>(expected));
  EXPECT_EQ(stored.renderer->update(&stored.frame, after), expected);
  EXPECT_EQ(stored.renderer->update(&stored.frame, after), 0);  // now known
  EXPECT_LE(max_diff(composite(stored.frame, after), fresh(after)), 1);
  // Removing the plane again: the re-cast pixels start at the plane, so
  // their front crossings are cast once more.
  EXPECT_EQ(stored.renderer->update(&stored.frame, before), expected);
  EXPECT_LE(max_diff(composite(stored.frame, before), fresh(before)), 1);
}

// The kept stages (composite.h): a sequence of re-composites through one
// Compositor gives, at every step, the image a new Compositor (which
// composites directly) gives, byte for byte; the stats say which stages
// were kept, so a cache that is never used, or used across a change of
// geometry, light or frame content, fails here.
TEST_F(Composite, KeptStagesGiveTheDirectImageByteForByte) {
  Scene s = base_scene(2);
  s.tissues[0].opacity = 0.4;
  CutPlane oblique;
  oblique.point = {kC + 2, kC - 3, kC};
  oblique.normal = normalize(Vec3{0.3, -1, 0.2});
  oblique.face = CutFace::Mpr;
  s.cut_planes = {oblique};
  Rendered stored = render(grid_, s);
  const Compositor kept(&field_);
  struct Step {
    const char* what;
    Scene scene;
    bool geometry, shading, clipping;  // expected kept_geometry, kept_shading, kept_clipping
  };
  std::vector<Step> steps;
  const auto add = [&](const char* what, const Scene& sc, bool g, bool sh, bool cl) {
    steps.push_back({what, sc, g, sh, cl});
  };
  add("first", s, false, false, false);
  add("same again: built", s, false, false, false);
  add("same: both kept", s, true, true, true);
  Scene c = s;
  c.tissues[1].hue = 30;
  c.tissues[0].color = {0.2, 0.9, 0.4};
  add("colour", c, true, true, true);
  c.tissues[0].opacity = 0.8;
  c.tissues[1].shading.exponent = 7;
  add("opacity, shading", c, true, true, true);
  c.tissues[0].visible = false;
  add("hidden", c, true, true, true);
  c.tissues[0].visible = true;
  add("visible again: its fragments were kept", c, true, true, true);
  c.light.type = LightType::Directional;
  c.light.direction = normalize(Vec3{0.5, 1, -0.3});
  add("light A once: looked up", c, true, false, true);
  add("light A twice: kept from now", c, true, false, true);
  add("light A", c, true, true, true);
  Scene b = c;
  b.light.direction = normalize(Vec3{-0.5, 1, 0.3});
  add("light B", b, true, false, true);
  add("light A: B was not kept", c, true, true, true);
  c.cut_planes[0].face = CutFace::Flat;
  add("flat face", c, true, true, true);
  c.cut_planes[0].face = CutFace::Mpr;
  c.cut_planes[0].window_lo = 3;
  c.cut_planes[0].window_hi = 9;
  c.cut_planes[0].has_window = true;
  add("window", c, true, true, true);
  c.cut_planes[0].face = CutFace::None;
  add("no face", c, true, true, true);
  Scene two = c;
  CutPlane second;
  second.point = {kC, kC + 4, kC};
  second.normal = {0, 1, 0};
  second.face = CutFace::Flat;
  two.cut_planes.push_back(second);
  two.cut_planes[0].point.x += 1.5;
  add("planes moved and added: the layers are clipped anew", two, true, true, false);
  add("the same planes again: clipping stage filled", two, true, true, false);
  two.cut_planes[1].face = CutFace::Mpr;
  add("the same planes: kept (a face kind changed)", two, true, true, true);
  two.cut_planes.clear();
  add("no planes", two, true, true, false);
  c.light.type = LightType::PointAtEye;
  add("point light once, the first planes again", c, true, false, false);
  add("point light twice: both stages filled", c, true, false, false);
  add("point light: both kept", c, true, true, true);
  for (const Step& st : steps) {
    SCOPED_TRACE(st.what);
    CompositeStats cs;
    const Image8 a = kept.composite(stored.frame, st.scene, &cs);
    const Image8 direct = Compositor(&field_).composite(stored.frame, st.scene);
    EXPECT_EQ(a.pixels, direct.pixels);
    EXPECT_EQ(cs.kept_geometry, st.geometry);
    EXPECT_EQ(cs.kept_shading, st.shading);
    EXPECT_EQ(cs.kept_clipping, st.clipping);
  }
  // A moved plane re-casts pixels: the frame's content changes there, so
  // the kept layers are gathered again at exactly those pixels (patched),
  // then kept; twice in a row.
  Scene moved = c;
  for (double x : {kC - 6.0, kC - 9.0}) {
    moved.cut_planes[0].point = {x, kC - 3, kC};
    const std::uint64_t before = stored.frame.generation;
    ASSERT_GT(stored.renderer->update(&stored.frame, moved), 0);
    EXPECT_NE(stored.frame.generation, before);
    EXPECT_EQ(stored.frame.parent_generation, before);
    ASSERT_FALSE(stored.frame.changed_pixels.empty());
    EXPECT_TRUE(std::is_sorted(stored.frame.changed_pixels.begin(), stored.frame.changed_pixels.end()));
    for (int i = 0; i < 3; ++i) {
      SCOPED_TRACE(i);
      CompositeStats cs;
      const Image8 a = kept.composite(stored.frame, moved, &cs);
      EXPECT_EQ(a.pixels, Compositor(&field_).composite(stored.frame, moved).pixels);
      EXPECT_EQ(cs.kept_geometry, i > 0);
      EXPECT_EQ(cs.patched_pixels, i == 0 ? static_cast<std::int64_t>(stored.frame.changed_pixels.size()) : 0);
      EXPECT_LE(max_diff(a, fresh(moved)), 1);
    }
  }
  // A frame of unknown content (generation 0: read from disk, edited) is
  // never kept.
  LayerFrame unknown = stored.frame;
  unknown.generation = 0;
  for (int i = 0; i < 3; ++i) {
    CompositeStats cs;
    kept.composite(unknown, moved, &cs);
    EXPECT_FALSE(cs.kept_geometry);
  }
}

// One Compositor from several threads (the service shares a render's):
// each composite uses the kept stages or composites directly, and every
// image is the direct one. Under ThreadSanitizer this checks the hand-off.
TEST_F(Composite, ConcurrentCompositesShareTheKeptStages) {
  Scene s = with_cut(base_scene(2), CutFace::Mpr);
  s.tissues[0].opacity = 0.5;
  const Rendered stored = render(grid_, s);
  std::vector<Scene> scenes(3, s);
  scenes[1].tissues[1].hue = 100;
  scenes[2].light.type = LightType::Directional;
  scenes[2].light.direction = normalize(Vec3{0.3, 1, 0.2});
  std::vector<std::vector<std::uint8_t>> expected;
  for (const Scene& sc : scenes) expected.push_back(Compositor(&field_).composite(stored.frame, sc).pixels);
  const Compositor shared(&field_);
  std::atomic<int> wrong{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (int i = 0; i < 12; ++i) {
        const std::size_t k = static_cast<std::size_t>(i / 4 + t) % scenes.size();
        wrong += shared.composite(stored.frame, scenes[k]).pixels != expected[k];
      }
    });
  for (std::thread& th : threads) th.join();
  EXPECT_EQ(wrong.load(), 0);
  // Every composite after the first built or used kept stages and handed
  // them back: the next one finds them.
  CompositeStats cs;
  EXPECT_EQ(shared.composite(stored.frame, scenes[0], &cs).pixels, expected[0]);
  EXPECT_TRUE(cs.kept_geometry);
}

// render() and update() mark the frame complete for their view and
// planes, so missing_layers() answers without a look; the full check
// agrees (empty) for oblique planes whose clipped rays end inside the
// volume (the stored interval end is a float).
TEST_F(Composite, CompleteFramesNeedNoMissingLayerCheck) {
  Scene s = base_scene(1);
  CutPlane a, b;
  a.point = {kC, kC - 4, kC};
  a.normal = normalize(Vec3{0.2, -1, 0.1});
  b.point = {kC, kC + 3, kC};
  b.normal = normalize(Vec3{-0.1, 1, 0.3});
  a.face = b.face = CutFace::None;
  s.cut_planes = {a, b};
  Rendered stored = render(grid_, s);
  ASSERT_TRUE(stored.frame.complete.has_value());
  LayerFrame checked = stored.frame;
  checked.complete.reset();
  EXPECT_TRUE(missing_layers(checked, s).empty());
  // Other planes: the full check runs; after update, complete for them.
  Scene t = s;
  t.cut_planes[0].point = {kC, kC - 8, kC};
  const auto missing = missing_layers(stored.frame, t);
  EXPECT_FALSE(missing.empty());
  EXPECT_EQ(stored.renderer->update(&stored.frame, t), static_cast<std::int64_t>(missing.size()));
  checked = stored.frame;
  checked.complete.reset();
  EXPECT_TRUE(missing_layers(checked, t).empty());
  EXPECT_TRUE(missing_layers(stored.frame, t).empty());
  // A hidden tissue is not checked by update(), so the frame is then not
  // complete for the new planes: the full check finds that tissue's pairs.
  Scene hidden = s;
  hidden.tissues[1].visible = false;
  const std::int64_t cast = stored.renderer->update(&stored.frame, hidden);
  EXPECT_EQ(stored.frame.complete.has_value(), cast == 0);
  const auto left = missing_layers(stored.frame, s);
  EXPECT_FALSE(left.empty());
  for (const auto& m : left) EXPECT_EQ(m.second, 1);
  // Another view is never answered from the mark.
  Scene view = s;
  view.camera.position.x += 1;
  view.camera.look_at.x += 1;
  LayerFrame f = stored.frame;
  EXPECT_EQ(missing_layers(f, view), [&] {
    f.complete.reset();
    return missing_layers(f, view);
  }());
}

// A plane parallel to the rays removes whole pixels: those rays are not
// cast at all, so nothing is known of them, and moving the plane back casts
// exactly the pixels it uncovers (here the columns of x in (kC, kC + 3]).
TEST_F(Composite, PixelsUncoveredByAParallelPlaneAreCast) {
  Scene before = base_scene(1);
  CutPlane side;
  side.point = {kC, kC, kC};
  side.normal = {1, 0, 0};  // removes x > kC; dot(ray, normal) = 0
  side.face = CutFace::None;
  before.cut_planes = {side};
  Scene after = before;
  after.cut_planes[0].point.x = kC + 3;
  Rendered stored = render(grid_, before);
  // Pixel column x0 looks along x = kC + (x0 + 0.5 - kPx / 2) * 40 / kPx.
  std::int64_t uncovered = 0;
  for (int px = 0; px < kPx; ++px) {
    const double x = kC + (px + 0.5 - kPx / 2.0) * 40.0 / kPx;
    if (x > kC && x <= kC + 3) uncovered += kPx * 2;  // every row, both tissues
  }
  EXPECT_GT(uncovered, 0);
  EXPECT_EQ(stored.renderer->update(&stored.frame, after), uncovered);
  EXPECT_LE(max_diff(composite(stored.frame, after), fresh(after)), 1);
}

TEST_F(Composite, MismatchedSceneAndMissingFieldThrow) {
  const Scene s = base_scene(1);
  const Rendered r = render(grid_, s);
  Scene other = s;
  other.width = 10;
  EXPECT_THROW(composite(r.frame, other), std::invalid_argument);
  const Compositor no_field;
  EXPECT_THROW(no_field.composite(r.frame, with_cut(s, CutFace::Mpr)), std::invalid_argument);
  EXPECT_NO_THROW(no_field.composite(r.frame, with_cut(s, CutFace::None)));
  Scene bad = s;
  bad.layers = 9;
  EXPECT_THROW(LayerRenderer(grid_, bad), std::invalid_argument);
}

}  // namespace
}  // namespace isocast
