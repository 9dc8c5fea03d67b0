// Placeholder until the phantom library lands: only the single voxel.
#include "samples/phantoms.h"

#include <stdexcept>

namespace isocast {

std::vector<PhantomInfo> phantom_list() { return {{"voxel", "3x3x3, centre 1, rest 0"}}; }

Volume make_phantom(const std::string& name, const PhantomOptions&) {
  if (name == "voxel") {
    std::vector<float> v(27, 0.f);
    v[13] = 1.f;
    return Volume::from_float_compact({3, 3, 3}, std::move(v));
  }
  throw std::invalid_argument("unknown phantom '" + name + "'");
}

}  // namespace isocast
