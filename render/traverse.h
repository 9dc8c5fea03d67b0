// The hit iterator between traversal and shading (Bosma 2000, ch. 5, 8.1):
// a world ray, a t-range, a shell and an iso-value in; the first hit out.
//
// The ray is taken to index space (p(t) = M^-1 (o + t d), |d| = 1 in world,
// so t stays in world mm), clipped to the grid box [0, n-1]^3 and walked
// cell by cell with a 3D DDA (render/dda.h). Empty macro-cells and cells
// outside the shell are skipped without sampling. In the other cells the field is sampled
// where the ray leaves the cell (a bilinear interpolation on the face for
// trilinear, section 5.2); the first strict sign change of F - iso is
// refined by bisection and one regula-falsi step (eq. 5.1, 5.2).
//
// Sign rule: a sample exactly equal to iso has no sign. A hit needs a
// sample below and a sample above iso; when samples equal to iso lie
// between them, the hit is the first of those (an exact root). A field that
// touches iso without crossing gives no hit (CONVENTIONS.md).
#pragma once

#include <atomic>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

#include "core/geometry.h"
#include "render/camera.h"
#include "render/grid.h"
#include "render/range_tree.h"

namespace isocast {

class Shell;
class Field;

// How far to refine a bracket: a number of bisections, or bisect until the
// bracket is shorter than epsilon_mm (eq. 7.5). bisections >= 0 wins.
struct Accuracy {
  int bisections = -1;
  double epsilon_mm = 1e-3;
};

enum class Method {
  Iso,        // face sampling + bisection (this thesis)
  FixedStep,  // super-resolution volume rendering (section 4.3): the peer
};

struct TraversalOptions {
  Accuracy accuracy;
  Method method = Method::Iso;
  // Fixed-step: the step in voxels of index-space length along the ray.
  double step_voxels = 0.5;
  // Trilinear only: also find surfaces that enter and leave a cell between
  // two face samples, and the first root when the cubic has several.
  bool exact = false;
};

// Work done for rays, summed in the render stats.
struct RayCounters {
  std::int64_t cells_visited = 0;  // cells sampled (in the shell)
  std::int64_t cells_skipped = 0;  // cells passed without sampling
  std::int64_t samples = 0;        // face samples (fixed step: step samples)
  std::int64_t bisections = 0;
  RayCounters& operator+=(const RayCounters& o) {
    cells_visited += o.cells_visited;
    cells_skipped += o.cells_skipped;
    samples += o.samples;
    bisections += o.bisections;
    return *this;
  }
};

struct Hit {
  double t = std::numeric_limits<double>::infinity();  // mm along the ray
  Vec3 index;                                          // hit point, index space
};

// What the traversal keeps of a shell, built once per shell: the shell, the
// index-space box around its occupied macro-cells (rays are clipped to it
// before the DDA starts) and, per macro-cell, the chessboard distance in
// macro-cells to the nearest occupied one (0: occupied), so a ray leaves a
// whole cube of empty macro-cells in one step.
class ShellSkip {
 public:
  explicit ShellSkip(const Shell& shell);
  const Shell& shell() const { return *shell_; }
  bool empty() const { return empty_; }
  const double* lo() const { return lo_; }
  const double* hi() const { return hi_; }
  int distance(int mi, int mj, int mk) const {
    return dist_[mi + static_cast<std::size_t>(mx_) * (mj + static_cast<std::size_t>(my_) * mk)];
  }

 private:
  const Shell* shell_;
  bool empty_ = true;
  double lo_[3] = {0, 0, 0}, hi_[3] = {0, 0, 0};
  int mx_ = 0, my_ = 0;
  std::vector<std::uint8_t> dist_;
};

// What the traversal keeps of a range tree (range_tree.h) for one tissue's
// iso-values, made per iso change from the tree alone (O(bricks), no
// sample read): per level, whether a node may hold a crossing, and the
// index-space box of the bricks that may. The iso-values are widened to the
// two floats adjacent to each, as Shell::build_inclusive does, so a brick
// or cell is kept when some widened value lies strictly inside its bound.
//
// With a grid (the tree's, the traverser's), also a 64-bit cell mask per
// kept brick (its 4^3 cells, bit i + 4 j + 16 k of the brick): the cells
// whose eight corners' range (NaN corners ignored) holds a widened
// iso-value, the trilinear walk's per-cell corner test made once per kept
// brick, so the walk tests one bit instead of reading eight corners; the
// same cells, so the same hits. A mask is made the first time a ray enters
// its brick (most kept bricks lie behind the surface and are never
// entered; making them all up front cost more than the frame saves) and
// kept in an atomic slot, so threads share it and every frame is the same
// whichever thread made it. Memory: a skip-level byte and a kept bit per
// brick, a byte per node above the bricks (about 1/7 byte per brick), and
// with a grid 8 bytes per kept brick and a count per 64 bricks for the
// slot's rank.
class RangeSkip {
 public:
  // Throws std::invalid_argument for a non-finite iso-value. Keeps a
  // reference to tree (and to grid, when given: it must outlive the skip).
  RangeSkip(const RangeTree& tree, const std::vector<float>& isos, const Grid* grid = nullptr);
  const RangeTree& tree() const { return *tree_; }
  bool empty() const { return empty_; }
  const double* lo() const { return lo_; }
  const double* hi() const { return hi_; }
  // Whether node (i, j, k) of a level holds a kept brick: level 0 from the
  // kept bits, the levels above from their climb (one flat array of bytes).
  bool occupied(int level, int i, int j, int k) const {
    if (level == 0) return kept(brick_index(i, j, k));
    return climb(static_cast<unsigned>(level), i, j, k) == kKept;
  }
  // Node (i, j, k) of a level: kKept when it holds a kept brick, else the
  // highest level whose node around it is empty (level 0: skip_level).
  std::uint8_t climb(unsigned level, int i, int j, int k) const {
    if (level == 0) return skip_level(i, j, k);
    const LevelIndex& l = index_[level];
    return flat_[l.offset + static_cast<std::size_t>(i) +
                 l.nx * (static_cast<std::size_t>(j) + l.ny * static_cast<std::size_t>(k))];
  }
  bool kept(std::size_t brick) const { return (kept_bits_[brick >> 6] >> (brick & 63)) & 1; }
  // Kept bricks.
  std::size_t kept_count() const { return kept_; }
  // Whether a bound [lo, hi] of F may hold a crossing: some widened
  // iso-value strictly inside (NaN bounds hold none).
  bool crosses(float lo, float hi) const {
    for (float q : keys_)
      if (q > lo) return q < hi;
    return false;
  }
  const std::vector<float>& keys() const { return keys_; }
  // Per brick (level 0), the hierarchical DDA's climb precomputed: kKept
  // for a kept brick, else the highest level whose node around it is empty
  // (the level skip_nodes would climb to), so one byte replaces a loop of
  // occupied() lookups per skip step.
  static constexpr std::uint8_t kKept = 0xFF;
  std::uint8_t skip_level(int i, int j, int k) const {
    return skip_level_[static_cast<std::size_t>(i) + bx_ * (static_cast<std::size_t>(j) + by_ * static_cast<std::size_t>(k))];
  }
  std::size_t brick_index(int i, int j, int k) const {
    return static_cast<std::size_t>(i) + bx_ * (static_cast<std::size_t>(j) + by_ * static_cast<std::size_t>(k));
  }
  std::uint8_t skip_level_at(std::size_t brick) const { return skip_level_[brick]; }
  // Calls f(i, j, k) for each kept brick, in brick order, by the kept bits
  // (64 bricks per word).
  template <class F>
  void for_each_kept(F&& f) const {
    for_each_kept(f, 0, kept_bits_.size());
  }
  // The same over the bricks of the kept bits' words [w0, w1): 64 * w0 to
  // 64 * w1 - 1, in brick order (tasks over disjoint ranges of bricks).
  std::size_t kept_words() const { return kept_bits_.size(); }
  template <class F>
  void for_each_kept(F&& f, std::size_t w0, std::size_t w1) const {
    for (std::size_t w = w0; w < w1; ++w)
      for (std::uint64_t bits = kept_bits_[w]; bits != 0; bits &= bits - 1) {
        const std::size_t b = 64 * w + static_cast<std::size_t>(std::countr_zero(bits));
        f(static_cast<int>(b % bx_), static_cast<int>(b / bx_ % by_), static_cast<int>(b / (bx_ * by_)));
      }
  }
  // The grid the cell masks are made from (null: no masks).
  const Grid* mask_grid() const { return mask_grid_; }
  // The cell mask of kept brick (bi, bj, bk) = brick_index(bi, bj, bk)
  // (skip_level_at(brick) == kKept, mask_grid() not null), made on first use.
  std::uint64_t cell_mask(std::size_t brick, int bi, int bj, int bk) const {
    std::atomic<std::uint64_t>& slot = masks_[mask_slot(brick)];
    std::uint64_t m = slot.load(std::memory_order_relaxed);
    // kUnmade is also the mask of a brick with all 64 cells kept: that one
    // is made again at each use (the same value), which is rare and correct.
    if (m == kUnmade) {
      m = make_mask(bi, bj, bk);
      slot.store(m, std::memory_order_relaxed);
    }
    return m;
  }
  // Bytes of the cell masks and their rank index (0 without a grid).
  std::size_t mask_bytes() const {
    return mask_grid_ ? kept_ * sizeof(std::uint64_t) + block_rank_.size() * sizeof(std::uint32_t) : 0;
  }
  // Bytes of everything the skip holds: skip levels, kept bits, the levels'
  // occupancy, the cell masks.
  std::size_t bytes() const {
    return bricks_ + kept_bits_.size() * sizeof(std::uint64_t) + flat_.size() + mask_bytes();
  }

 private:
  const RangeTree* tree_;
  std::vector<float> keys_;
  std::unique_ptr<std::uint8_t[]> skip_level_;  // per brick
  std::size_t bricks_ = 0, bx_ = 0, by_ = 0;
  struct LevelIndex {
    std::size_t offset = 0, nx = 0, ny = 0;
  };
  std::vector<LevelIndex> index_;   // per level (level 0's unused)
  std::vector<std::uint8_t> flat_;  // per node of levels 1 and up, level by level: climb()
  void build_masks(const Grid& grid);
  std::uint64_t make_mask(int bi, int bj, int bk) const;
  // The slot of a kept brick: kept bricks before its block of 64, plus
  // those before it in the block (a popcount written out: baseline x86-64
  // has no popcnt instruction, and the library call costs more).
  std::size_t mask_slot(std::size_t brick) const {
    std::uint64_t x = kept_bits_[brick >> 6] & ((std::uint64_t{1} << (brick & 63)) - 1);
    x = x - ((x >> 1) & 0x5555555555555555ull);
    x = (x & 0x3333333333333333ull) + ((x >> 2) & 0x3333333333333333ull);
    x = (x + (x >> 4)) & 0x0F0F0F0F0F0F0F0Full;
    return block_rank_[brick >> 6] + static_cast<std::size_t>((x * 0x0101010101010101ull) >> 56);
  }
  static constexpr std::uint64_t kUnmade = ~std::uint64_t{0};
  const Grid* mask_grid_ = nullptr;
  bool avx2_masks_ = false;  // simd::active() when the masks' slots were made
  std::vector<std::uint64_t> kept_bits_;   // per brick: kept (64 bricks per word)
  std::vector<std::uint32_t> block_rank_;  // per 64 bricks: kept bricks before
  std::size_t kept_ = 0;
  std::unique_ptr<std::atomic<std::uint64_t>[]> masks_;  // per kept brick, in brick order
  bool empty_ = true;
  double lo_[3] = {0, 0, 0}, hi_[3] = {0, 0, 0};
};

// A crossing found by the trilinear walk and left unrefined (first_hit's
// `defer`), for Traverser::refine to bisect several side by side: one
// ray's bisection is a chain of dependent cubics (~20 cycles a level),
// while the chains of different rays are independent.
struct Bracket {
  bool pending = false;   // set by first_hit: the hit is this bracket's root
  double k[4] = {};       // the field along the ray in the cell, k0 + k1 s + k2 s^2 + k3 s^3, s = t - t0
  double t0 = 0, ta = 0, ga = 0, tb = 0, gb = 0;  // the bracket and its values (F - iso)
  double a[3] = {}, b[3] = {};                    // the index ray (the hit point is a + t b)
};

class Traverser {
 public:
  // field: the reconstruction to sample; null means trilinear, which uses a
  // specialised path. The grid and field must outlive the traverser.
  Traverser(const Grid& grid, const TraversalOptions& options, const Field* field = nullptr);

  // First hit of `iso` along the world ray with t in [t0, t1]. shell may be
  // null (every cell is sampled); when given it must be built for this iso
  // (or a set containing it) and the traverser's filter.
  bool first_hit(const Ray& ray, float iso, const ShellSkip* skip, Hit* hit,
                 RayCounters* counters, double t0 = 0,
                 double t1 = std::numeric_limits<double>::infinity()) const;
  // The same with a bare shell (builds its ShellSkip per call: O(macro-cells)).
  bool first_hit(const Ray& ray, float iso, const Shell* shell, Hit* hit, RayCounters* counters,
                 double t0 = 0, double t1 = std::numeric_limits<double>::infinity()) const;
  bool first_hit(const Ray& ray, float iso, std::nullptr_t, Hit* hit, RayCounters* counters,
                 double t0 = 0, double t1 = std::numeric_limits<double>::infinity()) const {
    return first_hit(ray, iso, static_cast<const ShellSkip*>(nullptr), hit, counters, t0, t1);
  }

  // The same, skipping with a range tree (range_tree.h): the largest node
  // empty for the iso-value first (a hierarchical DDA), then, inside a kept
  // brick, the cells whose bound holds no crossing: from `cells` when
  // given (a shell built for the same iso-values and filter), else from
  // the cell's eight corners (trilinear; the same test as the shell's, so
  // the same cells are sampled), else every cell of the kept bricks.
  // `range` must be made for iso (or a set containing it) with a tree
  // built for the traverser's grid and filter. t_lead: where the ray may
  // first reach a kept brick of `range` at the earliest (a conservative
  // bound, as the frame's coverage gives it); the walk takes its start
  // sample as without it, then leaves the cells before t_lead unwalked (the
  // same hit; the same counters).
  // defer: where the trilinear walk may leave its crossing unrefined
  // (defer->pending, *hit untouched; the true result is the same) for
  // refine(); null refines at once.
  bool first_hit(const Ray& ray, float iso, const RangeSkip& range, const Shell* cells, Hit* hit,
                 RayCounters* counters, double t0 = 0,
                 double t1 = std::numeric_limits<double>::infinity(),
                 double t_lead = -std::numeric_limits<double>::infinity(), Bracket* defer = nullptr) const;
  // The hits of n deferred brackets, several bisected side by side: the
  // same midpoints, choices, stops and bits as first_hit without `defer`;
  // their bisections added to counters.
  void refine(const Bracket* const* brackets, int n, Hit* hits, RayCounters* counters) const;

  const Grid& grid() const { return grid_; }
  const TraversalOptions& options() const { return options_; }
  // Whether the traverser samples with the trilinear path (no Field).
  bool trilinear() const { return field_ == nullptr; }

 private:
  template <class... Skip>
  bool walk(const Ray& ray, float iso, Hit* hit, RayCounters* counters, double t0, double t1, double t_lead,
            Bracket* defer, const Skip&... skip) const;

  const Grid& grid_;
  TraversalOptions options_;
  const Field* field_;
  bool avx2_ = false;  // refine()'s lanes: simd::active() when made
};

}  // namespace isocast
