// A plain head-light Phong shading (Bosma 2000, eq. 4.1) of the nearest
// tissue per pixel: I = A + D (N.L) + S (R.O)^n with the light at the eye.
#pragma once

#include "io/image_io.h"
#include "render/renderer.h"

namespace isocast {

struct Phong {
  double ambient = 0.12;
  double diffuse = 0.75;
  double specular = 0.35;
  double shininess = 40;
};

// RGB, row 0 at the top; black where no tissue is hit.
Image8 shade(const Frame& frame, const Renderer& renderer, const Phong& phong = {});

}  // namespace isocast
