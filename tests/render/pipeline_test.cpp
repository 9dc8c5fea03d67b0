// The pipeline façade (render/pipeline.h): the same frame and image as the
// stages assembled by hand, one prepared field and tree per filter shared
// by every scene on it, bad filters refused without an entry, and images
// independent of the thread count.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <memory>
#include <stdexcept>

#include <sys/resource.h>

#include "core/memory_policy.h"
#include "render/composite.h"
#include "render/pipeline.h"
#include "render/shell.h"
#include "tests/render/helpers.h"

namespace isocast {
namespace {

std::shared_ptr<const Grid> blob_grid() {
  return std::make_shared<const Grid>(test::grid_of(36, 30, 22, [](int i, int j, int k) {
    const double x = i - 15.0, y = j - 14.0, z = k - 10.0;
    return 100 * std::exp(-(x * x + y * y + 2 * z * z) / 90.0) + 3 * std::sin(0.7 * i + 0.3 * j * k);
  }));
}

Scene scene_of(const Grid& g, float iso) {
  Scene s = default_scene(g, iso);
  s.width = 53;
  s.height = 41;
  s.layers = 2;
  s.camera.position = s.camera.position + Vec3{11, 0, 7};
  s.tissues.push_back(test::tissue(iso * 0.5f, "outer", {0.9, 0.6, 0.5}));
  s.tissues.back().opacity = 0.4;
  return s;
}

bool same_bytes(const void* a, const void* b, std::size_t n) { return std::memcmp(a, b, n) == 0; }

TEST(Pipeline, SameFrameAndImageAsTheStagesByHand) {
  const auto grid = blob_grid();
  Pipeline pipeline(grid);
  for (const char* filter : {"trilinear", "catmull-rom"}) {
    Scene s = scene_of(*grid, 60);
    s.filter.name = filter;
    Image8 image;
    PipelineTimings t;
    const LayerFrame frame = pipeline.render(s, &image, 1, &t);
    // By hand, the path before the range tree: filter, field, a shell per
    // tissue, the layer renderer on those shells, compositor.
    const auto f = make_filter(s.filter);
    const Field field(*grid, *f);
    std::vector<std::shared_ptr<const Shell>> shells;
    for (const Tissue& tissue : s.tissues)
      shells.push_back(std::make_shared<const Shell>(Shell::build_inclusive(*grid, *f, LayerRenderer::shell_isos(tissue))));
    const LayerRenderer by_hand(*grid, s, shells);
    const LayerFrame expect = by_hand.render(1);
    const Image8 expect_image = Compositor(&field).composite(expect, s);
    ASSERT_GT(frame.stats.hits, 500) << filter;
    ASSERT_EQ(frame.tissues.size(), expect.tissues.size());
    for (std::size_t i = 0; i < frame.tissues.size(); ++i) {
      ASSERT_EQ(frame.tissues[i].depth.size(), expect.tissues[i].depth.size());
      EXPECT_TRUE(same_bytes(frame.tissues[i].depth.data(), expect.tissues[i].depth.data(),
                             expect.tissues[i].depth.size() * sizeof(float))) << filter;
    }
    ASSERT_EQ(image.pixels.size(), expect_image.pixels.size());
    EXPECT_TRUE(same_bytes(image.pixels.data(), expect_image.pixels.data(), image.pixels.size())) << filter;
    EXPECT_GE(t.layers_ms, 0);
    EXPECT_GE(t.composite_ms, 0);
  }
}

TEST(Pipeline, OneTreePerFilterSharedByEveryIso) {
  const auto grid = blob_grid();
  Pipeline pipeline(grid);
  double built = -1;
  const auto p = pipeline.prepare(FilterSpec{}, &built);
  EXPECT_GT(built, 0);
  ASSERT_TRUE(p->tree && p->tree->usable());
  for (float iso : {20.f, 45.f, 80.f}) {
    PipelineTimings t;
    const auto r = pipeline.layers(scene_of(*grid, iso), &t);
    EXPECT_EQ(r->range_tree().get(), p->tree.get());
    EXPECT_EQ(t.prepare_ms, 0);  // nothing built for an iso change
  }
  EXPECT_EQ(pipeline.prepare(FilterSpec{}, &built).get(), p.get());
  EXPECT_EQ(built, 0);
  FilterSpec c1{"cubic", 0.0, 0.5, {}}, c2{"cubic", 0.0, 0.75, {}};
  const auto q1 = pipeline.prepare(c1), q2 = pipeline.prepare(c2);
  EXPECT_NE(q1.get(), q2.get());
  EXPECT_NE(q1.get(), p.get());
}

TEST(Pipeline, RefusesABadFilterWithoutAnEntry) {
  const auto grid = blob_grid();
  Pipeline pipeline(grid);
  FilterSpec bad{"no-such-filter", {}, {}, {}};
  EXPECT_THROW(pipeline.prepare(bad), std::invalid_argument);
  Scene s = scene_of(*grid, 60);
  s.filter = bad;
  Image8 image;
  EXPECT_THROW(pipeline.render(s, &image), std::invalid_argument);
  EXPECT_TRUE(image.pixels.empty());
  EXPECT_THROW(Pipeline(nullptr), std::invalid_argument);
}

TEST(Pipeline, ImageIndependentOfThreads) {
  const auto grid = blob_grid();
  Pipeline pipeline(grid);
  const Scene s = scene_of(*grid, 50);
  Image8 one, two;
  const LayerFrame a = pipeline.render(s, &one, 1), b = pipeline.render(s, &two, 2);
  ASSERT_FALSE(one.pixels.empty());
  EXPECT_EQ(one.pixels, two.pixels);
  EXPECT_EQ(a.stats.counters.samples, b.stats.counters.samples);
}

// core/memory_policy.h: under the process's malloc policy (what `isocast`
// sets in main), a frame after the first few reuses the freed buffers of
// the one before instead of faulting in fresh pages (2.3 ms per MB on the
// machine measured). Counted as minor page faults over five frames of
// 512x512, two tissues, two layers (about 21 MB of layer buffers each).
TEST(Pipeline, FramesReuseFreedBuffersUnderTheMemoryPolicy) {
  if (!keep_freed_frame_memory()) GTEST_SKIP() << "malloc is not glibc's (a sanitizer's), or GLIBC_TUNABLES sets it";
  const auto grid = blob_grid();
  Pipeline pipeline(grid);
  Scene s = scene_of(*grid, 60);
  s.width = s.height = 512;
  Image8 image;
  LayerFrame frame;
  for (int i = 0; i < 3; ++i) frame = pipeline.render(s, &image, 1);
  std::size_t frame_bytes = 0;
  for (const LayerBuffers& b : frame.tissues)
    frame_bytes += (b.depth.size() + b.normal.size() + b.known_lo.size() + b.known_hi.size()) * sizeof(float) + b.count.size();
  ASSERT_GT(frame_bytes, 10u << 20);
  const auto faults = [] {
    rusage u{};
    getrusage(RUSAGE_SELF, &u);
    return u.ru_minflt;
  };
  const long before = faults();
  for (int i = 0; i < 5; ++i) frame = pipeline.render(s, &image, 1);
  const double per_frame = (faults() - before) / 5.0;
  const double frame_pages = static_cast<double>(frame_bytes) / 4096;
  EXPECT_LT(per_frame, frame_pages / 10) << frame_pages << " pages of layer buffers per frame";
}

}  // namespace
}  // namespace isocast
