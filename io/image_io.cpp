#include "io/image_io.h"

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>

#include <stdexcept>

#include "io/error.h"

namespace isocast {
namespace {

namespace OIIO = OIIO_NAMESPACE;

OIIO::ImageSpec png_spec(const Image8& image, int compression) {
  if (image.width <= 0 || image.height <= 0 || image.channels < 1 || image.channels > 4 ||
      image.pixels.size() !=
          static_cast<std::size_t>(image.width) * image.height * image.channels)
    throw std::invalid_argument("encode_png: image size does not match its pixel buffer");
  OIIO::ImageSpec spec(image.width, image.height, image.channels, OIIO::TypeDesc::UINT8);
  spec.attribute("png:compressionLevel", compression);
  return spec;
}

OIIO::ImageSpec depth_spec(const std::vector<float>& depth, int width, int height) {
  if (width <= 0 || height <= 0 || depth.size() != static_cast<std::size_t>(width) * height)
    throw std::invalid_argument("depth EXR: buffer size does not match width x height");
  OIIO::ImageSpec spec(width, height, 1, OIIO::TypeDesc::FLOAT);
  spec.channelnames = {"Z"};
  spec.attribute("compression", "zip");
  return spec;
}

void write_with(const std::string& name, const OIIO::ImageSpec& spec, const void* data,
                OIIO::Filesystem::IOProxy* proxy) {
  auto out = OIIO::ImageOutput::create(name);
  if (!out) throw IoError(name, "no image writer: " + OIIO::geterror());
  if (proxy) out->set_ioproxy(proxy);
  if (!out->open(name, spec)) throw IoError(name, "cannot open for writing: " + out->geterror());
  if (!out->write_image(spec.format, data)) throw IoError(name, "write failed: " + out->geterror());
  if (!out->close()) throw IoError(name, "close failed: " + out->geterror());
}

}  // namespace

std::vector<std::uint8_t> encode_png(const Image8& image, int compression) {
  const auto spec = png_spec(image, compression);
  std::vector<unsigned char> buf;
  OIIO::Filesystem::IOVecOutput proxy(buf);
  write_with("memory.png", spec, image.pixels.data(), &proxy);
  return {buf.begin(), buf.end()};
}

void write_png(const Image8& image, const std::filesystem::path& path, int compression) {
  write_with(path.string(), png_spec(image, compression), image.pixels.data(), nullptr);
}

Image8 read_png(const std::filesystem::path& path) {
  auto in = OIIO::ImageInput::open(path.string());
  if (!in) throw IoError(path.string(), "cannot read image: " + OIIO::geterror());
  const auto& spec = in->spec();
  Image8 img;
  img.width = spec.width;
  img.height = spec.height;
  img.channels = spec.nchannels;
  img.pixels.resize(static_cast<std::size_t>(img.width) * img.height * img.channels);
  if (!in->read_image(0, 0, 0, img.channels, OIIO::TypeDesc::UINT8, img.pixels.data()))
    throw IoError(path.string(), "cannot decode image: " + in->geterror());
  return img;
}

std::vector<std::uint8_t> encode_depth_exr(const std::vector<float>& depth, int width,
                                           int height) {
  const auto spec = depth_spec(depth, width, height);
  std::vector<unsigned char> buf;
  OIIO::Filesystem::IOVecOutput proxy(buf);
  write_with("memory.exr", spec, depth.data(), &proxy);
  return {buf.begin(), buf.end()};
}

void write_depth_exr(const std::vector<float>& depth, int width, int height,
                     const std::filesystem::path& path) {
  write_with(path.string(), depth_spec(depth, width, height), depth.data(), nullptr);
}

std::vector<float> read_depth_exr(const std::filesystem::path& path, int* width, int* height) {
  auto in = OIIO::ImageInput::open(path.string());
  if (!in) throw IoError(path.string(), "cannot read EXR: " + OIIO::geterror());
  const auto& spec = in->spec();
  if (spec.nchannels != 1 || spec.channelnames.empty() || spec.channelnames[0] != "Z")
    throw IoError(path.string(), "depth EXR must have exactly one channel named Z");
  std::vector<float> depth(static_cast<std::size_t>(spec.width) * spec.height);
  if (!in->read_image(0, 0, 0, 1, OIIO::TypeDesc::FLOAT, depth.data()))
    throw IoError(path.string(), "cannot decode EXR: " + in->geterror());
  if (width) *width = spec.width;
  if (height) *height = spec.height;
  return depth;
}

}  // namespace isocast
