#include "render/colour.h"

#include <algorithm>
#include <cmath>

namespace isocast {
namespace {

// One channel of HLS -> RGB (Foley & van Dam, 13.37).
double hls_value(double n1, double n2, double hue) {
  hue = std::fmod(hue, 360.0);
  if (hue < 0) hue += 360;
  if (hue < 60) return n1 + (n2 - n1) * hue / 60;
  if (hue < 180) return n2;
  if (hue < 240) return n1 + (n2 - n1) * (240 - hue) / 60;
  return n1;
}

}  // namespace

Rgb hls_to_rgb(double hue_deg, double l, double s) {
  const double m2 = l <= 0.5 ? l * (1 + s) : l + s - l * s;
  const double m1 = 2 * l - m2;
  return {hls_value(m1, m2, hue_deg + 120), hls_value(m1, m2, hue_deg), hls_value(m1, m2, hue_deg - 120)};
}

// Bosma 2000, ch. 8.5.2 (as THESIS-NOTES.md states it).
double adapted_saturation(double s, double g) { return g < 0.5 ? s * (1 - g) : s * g; }

Rgb hls_colour(double hue_deg, double saturation, double g) {
  g = std::clamp(g, 0.0, 1.0);
  return hls_to_rgb(hue_deg, g, adapted_saturation(saturation, g));
}

ColourTable::ColourTable(bool use_hls, double hue_deg, double saturation, const std::array<double, 3>& color)
    : rgb_(3 * kEntries) {
  for (int k = 0; k < kEntries; ++k) {
    const double g = static_cast<double>(k) / (kEntries - 1);
    const Rgb c = use_hls ? hls_colour(hue_deg, saturation, g) : Rgb{color[0] * g, color[1] * g, color[2] * g};
    for (int a = 0; a < 3; ++a) rgb_[3 * k + a] = static_cast<float>(c[a]);
  }
}

}  // namespace isocast
