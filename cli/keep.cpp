#include "cli/keep.h"

#include <fstream>
#include <nlohmann/json.hpp>

#include "io/error.h"
#include "io/image_io.h"
#include "cli/inputs.h"
#include "render/json_text.h"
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

namespace {

nlohmann::json identity_json(const SourceIdentity& id) {
  nlohmann::json files = nlohmann::json::array();
  for (const FileStamp& f : id.files)
    files.push_back({{"path", f.path.string()}, {"exists", f.exists}, {"device", f.device}, {"inode", f.inode},
                     {"size", f.size}, {"mtime_ns", f.mtime_ns}, {"ctime_ns", f.ctime_ns},
                     {"header_hash", f.header_hash}});
  return {{"source", id.source.string()}, {"folder", id.folder}, {"entries", id.entries}, {"files", files}};
}

SourceIdentity identity_of(const nlohmann::json& j) {
  SourceIdentity id;
  id.source = j.at("source").get<std::string>();
  id.folder = j.at("folder").get<bool>();
  id.entries = j.at("entries").get<std::vector<std::string>>();
  for (const nlohmann::json& f : j.at("files")) {
    FileStamp s;
    s.path = f.at("path").get<std::string>();
    s.exists = f.at("exists").get<bool>();
    s.device = f.at("device").get<std::uint64_t>();
    s.inode = f.at("inode").get<std::uint64_t>();
    s.size = f.at("size").get<std::int64_t>();
    s.mtime_ns = f.at("mtime_ns").get<std::int64_t>();
    s.ctime_ns = f.at("ctime_ns").get<std::int64_t>();
    s.header_hash = f.at("header_hash").get<std::uint64_t>();
    id.files.push_back(std::move(s));
  }
  return id;
}

}  // namespace

KeptInput read_kept_input(const fs::path& dir) {
  const fs::path keep_path = dir / "keep.json";
  nlohmann::json keep;
  KeptInput in;
  try {
    keep = parse_json(read_text(keep_path, "keep file"), "keep file");
    in.input = keep.at("input").get<std::string>();
    in.series = keep.at("series").get<std::string>();
  } catch (const std::exception&) {
    throw IoError(keep_path.string(), "must be {\"input\": path, \"series\": uid, \"identity\": ...}");
  }
  if (in.input.empty()) return in;  // a built-in phantom
  if (!keep.contains("identity"))
    throw IoError(keep_path.string(), "records no identity of its input " + in.input +
                                          " (kept by an older isocast): render --keep again");
  SourceIdentity identity;
  try {
    identity = identity_of(keep["identity"]);
  } catch (const std::exception&) {
    throw IoError(keep_path.string(), "identity: malformed");
  }
  const std::vector<SourceChange> changes = find_changes(identity, true);
  if (!changes.empty())
    throw IoError(in.input, "changed since its layers were kept in " + dir.string() + " (" +
                                describe_changes(changes, identity.folder ? identity.source
                                                                          : identity.source.parent_path()) +
                                "): refusing to composite another volume's layers; render --keep again");
  return in;
}

void write_kept(const fs::path& dir, const Scene& scene, const LayerFrame& frame, const std::string& input,
                const std::string& series, const SourceIdentity& identity) {
  fs::create_directories(dir);
  write_text(dir / "scene.json", scene_to_json(scene));
  nlohmann::json keep{{"input", input.empty() ? "" : fs::absolute(input).string()}, {"series", series}};
  if (!input.empty()) keep["identity"] = identity_json(identity);
  write_text(dir / "keep.json", keep.dump());
  write_frame(frame, dir);
}

}  // namespace isocast::cli
