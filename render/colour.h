// Colour (Bosma 2000, ch. 8.5): a shaded grey value g in [0, 1] to RGB.
// HLS (ch. 8.5.2): lightness g, the tissue's hue, and the saturation adapted
// to g, s (1 - g) for g < 0.5 and s g for g >= 0.5 (THESIS-NOTES.md), so
// highlights (g -> 1) turn white and R, G, B are smooth (quadratic) in g.
// Plain RGB: RGB = color * g.
#pragma once

#include <array>
#include <vector>

#include "render/scene.h"

namespace isocast {

using Rgb = std::array<double, 3>;

// Foley & van Dam HLS -> RGB; hue in degrees, lightness and saturation in [0, 1].
Rgb hls_to_rgb(double hue_deg, double lightness, double saturation);
double adapted_saturation(double saturation, double g);
// The colour of grey value g (clamped to [0, 1]) by the closed form.
Rgb hls_colour(double hue_deg, double saturation, double g);

// A per-tissue colour table: kEntries nodes over g in [0, 1], linear
// between them.
class ColourTable {
 public:
  static constexpr int kEntries = 1024;

  // HLS when use_hls, else color * g.
  ColourTable(bool use_hls, double hue_deg, double saturation, const std::array<double, 3>& color);
  static ColourTable for_tissue(const Tissue& t) { return {t.use_hls, t.hue, t.saturation, t.color}; }
  static ColourTable for_plane(const CutPlane& p) { return {p.use_hls, p.hue, p.saturation, p.color}; }

  // out: 3 floats. g outside [0, 1] is clamped.
  void lookup(float g, float* out) const {
    const float x = (g <= 0 ? 0.f : (g >= 1 ? 1.f : g)) * (kEntries - 1);
    int k = static_cast<int>(x);
    if (k > kEntries - 2) k = kEntries - 2;
    const float f = x - k;
    const float* a = &rgb_[3 * k];
    for (int c = 0; c < 3; ++c) out[c] = a[c] + f * (a[c + 3] - a[c]);
  }

 private:
  std::vector<float> rgb_;  // 3 per entry
};

}  // namespace isocast
