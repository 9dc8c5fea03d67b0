// Volume gradients (Bosma 2000, ch. 2.4), in index space, evaluated only
// where asked: no gradient volume is precomputed.
#pragma once

#include <string>

#include "core/geometry.h"
#include "render/filter.h"
#include "render/grid.h"

namespace isocast {

enum class GradientKind { Central, Intermediate, Congruent, Surface };

// "central", "intermediate", "congruent", "surface"; anything else throws
// std::invalid_argument naming it.
GradientKind parse_gradient(const std::string& name);
const char* to_string(GradientKind kind);

// Index-space gradient at p:
//  Central (eq. 2.11): (D[n+1] - D[n-1]) / 2 per axis at the samples,
//    reconstructed with the filter.
//  Intermediate (eq. 2.12): D[n+1] - D[n] on three grids, each shifted
//    half a sample along its own axis, reconstructed with the filter.
//  Congruent (eq. 2.14): the derivative of the reconstructed field.
//  Surface: computed by the renderer from depth; throws
//    std::invalid_argument here.
// Samples past the edge repeat the edge sample (CONVENTIONS.md); a
// staggered grid of Intermediate repeats its own edge difference.
Vec3 volume_gradient(const Grid& grid, const Filter& filter, GradientKind kind, const Vec3& p);

// volume_gradient(grid, trilinear filter, Central, p), bit for bit, with
// the linear filter's two taps per axis written out (no virtual filter
// call): the layer renderer's gradient at every hit.
Vec3 central_gradient_trilinear(const Grid& grid, const Vec3& p);

// The unit world normal for an index-space gradient g: normals transform
// with the inverse transpose, n = M^-T g, turned to face against the ray
// direction dir; -dir when g is zero or not finite (never NaN).
Vec3 facing_world_normal(const Mat4& to_index, const Vec3& g, const Vec3& dir);

}  // namespace isocast
