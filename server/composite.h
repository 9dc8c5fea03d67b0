// Re-compositing a stored frame without casting a ray: Phong shading (Bosma
// 2000, eq. 4.1) of the nearest visible tissue's stored depth and normal,
// with new colours, visibility, light and shading coefficients.
#pragma once

#include <array>
#include <optional>
#include <vector>

#include "io/image_io.h"
#include "render/renderer.h"
#include "render/shading.h"

namespace isocast::server {

struct TissueLook {
  std::array<double, 3> color{1, 1, 1};
  bool visible = true;
};

struct CompositeParams {
  std::vector<TissueLook> tissues;  // one per tissue of the frame
  // Light direction in camera space (right, up, towards the viewer), unit
  // length; empty: a head light (L = -ray direction, as shade() does).
  std::optional<std::array<double, 3>> light;
  Phong phong;
};

// RGB, row 0 at the top, black where no visible tissue is hit. With a head
// light, every tissue visible and the scene's colours, the image equals
// shade(frame, renderer) byte for byte.
Image8 composite(const Frame& frame, const Scene& scene, const CompositeParams& params);

// The parameters that reproduce shade() for `scene`.
CompositeParams default_composite(const Scene& scene);

}  // namespace isocast::server
