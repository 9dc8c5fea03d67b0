// The binary shell (Bosma 2000, ch. 8.1, 8.3): one bit per cell, set when
// the reconstructed field may cross an iso-value inside the cell, plus a
// coarse level of macro-cells (occupied iff any of their cells is in the
// shell) for skipping empty space in large steps.
#pragma once

#include <cstdint>
#include <vector>

#include "render/filter.h"
#include "render/grid.h"

namespace isocast {

struct ShellStats {
  double build_ms = 0;
  std::int64_t bytes = 0;        // bit volume + hierarchy
  std::int64_t cells = 0;        // (nx-1)(ny-1)(nz-1)
  std::int64_t cells_in_shell = 0;
};

class Shell {
 public:
  // Macro-cell edge in cells.
  static constexpr int kMacro = 8;

  // A shell for one or several iso-values (sorted and de-duplicated
  // internally). Conservative for `filter`: a cell is left out only when
  // F - iso, F reconstructed with it, cannot change sign inside the cell
  // (F may still touch iso there, e.g. on a face where all samples = iso).
  // A cell is in the shell when the bound of F over it, [lo, hi], has
  // lo < iso < hi for some iso (a hit is a sign change of F - iso):
  // trilinear takes the eight corners, bit-parallel; every other filter
  // the samples i-1..i+2 per axis (clamped), c +- L r with c, r their
  // mid-point and half-range and L the filter's Lebesgue constant.
  // Throws std::invalid_argument for a non-finite iso-value.
  static Shell build(const Grid& grid, const Filter& filter, std::vector<float> isos);
  // The shell the renderers use: build() keeps a cell when lo < iso < hi;
  // building for the two floats adjacent to each iso widens that to
  // lo <= iso <= hi with lo < hi, so a surface through samples exactly equal
  // to iso (F = iso on a face between a cell below and one above) is kept.
  static Shell build_inclusive(const Grid& grid, const Filter& filter, const std::vector<float>& isos);

  // Cell (i, j, k) spans [i, i+1] x [j, j+1] x [k, k+1] in index space.
  int cells_x() const { return cx_; }
  int cells_y() const { return cy_; }
  int cells_z() const { return cz_; }
  // Bits are packed 64 cells to a word along i; each row (j, k) of cells
  // starts on a fresh word (words_per_row() of them, unused bits zero).
  bool contains(int i, int j, int k) const { return (row(j, k)[i >> 6] >> (i & 63)) & 1u; }
  int words_per_row() const { return wpr_; }
  const std::uint64_t* row(int j, int k) const {
    return bits_.data() + (j + static_cast<std::int64_t>(cy_) * k) * wpr_;
  }
  // Macro-cell (mi, mj, mk) covers cells [mi*kMacro, (mi+1)*kMacro) etc.
  int macro_x() const { return mx_; }
  int macro_y() const { return my_; }
  int macro_z() const { return mz_; }
  bool macro_occupied(int mi, int mj, int mk) const {
    return macro_[mi + static_cast<std::int64_t>(mx_) * (mj + static_cast<std::int64_t>(my_) * mk)] != 0;
  }
  const std::vector<float>& isos() const { return isos_; }
  const ShellStats& stats() const { return stats_; }

 private:
  int cx_ = 0, cy_ = 0, cz_ = 0;
  int wpr_ = 0;
  int mx_ = 0, my_ = 0, mz_ = 0;
  std::vector<std::uint64_t> bits_;
  std::vector<std::uint8_t> macro_;
  std::vector<float> isos_;
  ShellStats stats_;
  friend class ShellBuilder;
};

}  // namespace isocast
