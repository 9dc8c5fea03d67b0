// Encoding frames for the wire: PNG (lossless, io/image_io.h) or JPEG
// (libjpeg-turbo), chosen by the request's Accept header as DICOMweb's
// rendered resources are (PS3.18, 9.3: image/jpeg, image/png).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/image.h"

namespace isocast::server {

enum class FrameFormat { Png, Jpeg };

// The format an Accept header asks for, by its q-values (RFC 9110, 12.5.1):
// the higher of image/png and image/jpeg (each also matched by image/* and
// */*, a more specific range taking precedence). A tie between them
// (image/*, or both named at the same q) goes to JPEG for interactive
// frames and PNG for still ones; no Accept, or only */*, is PNG (what
// clients that never asked get). nullopt when neither is acceptable (406).
std::optional<FrameFormat> frame_format(const std::string& accept, bool has_accept, bool interactive);

const char* media_type_of(FrameFormat f);

// Baseline JPEG of an RGB or RGBA image (alpha dropped: frames are
// premultiplied over black). quality 1..100; fast: 4:2:0 chroma and the
// fast DCT (interactive frames), else 4:4:4 and the accurate DCT.
// Throws std::runtime_error when libjpeg-turbo fails.
std::vector<std::uint8_t> encode_jpeg(const Image8& image, int quality, bool fast);

// The JPEG quality of a render quality: "interactive" 80, "still" 95.
int jpeg_quality(const std::string& quality);

// The frame in the format asked: PNG at png_level, or JPEG at jpeg_quality.
std::vector<std::uint8_t> encode_frame(const Image8& image, FrameFormat f, const std::string& quality,
                                       int png_level);

}  // namespace isocast::server
