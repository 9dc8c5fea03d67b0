// Counts the C++ heap of this test binary (global operator new/delete are
// replaced in alloc_meter.cpp): bytes live now, the peak since reset(), and
// the largest single request. Hostile headers (65535 x 65535, 2^31 frames)
// honoured anywhere would ask for gigabytes: the tests bound both figures.
// Allocations through malloc (the IJG JPEG and OpenJPEG codecs) are not seen.
#pragma once

#include <cstddef>

namespace isocast::testing::alloc_meter {

void reset();                // peak := live, largest := 0
std::size_t peak_bytes();    // most bytes live since reset(), above those live then
std::size_t largest_request();  // largest single new since reset()

}  // namespace isocast::testing::alloc_meter
