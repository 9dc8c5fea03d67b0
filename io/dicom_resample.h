// allow_nonuniform: slices at irregular positions along the slice normal
// resampled onto a uniform grid through the first and last slice, linearly
// along the normal, as dcm2niix writes its "_Eq" volume for CT with varying
// interslice distance and 3D Slicer's DICOM scalar volume plugin
// regularises the acquisition geometry.
#pragma once

#include <cstddef>
#include <vector>

namespace isocast::dicom {

// Output slice = (1 - w) * input slice k0 + w * input slice k1.
struct Blend {
  std::size_t k0 = 0, k1 = 0;
  double w = 0;
};

// depths: the slices' positions along the normal (mm), ascending, at least
// two. The grid keeps the first and last slice and steps by about the
// median gap: round(span / median) + 1 slices (at most 4 x the input
// count), evenly spaced. Weights within 1e-9 of 0 or 1 are snapped, so a
// slice that lies on the grid is copied exactly.
std::vector<Blend> uniform_blends(const std::vector<double>& depths);

// Applies the blends to slices of `slice` samples each (in double, rounded
// to float once).
std::vector<float> blend_slices(const std::vector<float>& in, std::size_t slice, const std::vector<Blend>& blends);

}  // namespace isocast::dicom
