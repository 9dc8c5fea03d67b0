// Sort-last merge of depth layers (docs/SCALING.md, "A volume larger than
// one node"; Molnar et al. 1994): K frames of one view, each cast through
// one slab of the volume (its rays clipped to the slab's planes as cut
// planes clip them, render/layers.h), merged into the frame one node would
// have cast through the whole volume. A tissue's layers are its crossing
// list along the ray (Bosma 2000, ch. 8.6), and the slabs cut each ray into
// disjoint intervals, so per pixel and tissue the merge takes the slabs in
// the order of their known intervals along the ray and concatenates their
// crossings, cut to `layers`: no depth is recomputed, so it is exact.
//
// Known intervals: the merged one starts at the first slab's; it ends at
// the last kept crossing once `layers` are kept (as a cast does), else at
// the end of the last slab reached without a gap. A slab whose interval
// does not start where the previous one ended (a gap: that slab was not
// cast there) ends the merge of that pixel: crossings past a gap are not
// known to be the next ones.
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "render/layers.h"

namespace isocast {

// Throws std::invalid_argument when the frames differ in size, layers or
// tissue count (or there are none, or more than 64).
inline LayerFrame merge_slab_layers(const std::vector<const LayerFrame*>& slabs) {
  if (slabs.empty() || slabs.size() > 64) throw std::invalid_argument("merge_slab_layers: 1 to 64 slabs");
  const LayerFrame& first = *slabs[0];
  for (const LayerFrame* s : slabs)
    if (s->width != first.width || s->height != first.height || s->layers != first.layers ||
        s->tissues.size() != first.tissues.size())
      throw std::invalid_argument("merge_slab_layers: the slabs' frames differ in size, layers or tissues");
  LayerFrame out;
  out.width = first.width;
  out.height = first.height;
  out.layers = first.layers;
  const std::size_t pixels = out.pixels();
  const int L = out.layers;
  const std::size_t K = slabs.size();
  out.tissues.resize(first.tissues.size());
  for (const LayerFrame* s : slabs) {
    out.stats.rays += s->stats.rays;
    out.stats.render_ms = std::max(out.stats.render_ms, s->stats.render_ms);
  }
  for (std::size_t t = 0; t < out.tissues.size(); ++t) {
    LayerBuffers& m = out.tissues[t];
    m.depth.assign(pixels * L, std::numeric_limits<float>::infinity());
    m.normal.assign(3 * pixels * L, 0.f);
    m.count.assign(pixels, 0);
    m.known_lo.assign(pixels, std::numeric_limits<float>::infinity());
    m.known_hi.assign(pixels, -std::numeric_limits<float>::infinity());
    std::array<std::uint8_t, 64> order{};
    for (std::size_t p = 0; p < pixels; ++p) {
      // The slabs this ray was cast through, front to back (insertion sort: K is small).
      std::size_t n = 0;
      for (std::size_t k = 0; k < K; ++k) {
        const LayerBuffers& b = slabs[k]->tissues[t];
        if (!(b.known_lo[p] <= b.known_hi[p])) continue;  // not cast there
        std::size_t at = n++;
        for (; at > 0 && slabs[order[at - 1]]->tissues[t].known_lo[p] > b.known_lo[p]; --at) order[at] = order[at - 1];
        order[at] = static_cast<std::uint8_t>(k);
      }
      if (n == 0) continue;
      int kept = 0;
      float lo = slabs[order[0]]->tissues[t].known_lo[p], hi = lo;
      for (std::size_t i = 0; i < n && kept < L; ++i) {
        const LayerBuffers& b = slabs[order[i]]->tissues[t];
        if (i > 0 && b.known_lo[p] != hi) break;  // a gap: nothing known past it
        for (int l = 0; l < b.count[p] && kept < L; ++l, ++kept) {
          const std::size_t from = l * pixels + p, to = kept * pixels + p;
          m.depth[to] = b.depth[from];
          std::copy_n(&b.normal[3 * from], 3, &m.normal[3 * to]);
        }
        hi = b.known_hi[p];
      }
      m.count[p] = static_cast<std::uint8_t>(kept);
      m.known_lo[p] = lo;
      m.known_hi[p] = kept == L ? m.depth[(L - 1) * pixels + p] : hi;
      out.stats.hits += kept;
    }
  }
  return out;
}

}  // namespace isocast
