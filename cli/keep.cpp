#include "cli/keep.h"

#include <fstream>
#include <nlohmann/json.hpp>

#include "io/error.h"
#include "io/image_io.h"
#include "render/scene_json.h"

namespace isocast::cli {
namespace {

namespace fs = std::filesystem;

void write_text(const fs::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
  if (!out) throw IoError(path.string(), "cannot write");
}

// The files of one kept buffer.
fs::path buffer_path(const fs::path& dir, std::size_t tissue, const std::string& name) {
  return dir / ("tissue" + std::to_string(tissue) + "_" + name + ".exr");
}
std::string layer_name(int layer, const char* what) { return "layer" + std::to_string(layer) + "_" + what; }

// One plane of a buffer: every `stride`-th float from `offset`.
std::vector<float> plane(const std::vector<float>& v, std::size_t offset, std::size_t stride, std::size_t n) {
  std::vector<float> out(n);
  for (std::size_t i = 0; i < n; ++i) out[i] = v[offset + stride * i];
  return out;
}

void write_frame(const LayerFrame& f, const fs::path& dir) {
  const std::size_t n = f.pixels();
  for (std::size_t t = 0; t < f.tissues.size(); ++t) {
    const LayerBuffers& b = f.tissues[t];
    for (int l = 0; l < f.layers; ++l) {
      write_depth_exr(plane(b.depth, l * n, 1, n), f.width, f.height, buffer_path(dir, t, layer_name(l, "depth")));
      for (int c = 0; c < 3; ++c)
        write_depth_exr(plane(b.normal, 3 * l * n + c, 3, n), f.width, f.height,
                        buffer_path(dir, t, layer_name(l, "normal") + "xyz"[c]));
    }
    write_depth_exr(std::vector<float>(b.count.begin(), b.count.end()), f.width, f.height, buffer_path(dir, t, "count"));
    write_depth_exr(b.known_lo, f.width, f.height, buffer_path(dir, t, "known_lo"));
    write_depth_exr(b.known_hi, f.width, f.height, buffer_path(dir, t, "known_hi"));
  }
}

std::vector<float> read_plane(const fs::path& path, const LayerFrame& f) {
  int w = 0, h = 0;
  std::vector<float> v = read_depth_exr(path, &w, &h);
  if (w != f.width || h != f.height) throw IoError(path.string(), "size differs from the kept scene");
  return v;
}

}  // namespace

LayerFrame read_kept_frame(const fs::path& dir, const Scene& scene) {
  LayerFrame f;
  f.width = scene.width;
  f.height = scene.height;
  f.layers = scene.layers;
  const std::size_t n = f.pixels();
  f.tissues.resize(scene.tissues.size());
  for (std::size_t t = 0; t < f.tissues.size(); ++t) {
    LayerBuffers& b = f.tissues[t];
    b.depth.resize(n * f.layers);
    b.normal.resize(3 * n * f.layers);
    for (int l = 0; l < f.layers; ++l) {
      const std::vector<float> d = read_plane(buffer_path(dir, t, layer_name(l, "depth")), f);
      std::copy(d.begin(), d.end(), b.depth.begin() + l * n);
      for (int c = 0; c < 3; ++c) {
        const std::vector<float> nc = read_plane(buffer_path(dir, t, layer_name(l, "normal") + "xyz"[c]), f);
        for (std::size_t i = 0; i < n; ++i) b.normal[3 * (l * n + i) + c] = nc[i];
      }
    }
    const fs::path count_path = buffer_path(dir, t, "count");
    const std::vector<float> count = read_plane(count_path, f);
    b.count.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      if (!(count[i] >= 0 && count[i] <= f.layers)) throw IoError(count_path.string(), "layer count out of range");
      b.count[i] = static_cast<std::uint8_t>(count[i]);
    }
    b.known_lo = read_plane(buffer_path(dir, t, "known_lo"), f);
    b.known_hi = read_plane(buffer_path(dir, t, "known_hi"), f);
  }
  return f;
}

void write_kept(const fs::path& dir, const Scene& scene, const LayerFrame& frame, const std::string& input,
                const std::string& series) {
  fs::create_directories(dir);
  write_text(dir / "scene.json", scene_to_json(scene));
  const nlohmann::json keep{{"input", input.empty() ? "" : fs::absolute(input).string()}, {"series", series}};
  write_text(dir / "keep.json", keep.dump());
  write_frame(frame, dir);
}

}  // namespace isocast::cli
