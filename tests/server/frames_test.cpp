// Frames at wire speed (issue 15): JPEG or PNG by the Accept header,
// content-addressed GETs cached as immutable.
#include <gtest/gtest.h>
#include <httplib.h>
#include <turbojpeg.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/image_io.h"
#include "server/frame_codec.h"
#include "tests/common/testing.h"
#include "tests/server/running.h"

namespace isocast::server {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

// RGB pixels of a JPEG (libjpeg-turbo); width and height through *w, *h.
std::vector<std::uint8_t> decode_jpeg(const std::string& bytes, int* w, int* h) {
  std::unique_ptr<void, int (*)(tjhandle)> tj(tjInitDecompress(), tjDestroy);
  int sub = 0, cs = 0;
  auto* data = reinterpret_cast<const unsigned char*>(bytes.data());
  if (tjDecompressHeader3(tj.get(), data, bytes.size(), w, h, &sub, &cs) != 0) return {};
  std::vector<std::uint8_t> rgb(static_cast<std::size_t>(*w) * *h * 3);
  if (tjDecompress2(tj.get(), data, bytes.size(), rgb.data(), *w, 0, *h, TJPF_RGB, 0) != 0) return {};
  return rgb;
}

TEST(FrameFormat, AcceptChoosesByQValueThenByQuality) {
  auto f = [](const std::string& accept, bool interactive, bool has = true) {
    const auto r = frame_format(accept, has, interactive);
    return r ? std::string(media_type_of(*r)) : std::string("406");
  };
  EXPECT_EQ(f("", true, false), "image/png");  // no Accept: PNG, as before
  EXPECT_EQ(f("*/*", true), "image/png");
  EXPECT_EQ(f("image/jpeg", false), "image/jpeg");
  EXPECT_EQ(f("image/png", true), "image/png");
  EXPECT_EQ(f("image/*", true), "image/jpeg");  // a tie: interactive frames are JPEG
  EXPECT_EQ(f("image/*", false), "image/png");  // still ones PNG
  EXPECT_EQ(f("image/png, image/jpeg", true), "image/jpeg");
  EXPECT_EQ(f("image/png;q=0.9, image/jpeg;q=0.8", true), "image/png");
  EXPECT_EQ(f("image/png;q=0.5, image/*", false), "image/jpeg");  // image/* gives jpeg q=1
  EXPECT_EQ(f("IMAGE/JPEG ; Q=0.7", false), "image/jpeg");
  EXPECT_EQ(f("image/jpeg;q=0, */*", true), "image/png");
  EXPECT_EQ(f("text/html", true), "406");
  EXPECT_EQ(f("*/*;q=0", true), "406");
  EXPECT_EQ(f("image/jpeg;q=2", true), "406");  // malformed q: the range ignored
}

TEST(FrameCodec, JpegOfAFlatColourDecodesToIt) {
  // An 8x8-aligned flat block keeps only its DC coefficient; at quality 95
  // its quantisation step is at most 2, so each channel is within 2 after
  // the YCbCr round trip (and its rounding, 1 more).
  Image8 img;
  img.width = 32;
  img.height = 16;
  img.channels = 4;
  for (int i = 0; i < img.width * img.height; ++i)
    for (std::uint8_t c : {200, 100, 50, 255}) img.pixels.push_back(c);
  for (bool fast : {false, true}) {
    const std::vector<std::uint8_t> jpeg = encode_jpeg(img, 95, fast);
    ASSERT_GE(jpeg.size(), 4u);
    EXPECT_EQ(jpeg[0], 0xFF);
    EXPECT_EQ(jpeg[1], 0xD8);
    int w = 0, h = 0;
    const std::vector<std::uint8_t> rgb = decode_jpeg(std::string(jpeg.begin(), jpeg.end()), &w, &h);
    ASSERT_EQ(w, 32);
    ASSERT_EQ(h, 16);
    for (std::size_t p = 0; p < rgb.size(); p += 3) {
      EXPECT_NEAR(rgb[p], 200, 3);
      EXPECT_NEAR(rgb[p + 1], 100, 3);
      EXPECT_NEAR(rgb[p + 2], 50, 3);
    }
  }
  img.channels = 2;
  img.pixels.resize(32 * 16 * 2);
  EXPECT_THROW(encode_jpeg(img, 80, true), std::runtime_error);
}

class FramesTest : public PhantomServerTest {
 protected:
  static httplib::Result post(const std::string& path, const json& body, const std::string& accept) {
    httplib::Headers h;
    if (!accept.empty()) h.emplace("Accept", accept);
    return running->post(path, body, h);
  }
};

const json kRender = {{"volume", "cone"}, {"width", 64}, {"height", 48}, {"quality", "interactive"},
                      {"tissues", {{{"iso", 0.5}, {"color", {0.9, 0.8, 0.7}}}}}};

TEST_F(FramesTest, RenderAndCompositeAnswerJpegWhenAskedAndTheSameImageAsThePng) {
  auto png = post("/v1/renders", kRender, "image/png");
  ASSERT_EQ(png->status, 200) << png->body;
  EXPECT_EQ(png->get_header_value("Content-Type"), "image/png");
  EXPECT_EQ(png->get_header_value("Vary"), "Accept");
  auto jpg = post("/v1/renders", kRender, "image/jpeg");
  ASSERT_EQ(jpg->status, 200) << jpg->body;
  EXPECT_EQ(jpg->get_header_value("Content-Type"), "image/jpeg");
  EXPECT_EQ(jpg->get_header_value("X-Render-Id"), png->get_header_value("X-Render-Id"));
  EXPECT_NE(jpg->get_header_value("ETag"), png->get_header_value("ETag"));
  // The same frame: interactive is half size; the JPEG's pixels are the
  // PNG's (alpha dropped: premultiplied over black) up to its loss.
  const fs::path dir = testing::scratch_dir("frames");
  std::ofstream(dir / "f.png", std::ios::binary) << png->body;
  const Image8 ref = read_png(dir / "f.png");
  int w = 0, h = 0;
  const std::vector<std::uint8_t> rgb = decode_jpeg(jpg->body, &w, &h);
  ASSERT_EQ(w, 32);
  ASSERT_EQ(h, 24);
  ASSERT_EQ(ref.width, 32);
  double sum = 0;
  for (int p = 0; p < w * h; ++p)
    for (int c = 0; c < 3; ++c) sum += std::abs(int(rgb[p * 3 + c]) - int(ref.pixels[p * ref.channels + c]));
  EXPECT_LT(sum / (w * h * 3), 6.0);  // mean error of quality 80 on a shaded cone: a few grey levels
  // A composite without changes answers the render's own JPEG, byte for byte.
  const std::string id = jpg->get_header_value("X-Render-Id");
  auto same = post("/v1/renders/" + id + "/composite", json::object(), "image/jpeg");
  ASSERT_EQ(same->status, 200) << same->body;
  EXPECT_EQ(same->get_header_value("Content-Type"), "image/jpeg");
  EXPECT_EQ(same->body, jpg->body);
  // A colour change as JPEG (image/*: interactive frames prefer JPEG).
  auto red = post("/v1/renders/" + id + "/composite", {{"tissues", {{{"color", {1, 0, 0}}}}}}, "image/*");
  ASSERT_EQ(red->status, 200) << red->body;
  EXPECT_EQ(red->get_header_value("Content-Type"), "image/jpeg");
  EXPECT_EQ(red->get_header_value("X-Rays-Cast"), "0");
  EXPECT_NE(red->body, jpg->body);
  // Neither PNG nor JPEG acceptable: 406 naming Accept.
  auto no = post("/v1/renders", kRender, "text/html");
  EXPECT_EQ(no->status, 406);
  EXPECT_EQ(json::parse(no->body)["field"], "Accept");
}

TEST_F(FramesTest, StoredImagesAreImmutableByTheirIdWithTheirEtag) {
  auto r = post("/v1/renders", kRender, "");
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Type"), "image/png");  // */* (httplib's default): PNG
  EXPECT_EQ(r->get_header_value("Cache-Control"), "private, no-cache");
  const std::string id = r->get_header_value("X-Render-Id");
  for (const char* name : {"image.png", "image.jpg", "depth.exr"}) {
    auto g = running->client->Get("/v1/renders/" + id + "/" + name);
    ASSERT_EQ(g->status, 200) << name;
    EXPECT_EQ(g->get_header_value("Cache-Control"), "public, max-age=31536000, immutable") << name;
    const std::string etag = g->get_header_value("ETag");
    ASSERT_FALSE(etag.empty()) << name;
    auto again = running->client->Get("/v1/renders/" + id + "/" + name, {{"If-None-Match", etag}});
    EXPECT_EQ(again->status, 304) << name;
    if (std::string(name) == "image.png") {
      EXPECT_EQ(g->body, r->body);
    }
    if (std::string(name) == "image.jpg") {
      EXPECT_EQ(g->body, post("/v1/renders", kRender, "image/jpeg")->body);
    }
  }
}

}  // namespace
}  // namespace isocast::server
