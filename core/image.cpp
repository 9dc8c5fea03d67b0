#include "core/image.h"

namespace isocast {

void invert_grey(Image8& image) {
  for (std::uint8_t& g : image.pixels) g = static_cast<std::uint8_t>(255 - g);
}

}  // namespace isocast
