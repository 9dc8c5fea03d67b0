// The iso-independent acceleration structure: a conservative bound
// [lo, hi] of the reconstructed field F over every brick of kBrick^3
// cells, and an implicit min/max pyramid above the bricks (each node the
// union of its 2x2x2 children) -- the "implicit KD-tree" of Wald et al.
// 2005, "Faster isosurface ray tracing using implicit KD-trees", in its
// octree form, as Open VKL's value-range iterators and NanoVDB's
// hierarchical DDA use it. Built once per volume and filter (one pass over
// the samples); every tissue and every iso-value then shares it: a node is
// skipped for an iso-value set when no iso-value lies strictly inside its
// bound (RangeSkip in traverse.h), so an iso change reads no sample.
//
// The bound of a brick is the shell's per-cell bound (shell.h) taken over
// the union of its cells' support windows: trilinear, the range of the
// samples at its cells' corners; any other filter, c +- L^3 r over the
// samples i-1..i+2 per axis of its cells (c, r their mid-point and
// half-range, L the per-axis Lebesgue constant), or +- L^3 max|D| without a
// partition of unity. Both are monotone in the sample range, so a brick's
// bound contains each of its cells' bounds, and a node's its children's.
#pragma once

#include <cstdint>
#include <vector>

#include "render/filter.h"
#include "render/grid.h"

namespace isocast {

struct RangeTreeStats {
  double build_ms = 0;
  std::int64_t bytes = 0;        // every level's bounds
  std::int64_t sample_bytes = 0; // the grid's samples, for comparison
  // How many times the build reads the samples from memory: each sample
  // slab once per brick slab whose k-window holds it (1.25 trilinear, 1.75
  // with four taps, for many slabs); the rows shared by neighbouring brick
  // rows come from the cache.
  double sample_passes = 0;
  int levels = 0;
};

// One level of a min/max pyramid from the level below: node (i, j, k)
// bounds the up to 2x2x2 children (2i.., 2j.., 2k..) of the n[0] x n[1] x
// n[2] fine nodes (NaN bounds ignored).
void coarser_bounds(const int n[3], const std::vector<float>& lo, const std::vector<float>& hi, int out_n[3],
                    std::vector<float>* out_lo, std::vector<float>* out_hi);

class RangeTree {
 public:
  // Brick edge in cells: 4 (half the shell's macro-cell) so a ray also
  // skips inside the macro-cells around a surface; 8 bytes per 64 cells,
  // about 3.6 % of float samples with the pyramid.
  static constexpr int kBrick = 4;

  RangeTree() = default;
  // Throws std::invalid_argument when the grid's sample count does not
  // match its dimensions. A grid with fewer than two samples on an axis has
  // no cells there: the tree is empty (usable() is false) and traversal
  // samples every cell.
  static RangeTree build(const Grid& grid, const Filter& filter);

  bool usable() const { return !levels_.empty(); }
  int levels() const { return static_cast<int>(levels_.size()); }
  // Cells per axis (n - 1).
  int cells(int axis) const { return cells_[axis]; }
  // Nodes per axis at a level (level 0: bricks); node (i, j, k) of level l
  // covers bricks [i 2^l, (i+1) 2^l) etc.
  int nodes(int level, int axis) const { return levels_[level].n[axis]; }
  float lo(int level, int i, int j, int k) const { return levels_[level].lo[at(level, i, j, k)]; }
  float hi(int level, int i, int j, int k) const { return levels_[level].hi[at(level, i, j, k)]; }
  std::int64_t at(int level, int i, int j, int k) const {
    const Level& l = levels_[level];
    return i + static_cast<std::int64_t>(l.n[0]) * (j + static_cast<std::int64_t>(l.n[1]) * k);
  }
  const std::vector<float>& lo_level(int level) const { return levels_[level].lo; }
  const std::vector<float>& hi_level(int level) const { return levels_[level].hi; }
  // Whether the bounds hold for `filter`: they depend on its taps, its
  // Lebesgue constant and whether it reproduces constants, nothing else.
  bool fits(const Filter& filter) const;
  // Whether the tree was built for this grid's dimensions.
  bool fits(const Grid& grid) const;
  const RangeTreeStats& stats() const { return stats_; }

 private:
  struct Level {
    int n[3] = {0, 0, 0};
    std::vector<float> lo, hi;
  };
  int cells_[3] = {0, 0, 0};
  std::vector<Level> levels_;
  int taps_ = 0;
  double lebesgue_ = 0;
  bool unity_ = false;
  int n_[3] = {0, 0, 0};
  RangeTreeStats stats_;
};

}  // namespace isocast
