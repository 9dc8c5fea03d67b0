#include "server/composite.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace isocast::server {

CompositeParams default_composite(const Scene& scene) {
  CompositeParams p;
  for (const Tissue& t : scene.tissues) p.tissues.push_back({t.color, true});
  return p;
}

namespace {

// The nearest visible tissue at pixel `pix`, or -1.
int nearest_visible(const Frame& frame, const CompositeParams& params, std::size_t pix) {
  int best = -1;
  float depth = std::numeric_limits<float>::infinity();
  for (std::size_t t = 0; t < frame.tissues.size(); ++t)
    if (params.tissues[t].visible && frame.tissues[t].depth[pix] < depth) {
      depth = frame.tissues[t].depth[pix];
      best = static_cast<int>(t);
    }
  return best;
}

}  // namespace

Image8 composite(const Frame& frame, const Scene& scene, const CompositeParams& params) {
  if (params.tissues.size() != frame.tissues.size())
    throw std::invalid_argument("tissues: expected one entry per tissue of the render");
  const Camera camera(scene.camera, frame.width, frame.height);
  // A fixed light in camera space, turned into world space once.
  Vec3 fixed_light{0, 0, 0};
  if (params.light) {
    const auto& l = *params.light;
    fixed_light = camera.right() * l[0] + camera.up() * l[1] - camera.forward() * l[2];
    fixed_light = fixed_light / length(fixed_light);
  }
  const Phong& ph = params.phong;
  Image8 img;
  img.width = frame.width;
  img.height = frame.height;
  img.channels = 3;
  img.pixels.assign(static_cast<std::size_t>(img.width) * img.height * 3, 0);
  for (int py = 0; py < frame.height; ++py)
    for (int px = 0; px < frame.width; ++px) {
      const std::size_t pix = static_cast<std::size_t>(py) * frame.width + px;
      const int best = nearest_visible(frame, params, pix);
      if (best < 0) continue;
      const float* nf = &frame.tissues[best].normal[3 * pix];
      const Vec3 n{nf[0], nf[1], nf[2]};
      // Eq. 4.1: I = A + D (N.L) + S (R.O)^n, O = -ray direction,
      // R = 2 (N.L) N - L so R.O = 2 (N.L)(N.O) - L.O; with the head light
      // L = O this is 2 (N.L)^2 - 1, the form shade() evaluates.
      const Vec3 o = -camera.ray(px, py).dir;
      double ndl, rdo;
      if (params.light) {
        ndl = std::clamp(dot(n, fixed_light), 0.0, 1.0);
        rdo = ndl > 0 ? std::max(0.0, 2 * ndl * dot(n, o) - dot(fixed_light, o)) : 0.0;
      } else {
        ndl = std::clamp(dot(n, o), 0.0, 1.0);
        rdo = std::max(0.0, 2 * ndl * ndl - 1);
      }
      const double spec = ph.specular * std::pow(rdo, ph.shininess);
      const auto& color = params.tissues[best].color;
      for (int c = 0; c < 3; ++c) {
        const double v = color[c] * (ph.ambient + ph.diffuse * ndl) + spec;
        img.pixels[3 * pix + c] = static_cast<std::uint8_t>(std::lround(255 * std::clamp(v, 0.0, 1.0)));
      }
    }
  return img;
}

}  // namespace isocast::server
