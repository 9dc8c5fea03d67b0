// The re-compositor (Bosma 2000, ch. 8.4 to 8.7, fig. 8.6, 8.9, 9.3):
// stored depth layers (layers.h) + shading tables, colour tables, light,
// tissue visibility and opacity and cut planes -> an RGBA image, in 2D. It
// casts no ray: cut faces sample the field on the plane (an oblique MPR),
// a 2D operation. Pixels whose kept layers run out under new cut planes
// are cast again by LayerRenderer::update before compositing.
#pragma once

#include <cstdint>
#include <memory>

#include "core/image.h"
#include "render/field.h"
#include "render/layers.h"
#include "render/scene.h"

namespace isocast {

struct CompositeStats {
  std::int64_t rays_cast = 0;  // set by the caller: LayerRenderer::update's count
  double composite_ms = 0;
  // Which kept stages the composite used: the layers in depth order (the
  // same frame and view), their N.L and beta (the same light too), the
  // clipped rays and cut-face samples (the same cut planes too).
  bool kept_geometry = false, kept_shading = false, kept_clipping = false;
  // Pixels gathered again into the kept layers because update() re-cast
  // them (the rest of the kept stages used as they were).
  std::int64_t patched_pixels = 0;
};

class Compositor {
 public:
  // field: the scene's reconstruction of the volume, for cut faces; may be
  // null when no cut plane draws a face. Keeps a reference.
  explicit Compositor(const Field* field = nullptr);
  ~Compositor();

  // RGBA, row 0 at the top, premultiplied over black: per pixel the kept
  // layers of every visible tissue and the cut faces, inside the part of the
  // ray the cut planes keep, blended front to back (alpha = opacity).
  // Throws std::invalid_argument when the scene does not match the frame or
  // a cut face needs the field and there is none.
  //
  // The second time in a row the same frame (LayerFrame::generation) and
  // view are composited, every tissue's layers per pixel in depth order are
  // kept (at most 256 MB; the Compositor holds them); so are their N.L and
  // beta the second time in a row the same light is, and the clipped rays
  // with their cut-face samples the second time the same cut planes are.
  // A frame update() re-cast from the kept one patches the kept layers at
  // the re-cast pixels only. Later composites blend from what is kept. The
  // image is the same byte
  // for byte either way. Thread-safe: concurrent composites each use the
  // kept stages or composite directly.
  Image8 composite(const LayerFrame& frame, const Scene& scene, CompositeStats* stats = nullptr) const;
  // The same into *out, reusing its pixel storage (an interactive viewer
  // re-composites into one buffer: no allocation, no page faults).
  void composite(const LayerFrame& frame, const Scene& scene, Image8* out, CompositeStats* stats = nullptr) const;

  // The most the kept stages hold for this frame, in bytes (0 when over
  // the 256 MB limit: then nothing is kept).
  static std::size_t kept_bytes_bound(const LayerFrame& frame);

 private:
  struct Prepared;  // one frame's fragments in blend order, and their shading
  struct Cache;     // the last shading table and Prepared
  const Field* field_;
  std::shared_ptr<Cache> cache_;
};

}  // namespace isocast
