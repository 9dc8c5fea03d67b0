// Image encoding: 8-bit RGB(A) PNG and single-channel float EXR depth buffers.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace isocast {

struct Image8 {
  int width = 0, height = 0, channels = 3;  // row 0 at the top
  std::vector<std::uint8_t> pixels;         // width * height * channels
};

// MONOCHROME1 (Volume::invert_display): grey g shown as 255 - g, the
// minimum sample white (DICOM PS3.3 C.7.6.3.1.2). Every channel of every pixel.
void invert_grey(Image8& image);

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
