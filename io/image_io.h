// Image encoding: 8-bit RGB(A) PNG (core/image.h) and single-channel float
// EXR depth buffers.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "core/image.h"

namespace isocast {

// zlib level 1 (fast, interactive) to 9; 6 is the usual default.
std::vector<std::uint8_t> encode_png(const Image8& image, int compression = 6);
void write_png(const Image8& image, const std::filesystem::path& path, int compression = 6);
Image8 read_png(const std::filesystem::path& path);

// Depth buffer as OpenEXR: one float32 channel named "Z" (CONVENTIONS.md).
void write_depth_exr(const std::vector<float>& depth, int width, int height,
                     const std::filesystem::path& path);
std::vector<std::uint8_t> encode_depth_exr(const std::vector<float>& depth, int width, int height);
std::vector<float> read_depth_exr(const std::filesystem::path& path, int* width, int* height);

}  // namespace isocast
