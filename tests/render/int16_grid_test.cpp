// A Grid holds int16 samples as int16 (one copy, shared with or taken from
// the Volume) and every reader reads them as their own type. int16 -> float
// is exact, so every frame, image, projection, shell, bound, field value
// and gradient of an int16 grid is the same, byte for byte, as that of a
// float grid of the same values.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <memory>
#include <random>

#include "render/composite.h"
#include "render/field.h"
#include "render/gradient.h"
#include "render/pipeline.h"
#include "render/projection.h"
#include "render/range_tree.h"
#include "render/shell.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

// A CT-like blob in HU with seeded noise and a few extreme samples, on an
// oblique, anisotropic affine.
Volume int16_volume() {
  const int nx = 37, ny = 31, nz = 23;
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> noise(-30, 30);
  std::vector<std::int16_t> v(static_cast<std::size_t>(nx) * ny * nz);
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) {
        const double x = i - 18.0, y = j - 15.0, z = (k - 11.0) * 1.6;
        const double r2 = x * x + y * y + z * z;
        const double hu = r2 < 100 ? 900 : (r2 < 196 ? 40 : -1000);
        v[i + nx * (j + static_cast<std::size_t>(ny) * k)] = static_cast<std::int16_t>(hu + noise(rng));
      }
  v[5] = -32768;
  v[v.size() / 2] = 32767;
  const Mat4 m = Mat4::from_columns({0.7, 0.1, 0}, {-0.1, 0.7, 0}, {0, 0.05, 1.25}, {-12, -10, -14});
  return Volume::from_int16({nx, ny, nz}, std::move(v), m);
}

struct Pair {
  std::shared_ptr<const Grid> s16, f32;
};

Pair grids() {
  Volume vol = int16_volume();
  const Mat4 m = vol.affine;
  auto s16 = std::make_shared<const Grid>(Grid::from_volume(std::move(vol)));
  auto f32 = std::make_shared<const Grid>(Grid::make(s16->nx, s16->ny, s16->nz, s16->to_float(), m));
  return {s16, f32};
}

template <class T>
bool same(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0);
}

void expect_same_frames(const LayerFrame& a, const LayerFrame& b, const std::string& what) {
  ASSERT_EQ(a.tissues.size(), b.tissues.size()) << what;
  for (std::size_t t = 0; t < a.tissues.size(); ++t) {
    EXPECT_TRUE(same(a.tissues[t].depth, b.tissues[t].depth)) << what << " tissue " << t;
    EXPECT_TRUE(same(a.tissues[t].normal, b.tissues[t].normal)) << what << " tissue " << t;
    EXPECT_TRUE(same(a.tissues[t].count, b.tissues[t].count)) << what << " tissue " << t;
    EXPECT_TRUE(same(a.tissues[t].known_lo, b.tissues[t].known_lo)) << what << " tissue " << t;
    EXPECT_TRUE(same(a.tissues[t].known_hi, b.tissues[t].known_hi)) << what << " tissue " << t;
  }
  EXPECT_EQ(a.stats.hits, b.stats.hits) << what;
  EXPECT_EQ(a.stats.counters.cells_visited, b.stats.counters.cells_visited) << what;
  EXPECT_EQ(a.stats.counters.cells_skipped, b.stats.counters.cells_skipped) << what;
  EXPECT_EQ(a.stats.counters.samples, b.stats.counters.samples) << what;
  EXPECT_EQ(a.stats.counters.bisections, b.stats.counters.bisections) << what;
}

TEST(Int16Grid, HoldsTheVolumesSamplesOnceAsInt16) {
  Volume vol = int16_volume();
  const std::vector<std::int16_t> want = std::get<std::vector<std::int16_t>>(vol.samples);
  const Grid copy = Grid::from_volume(vol);  // a const Volume: copied, in its own type
  const std::int16_t* before = std::get<std::vector<std::int16_t>>(vol.samples).data();
  const Grid g = Grid::from_volume(std::move(vol));  // taken: the Volume's own buffer
  ASSERT_EQ(g.type(), SampleType::Int16);
  EXPECT_EQ(g.samples<std::int16_t>(), before);
  EXPECT_EQ(g.samples<float>(), nullptr);
  EXPECT_TRUE(std::get<std::vector<std::int16_t>>(vol.samples).empty());
  EXPECT_EQ(g.sample_bytes(), want.size() * sizeof(std::int16_t));
  EXPECT_EQ(copy.type(), SampleType::Int16);
  EXPECT_NE(copy.samples<std::int16_t>(), before);
  EXPECT_EQ(std::memcmp(copy.samples<std::int16_t>(), g.samples<std::int16_t>(), g.sample_bytes()), 0);
  // Copies of a Grid share the samples.
  const Grid shared = g;
  EXPECT_EQ(shared.samples<std::int16_t>(), before);
  EXPECT_EQ(g.range(), (std::pair<float, float>{-32768.f, 32767.f}));
  EXPECT_EQ(g.at(5, 0, 0), -32768.f);
}

TEST(Int16Grid, FramesAndImagesEqualAFloatGridsByteForByte) {
  const Pair p = grids();
  ASSERT_EQ(p.s16->type(), SampleType::Int16);
  ASSERT_EQ(p.f32->type(), SampleType::Float32);
  Pipeline a(p.s16), b(p.f32);
  Scene base = default_scene(*p.f32, 400);
  base.width = 48;
  base.height = 40;
  base.layers = 2;
  base.camera.position = base.camera.position + Vec3{9, 0, 6};
  base.tissues.push_back(test::tissue(-300, "skin", {0.9, 0.6, 0.5}));
  base.tissues.back().opacity = 0.4;
  std::vector<std::pair<std::string, Scene>> scenes;
  scenes.emplace_back("trilinear", base);
  Scene s = base;
  s.filter.name = "catmull-rom";
  scenes.emplace_back("catmull-rom", s);
  s = base;
  s.filter = FilterSpec{"cubic", 1.0 / 3, 1.0 / 3};
  s.gradient = "intermediate";
  scenes.emplace_back("mitchell, intermediate", s);
  s = base;
  s.gradient = "congruent";
  s.traversal.exact = true;
  scenes.emplace_back("exact, congruent", s);
  s = base;
  s.traversal.method = Method::FixedStep;
  s.traversal.step_voxels = 0.3;
  scenes.emplace_back("fixed-step", s);
  s = base;
  CutPlane cut;
  cut.point = p.f32->to_world.transform_point({18, 15, 11});
  cut.normal = normalize(Vec3{0.2, -1, 0.3});
  s.cut_planes.push_back(cut);  // an MPR face in the data-range window
  CutPlane windowed = cut;
  windowed.point = cut.point + Vec3{0, 0, 4};
  windowed.normal = {0, 0, 1};
  windowed.has_window = true;
  windowed.window_lo = -200;
  windowed.window_hi = 1200;
  s.cut_planes.push_back(windowed);
  scenes.emplace_back("cut planes, MPR faces", s);
  s.filter.name = "catmull-rom";
  scenes.emplace_back("cut planes, catmull-rom", s);
  for (const auto& [name, scene] : scenes) {
    Image8 ia, ib;
    const LayerFrame fa = a.render(scene, &ia, 2), fb = b.render(scene, &ib, 2);
    ASSERT_GT(fb.stats.hits, 300) << name;
    expect_same_frames(fa, fb, name);
    EXPECT_TRUE(same(ia.pixels, ib.pixels)) << name;
  }
}

TEST(Int16Grid, ProjectionsEqualAFloatGridsByteForByte) {
  const Pair p = grids();
  CameraSpec cam;
  cam.look_at = p.f32->to_world.transform_point({18, 15, 11});
  cam.position = cam.look_at + Vec3{-40, -300, 30};
  cam.up = {0, 0, 1};
  cam.height_mm = 40;
  for (const char* filter : {"trilinear", "catmull-rom"})
    for (ProjectionMode mode : {ProjectionMode::Mip, ProjectionMode::MinIp, ProjectionMode::Cvp, ProjectionMode::Mpr}) {
      ProjectionSpec spec;
      spec.mode = mode;
      spec.width = 40;
      spec.height = 36;
      spec.filter.name = filter;
      spec.camera = cam;
      spec.threshold = 300;
      spec.plane.orientation = PlaneOrientation::Oblique;
      spec.plane.normal = normalize(Vec3{0.3, 1, 0.2});
      spec.plane.up = {0, 0, 1};
      spec.plane.pixel_mm = 0.6;
      for (bool exact : {false, true}) {
        if (exact && std::string(filter) != "trilinear") continue;
        spec.exact = exact;
        const ProjectionResult ra = project(*p.s16, spec, 2), rb = project(*p.f32, spec, 2);
        const std::string what = std::string(filter) + " mode " + std::to_string(static_cast<int>(mode));
        EXPECT_TRUE(same(ra.values, rb.values)) << what;
        EXPECT_EQ(ra.stats.cells_visited, rb.stats.cells_visited) << what;
        EXPECT_EQ(ra.stats.cells_skipped, rb.stats.cells_skipped) << what;
        EXPECT_GT(std::count_if(rb.values.begin(), rb.values.end(), [](float x) { return !std::isnan(x); }), 100)
            << what;
      }
    }
  // The default window reads the data range.
  EXPECT_EQ(default_window(*p.s16, std::nullopt).center, default_window(*p.f32, std::nullopt).center);
}

TEST(Int16Grid, ShellsBoundsFieldAndGradientsEqualAFloatGrids) {
  const Pair p = grids();
  for (const char* name : {"trilinear", "catmull-rom", "cubic-bspline"}) {
    const auto filter = make_filter(FilterSpec{name});
    const Shell sa = Shell::build(*p.s16, *filter, {-300.f, 40.5f, 400.f});
    const Shell sb = Shell::build(*p.f32, *filter, {-300.f, 40.5f, 400.f});
    ASSERT_EQ(sa.cells_x(), sb.cells_x());
    std::int64_t differ = 0;
    for (int k = 0; k < sb.cells_z(); ++k)
      for (int j = 0; j < sb.cells_y(); ++j)
        differ += std::memcmp(sa.row(j, k), sb.row(j, k), sb.words_per_row() * sizeof(std::uint64_t)) != 0;
    EXPECT_EQ(differ, 0) << name;
    EXPECT_EQ(sa.stats().cells_in_shell, sb.stats().cells_in_shell) << name;
    EXPECT_GT(sb.stats().cells_in_shell, 1000) << name;
    const RangeTree ta = RangeTree::build(*p.s16, *filter), tb = RangeTree::build(*p.f32, *filter);
    ASSERT_EQ(ta.levels(), tb.levels());
    EXPECT_EQ(ta.stats().sample_bytes * 2, tb.stats().sample_bytes);
    std::int64_t bounds_differ = 0, bricks = 0;
    auto bricks_along = [&](int axis) { return (tb.cells(axis) + RangeTree::kBrick - 1) / RangeTree::kBrick; };
    for (int i = 0; i < bricks_along(0); ++i)
      for (int j = 0; j < bricks_along(1); ++j)
        for (int k = 0; k < bricks_along(2); ++k, ++bricks)
          bounds_differ += ta.lo(0, i, j, k) != tb.lo(0, i, j, k) || ta.hi(0, i, j, k) != tb.hi(0, i, j, k);
    EXPECT_EQ(bounds_differ, 0) << name;
    EXPECT_EQ(bricks, 9 * 8 * 6);
    // Field values, congruent derivatives and every gradient at random points.
    const Field fa(*p.s16, *filter), fb(*p.f32, *filter);
    std::mt19937 rng(3);
    std::uniform_real_distribution<double> u(-2, 40);
    for (int n = 0; n < 300; ++n) {
      const Vec3 q{u(rng), u(rng) * 0.8, u(rng) * 0.6};
      Vec3 da, db;
      const double va = fa.value_and_derivative(q, &da), vb = fb.value_and_derivative(q, &db);
      ASSERT_EQ(std::memcmp(&va, &vb, sizeof va), 0) << name;
      ASSERT_EQ(std::memcmp(&da, &db, sizeof da), 0) << name;
      for (GradientKind kind : {GradientKind::Central, GradientKind::Intermediate, GradientKind::Congruent}) {
        const Vec3 ga = volume_gradient(*p.s16, *filter, kind, q), gb = volume_gradient(*p.f32, *filter, kind, q);
        ASSERT_EQ(std::memcmp(&ga, &gb, sizeof ga), 0) << name << " " << to_string(kind);
      }
      const Vec3 ca = central_gradient_trilinear(*p.s16, q), cb = central_gradient_trilinear(*p.f32, q);
      ASSERT_EQ(std::memcmp(&ca, &cb, sizeof ca), 0);
    }
  }
}

}  // namespace
}  // namespace isocast
