#include "server/frame_codec.h"

#include <turbojpeg.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <memory>
#include <stdexcept>

#include "io/image_io.h"

namespace isocast::server {
namespace {

std::string trim_lower(std::string s) {
  const auto b = s.find_first_not_of(" \t"), e = s.find_last_not_of(" \t");
  s = b == std::string::npos ? "" : s.substr(b, e - b + 1);
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

// The q of one media range's parameters (";q=0.8"), 1 when absent; a
// malformed q is 0 (the range ignored).
double q_of(const std::string& params) {
  std::size_t at = 0;
  while (at < params.size()) {
    std::size_t next = params.find(';', at);
    if (next == std::string::npos) next = params.size();
    const std::string p = trim_lower(params.substr(at, next - at));
    if (p.rfind("q=", 0) == 0) {
      char* end = nullptr;
      const double q = std::strtod(p.c_str() + 2, &end);
      return (end && *end == '\0' && q >= 0 && q <= 1) ? q : 0;
    }
    at = next + 1;
  }
  return 1;
}

}  // namespace

std::optional<FrameFormat> frame_format(const std::string& accept, bool has_accept, bool interactive) {
  // Per type: the q of its most specific range (3 exact, 2 image/*, 1 */*).
  double q[2] = {0, 0};
  int specificity[2] = {0, 0};
  const char* names[2] = {"image/png", "image/jpeg"};
  bool only_any = true;
  std::size_t at = 0;
  while (has_accept && at <= accept.size()) {
    std::size_t next = accept.find(',', at);
    if (next == std::string::npos) next = accept.size();
    const std::string item = accept.substr(at, next - at);
    at = next + 1;
    const auto semi = item.find(';');
    const std::string range = trim_lower(item.substr(0, semi));
    if (range.empty()) continue;
    const double qv = semi == std::string::npos ? 1 : q_of(item.substr(semi + 1));
    if (range != "*/*") only_any = false;
    for (int t = 0; t < 2; ++t) {
      const int s = range == names[t] ? 3 : range == "image/*" ? 2 : range == "*/*" ? 1 : 0;
      if (s > specificity[t]) {
        specificity[t] = s;
        q[t] = qv;
      }
    }
  }
  if (!has_accept || only_any) return (has_accept && q[0] == 0) ? std::nullopt : std::optional(FrameFormat::Png);
  if (q[0] == 0 && q[1] == 0) return std::nullopt;
  if (q[0] != q[1]) return q[1] > q[0] ? FrameFormat::Jpeg : FrameFormat::Png;
  return interactive ? FrameFormat::Jpeg : FrameFormat::Png;
}

const char* media_type_of(FrameFormat f) { return f == FrameFormat::Jpeg ? "image/jpeg" : "image/png"; }

std::vector<std::uint8_t> encode_jpeg(const Image8& image, int quality, bool fast) {
  if (image.channels != 3 && image.channels != 4)
    throw std::runtime_error("encode_jpeg: RGB or RGBA images only");
  std::unique_ptr<void, int (*)(tjhandle)> tj(tjInitCompress(), tjDestroy);
  if (!tj) throw std::runtime_error("encode_jpeg: libjpeg-turbo did not start");
  unsigned char* out = nullptr;
  unsigned long size = 0;
  const int format = image.channels == 4 ? TJPF_RGBX : TJPF_RGB;
  const int flags = fast ? TJFLAG_FASTDCT : TJFLAG_ACCURATEDCT;
  const int rc = tjCompress2(tj.get(), image.pixels.data(), image.width, 0, image.height, format, &out, &size,
                             fast ? TJSAMP_420 : TJSAMP_444, std::clamp(quality, 1, 100), flags);
  std::unique_ptr<unsigned char, void (*)(unsigned char*)> owned(out, tjFree);
  if (rc != 0) throw std::runtime_error(std::string("encode_jpeg: ") + tjGetErrorStr2(tj.get()));
  return std::vector<std::uint8_t>(out, out + size);
}

int jpeg_quality(const std::string& quality) { return quality == "interactive" ? 80 : 95; }

std::vector<std::uint8_t> encode_frame(const Image8& image, FrameFormat f, const std::string& quality,
                                       int png_level) {
  if (f == FrameFormat::Png) return encode_png(image, png_level);
  return encode_jpeg(image, jpeg_quality(quality), quality == "interactive");
}

}  // namespace isocast::server
