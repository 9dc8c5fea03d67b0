// A plain head-light Phong shading (Bosma 2000, eq. 4.1) of the nearest
// tissue per pixel: I = A + D (N.L) + S (R.O)^n with the light at the eye.
// A quick look at a frame's first layer; the product's images come from
// the Compositor (composite.h).
#pragma once

#include "core/image.h"
#include "render/layers.h"
#include "render/scene.h"

namespace isocast {

struct Phong {
  double ambient = 0.12;
  double diffuse = 0.75;
  double specular = 0.35;
  double shininess = 40;
};

// RGB, row 0 at the top; black where no tissue is hit. The frame's first
// layer per tissue (LayerRenderer or Pipeline), of `scene` (its camera and
// tissue colours); std::invalid_argument when the frame is not its size.
Image8 shade(const LayerFrame& frame, const Scene& scene, const Phong& phong = {});

}  // namespace isocast
