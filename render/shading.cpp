#include "render/shading.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "render/camera.h"

namespace isocast {

Image8 shade(const LayerFrame& frame, const Scene& scene, const Phong& phong) {
  if (frame.width != scene.width || frame.height != scene.height || frame.tissues.size() != scene.tissues.size())
    throw std::invalid_argument("shade: the frame is not of this scene");
  const Camera camera(scene.camera, scene.width, scene.height);
  Image8 img;
  img.width = frame.width;
  img.height = frame.height;
  img.channels = 3;
  img.pixels.assign(static_cast<std::size_t>(img.width) * img.height * 3, 0);
  const auto& tissues = scene.tissues;
  for (int py = 0; py < frame.height; ++py)
    for (int px = 0; px < frame.width; ++px) {
      const std::size_t pix = static_cast<std::size_t>(py) * frame.width + px;
      // The nearest tissue: tissues combine by depth (ch. 8.7).
      int best = -1;
      float depth = std::numeric_limits<float>::infinity();
      for (std::size_t t = 0; t < frame.tissues.size(); ++t)
        if (frame.tissues[t].count[pix] > 0 && frame.tissues[t].depth[pix] < depth) {
          depth = frame.tissues[t].depth[pix];
          best = static_cast<int>(t);
        }
      if (best < 0) continue;
      const float* nf = &frame.tissues[best].normal[3 * pix];
      const Vec3 n{nf[0], nf[1], nf[2]};
      // Head light: L = O = -ray direction, so R.O = 2 (N.L)^2 - 1.
      const Vec3 l = -camera.ray(px, py).dir;
      const double ndl = std::clamp(dot(n, l), 0.0, 1.0);
      const double rdo = std::max(0.0, 2 * ndl * ndl - 1);
      const double spec = phong.specular * std::pow(rdo, phong.shininess);
      for (int c = 0; c < 3; ++c) {
        const double v = tissues[best].color[c] * (phong.ambient + phong.diffuse * ndl) + spec;
        img.pixels[3 * pix + c] = static_cast<std::uint8_t>(std::lround(255 * std::clamp(v, 0.0, 1.0)));
      }
    }
  return img;
}

}  // namespace isocast
