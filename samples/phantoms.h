// Synthetic phantoms: the built-in default datasets of the CLI and server,
// and the closed-form inputs of the accuracy tests.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "io/volume.h"

namespace isocast {

struct PhantomOptions {
  int slices = 0;           // "sphere": slices in the 512x512xN grid (0: default 64)
  double noise_sigma = 0;   // "head": Gaussian noise (HU) added, 0 for none
  std::uint32_t seed = 1;   // noise seed (deterministic)
};

struct PhantomInfo {
  std::string name;
  std::string description;
};

// Every phantom make_phantom() knows, in a fixed order.
std::vector<PhantomInfo> phantom_list();

// Throws std::invalid_argument for an unknown name.
//   "voxel"        3x3x3, centre 1, rest 0
//   "cube"         2x2x2 two-iso cube of Bosma 2000, fig. 8.5
//   "cone"         32^3 cone with slits of 0.5, 1 and 2 voxels, Gaussian PSF
//   "sphere"       PSF-blurred sphere, 512x512xN, 0.7x0.7x2.5 mm
//   "head"         256x256x113 CT-head-sized ellipsoids (HU)
//   "head-tilted"  the head with an oblique, gantry-tilted (sheared) affine
Volume make_phantom(const std::string& name, const PhantomOptions& options = {});

}  // namespace isocast
