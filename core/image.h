// An 8-bit RGB(A) image, the renderer's output (encoders: io/image_io.h).
#pragma once

#include <cstdint>
#include <vector>

namespace isocast {

struct Image8 {
  int width = 0, height = 0, channels = 3;  // row 0 at the top
  std::vector<std::uint8_t> pixels;         // width * height * channels
};

// MONOCHROME1 (Volume::invert_display): grey g shown as 255 - g, the
// minimum sample white (DICOM PS3.3 C.7.6.3.1.2). Every channel of every pixel.
void invert_grey(Image8& image);

}  // namespace isocast
