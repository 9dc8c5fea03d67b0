// Sort-last merge of depth layers (render/layer_merge.h): K slabs' frames
// merged by depth give the frame one node casts through the whole volume.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "render/grid.h"
#include "render/layer_merge.h"
#include "render/layers.h"
#include "render/scene.h"

namespace isocast {
namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

LayerFrame empty_frame(int w, int h, int layers, int tissues) {
  LayerFrame f;
  f.width = w;
  f.height = h;
  f.layers = layers;
  f.tissues.resize(tissues);
  for (LayerBuffers& b : f.tissues) {
    b.depth.assign(f.pixels() * layers, kInf);
    b.normal.assign(3 * f.pixels() * layers, 0.f);
    b.count.assign(f.pixels(), 0);
    b.known_lo.assign(f.pixels(), kInf);
    b.known_hi.assign(f.pixels(), -kInf);
  }
  return f;
}

// Keeps the first `layers` crossings of `list` inside [lo, hi) as a cast
// through that ray interval keeps them (known_hi at the last one when full).
void keep(LayerFrame* f, int t, std::size_t p, const std::vector<std::pair<float, float>>& list, float lo, float hi) {
  LayerBuffers& b = f->tissues[t];
  const std::size_t pixels = f->pixels();
  b.known_lo[p] = lo;
  b.known_hi[p] = hi;
  int n = 0;
  for (const auto& [depth, nx] : list) {
    if (depth < lo || depth >= hi || n == f->layers) continue;
    b.depth[n * pixels + p] = depth;
    b.normal[3 * (n * pixels + p)] = nx;
    b.normal[3 * (n * pixels + p) + 2] = -1.f;
    ++n;
    if (n == f->layers) b.known_hi[p] = depth;
  }
  b.count[p] = static_cast<std::uint8_t>(n);
}

// Random crossing lists; each ray split by two depths into three slabs,
// which the ray meets in either order (slab 2 first on half the pixels,
// as a ray travelling the other way along the slab axis does). The merge
// equals the whole ray's first `layers` crossings bit for bit.
TEST(LayerMerge, ThreeSlabsGiveTheWholeRaysLayersBitForBit) {
  const int w = 37, h = 23, layers = 3, tissues = 2;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> depth(0.f, 300.f), normal(-1.f, 1.f);
  std::uniform_int_distribution<int> how_many(0, 7);
  LayerFrame whole = empty_frame(w, h, layers, tissues);
  std::vector<LayerFrame> slab(3, empty_frame(w, h, layers, tissues));
  for (int t = 0; t < tissues; ++t)
    for (std::size_t p = 0; p < whole.pixels(); ++p) {
      std::vector<std::pair<float, float>> list(how_many(rng));
      for (auto& c : list) c = {depth(rng), normal(rng)};
      std::sort(list.begin(), list.end());
      float a = 100.f + depth(rng) / 10, b = 200.f + depth(rng) / 10;
      if (p % 7 == 0 && !list.empty() && list[0].first < b) a = list[0].first;  // a crossing on a seam goes to the later slab
      keep(&whole, t, p, list, 0.f, kInf);
      const bool reversed = p % 2 == 1;
      keep(&slab[reversed ? 2 : 0], t, p, list, 0.f, a);
      keep(&slab[1], t, p, list, a, b);
      keep(&slab[reversed ? 0 : 2], t, p, list, b, kInf);
    }
  const LayerFrame merged = merge_slab_layers({&slab[0], &slab[1], &slab[2]});
  ASSERT_EQ(merged.tissues.size(), whole.tissues.size());
  int full = 0;
  for (int t = 0; t < tissues; ++t) {
    const LayerBuffers &m = merged.tissues[t], &o = whole.tissues[t];
    EXPECT_EQ(m.count, o.count);
    EXPECT_TRUE(same_bits(m.depth, o.depth));
    EXPECT_TRUE(same_bits(m.normal, o.normal));
    EXPECT_TRUE(same_bits(m.known_lo, o.known_lo));
    EXPECT_TRUE(same_bits(m.known_hi, o.known_hi));
    for (std::size_t p = 0; p < whole.pixels(); ++p)
      if (m.known_hi[p] != o.known_hi[p]) {
        ADD_FAILURE() << "pixel " << p << " count " << int(o.count[p]) << " merged hi " << m.known_hi[p] << " whole hi " << o.known_hi[p]
                      << " slabs " << slab[0].tissues[t].known_lo[p] << ".." << slab[0].tissues[t].known_hi[p] << " #" << int(slab[0].tissues[t].count[p]) << ", "
                      << slab[1].tissues[t].known_lo[p] << ".." << slab[1].tissues[t].known_hi[p] << " #" << int(slab[1].tissues[t].count[p]) << ", "
                      << slab[2].tissues[t].known_lo[p] << ".." << slab[2].tissues[t].known_hi[p] << " #" << int(slab[2].tissues[t].count[p]);
        break;
      }
    for (std::uint8_t c : o.count) full += c == layers;
  }
  EXPECT_GT(full, 100);  // lists cut short within a slab and across slabs both occur
}

// A ray not cast through its middle slab (an empty interval there): the
// merge stops at the gap, knowing the first slab only.
TEST(LayerMerge, AGapEndsWhatIsKnown) {
  LayerFrame a = empty_frame(1, 1, 4, 1), b = empty_frame(1, 1, 4, 1), c = empty_frame(1, 1, 4, 1);
  const std::vector<std::pair<float, float>> list{{10, 0}, {50, 0}, {150, 0}, {250, 0}};
  keep(&a, 0, 0, list, 0, 100);
  keep(&c, 0, 0, list, 200, kInf);  // b: not cast
  const LayerFrame m = merge_slab_layers({&a, &b, &c});
  EXPECT_EQ(m.tissues[0].count[0], 2);
  EXPECT_EQ(m.tissues[0].known_lo[0], 0.f);
  EXPECT_EQ(m.tissues[0].known_hi[0], 100.f);
  EXPECT_EQ(m.tissues[0].depth[1], 50.f);
  EXPECT_EQ(m.tissues[0].depth[2], kInf);
  LayerFrame other = empty_frame(2, 1, 4, 1);
  EXPECT_THROW(merge_slab_layers({&a, &other}), std::invalid_argument);
  EXPECT_THROW(merge_slab_layers({}), std::invalid_argument);
}

// Real casts: three slabs of nested spheres, cut at two planes of constant z
// (each slab's frame cast with the other slabs' side cut away, as a node
// holding that slab casts it), merged, against the frame of the whole grid.
TEST(LayerMerge, CastSlabsMergeToTheWholeCast) {
  const int n = 40;
  std::vector<float> v;
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i)
        v.push_back(static_cast<float>(std::sqrt((i - 19.3) * (i - 19.3) + (j - 20.1) * (j - 20.1) + (k - 19.7) * (k - 19.7))));
  const Grid g = Grid::make(n, n, n, std::move(v));
  Scene s = default_scene(g, 15.f);
  s.width = 48;
  s.height = 40;
  s.layers = 3;
  Tissue inner = s.tissues[0];
  inner.iso = 8.f;
  s.tissues.push_back(inner);
  s.camera.position = s.camera.position + Vec3{7, 3, 11};  // oblique: rays cross the planes
  const LayerFrame whole = LayerRenderer(g, s).render(1);
  const double z1 = 13.37, z2 = 26.11;  // between sample planes
  auto slab = [&](std::vector<CutPlane> planes) {
    Scene c = s;
    c.cut_planes = std::move(planes);
    return LayerRenderer(g, c).render(1);
  };
  CutPlane below{Vec3{0, 0, z1}, Vec3{0, 0, 1}}, above1{Vec3{0, 0, z1}, Vec3{0, 0, -1}};
  CutPlane below2{Vec3{0, 0, z2}, Vec3{0, 0, 1}}, above2{Vec3{0, 0, z2}, Vec3{0, 0, -1}};
  const LayerFrame s0 = slab({below}), s1 = slab({above1, below2}), s2 = slab({above2});
  const LayerFrame merged = merge_slab_layers({&s2, &s0, &s1});  // any order
  const double eps = s.traversal.accuracy.epsilon_mm;
  int pairs = 0, crossings = 0;
  for (std::size_t t = 0; t < whole.tissues.size(); ++t) {
    const LayerBuffers &m = merged.tissues[t], &o = whole.tissues[t];
    for (std::size_t p = 0; p < whole.pixels(); ++p) {
      ASSERT_EQ(m.count[p], o.count[p]) << "tissue " << t << " pixel " << p;
      pairs += o.count[p] > 0;
      for (int l = 0; l < o.count[p]; ++l, ++crossings) {
        const std::size_t at = l * whole.pixels() + p;
        // Both roots refined to within epsilon_mm of the same crossing.
        EXPECT_NEAR(m.depth[at], o.depth[at], 2 * eps + 1e-5 * o.depth[at]) << t << " " << p << " " << l;
        for (int c = 0; c < 3; ++c) EXPECT_NEAR(m.normal[3 * at + c], o.normal[3 * at + c], 1e-3);
      }
    }
  }
  EXPECT_GT(pairs, 800);
  EXPECT_GT(crossings, 1500);
}

}  // namespace
}  // namespace isocast
