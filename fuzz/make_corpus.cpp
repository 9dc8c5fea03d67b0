// Writes the synthetic part of the fuzzers' seed corpora into OUT/:
//   OUT/dicom  the voxel, cube and cone phantoms as CT series (one file a slice)
//              and two slices of the head phantom (256 x 256);
//   OUT/nifti  the same phantoms as .nii and .nii.gz;
//   OUT/nrrd   the same phantoms as raw and gzip NRRD;
//   OUT/scene  scenes (every filter, gradient, accuracy, method, cut planes,
//              layers) and re-compositing changes.
// fuzz/make_corpus.sh adds the real data, compressed DICOM and HTTP seeds.
// Usage: fuzz_make_corpus OUT
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "io/load.h"
#include "io/nrrd.h"
#include "render/scene_json.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"

namespace {

namespace fs = std::filesystem;

void write_text(const fs::path& file, const std::string& text) { std::ofstream(file, std::ios::binary) << text; }

void write_dicom(const fs::path& out) {
  for (const char* name : {"voxel", "cube", "cone"}) {
    isocast::DicomWriteOptions o;
    o.file_prefix = name;
    isocast::write_dicom_series(isocast::make_phantom(name), out, o);
  }
  // The head phantom: keep slices 0 and 56 (128 KiB each), drop the rest.
  const fs::path tmp = out / "head.tmp";
  isocast::DicomWriteOptions o;
  o.file_prefix = "head";
  const auto files = isocast::write_dicom_series(isocast::make_phantom("head"), tmp, o);
  for (std::size_t k : {std::size_t(0), files.size() / 2}) fs::copy_file(files[k], out / files[k].filename());
  fs::remove_all(tmp);
}

void write_volumes(const fs::path& nifti, const fs::path& nrrd) {
  for (const char* name : {"voxel", "cube", "cone"}) {
    const isocast::Volume v = isocast::make_phantom(name);
    isocast::save_volume(v, nifti / (std::string(name) + ".nii"));
    isocast::save_volume(v, nifti / (std::string(name) + ".nii.gz"));
    isocast::save_nrrd(v, nrrd / (std::string(name) + "-raw.nrrd"), isocast::NrrdEncoding::Raw);
    isocast::save_nrrd(v, nrrd / (std::string(name) + "-gzip.nrrd"), isocast::NrrdEncoding::Gzip);
  }
}

void write_scenes(const fs::path& out) {
  const std::vector<std::string> texts = {
      R"({"tissues": [{"iso": 0.5}]})",
      R"({"width": 512, "height": 512,
 "camera": {"projection": "perspective", "position": [0, -400, 0], "look_at": [0, 0, 0],
            "up": [0, 0, 1], "fov_deg": 40},
 "tissues": [{"iso": -500, "color": [1, 0.8, 0.7], "opacity": 0.4},
             {"iso": 400, "hls": {"hue": 40, "saturation": 0.3}}],
 "filter": "trilinear", "gradient": "central",
 "accuracy": {"epsilon_mm": 0.001}, "method": "iso", "exact": false,
 "layers": 2, "cut_planes": [{"point": [0, 0, 0], "normal": [0, -1, 0]}]})",
      R"({"camera": {"projection": "orthographic", "height_mm": 300}, "tissues": [{"iso": 1, "iso_high": 2, "name": "bone"}],
 "filter": {"name": "cubic", "B": 0.333, "C": 0.333}, "gradient": "surface", "accuracy": {"bisections": 4}})",
      R"({"tissues": [{"iso": 3}], "filter": {"name": "quartic", "a": 0.1}, "gradient": "congruent",
 "method": "fixed-step", "step_voxels": 0.5})",
      R"({"tissues": [{"iso": 3, "visible": false}], "filter": "quadratic-bspline", "gradient": "intermediate"})",
      R"({"tissues": [{"iso": 3}], "filter": "quartic3", "exact": true})",
      R"({"tissues": [{"color": [0, 1, 0], "opacity": 0.5}, {"hls": {"hue": 200, "saturation": 1}, "visible": false}],
 "cut_planes": [{"point": [1, 2, 3], "normal": [0, 0, 1]}]})",
      R"({"tissues": [{"visible": true}], "light": {}})",
  };
  for (std::size_t i = 0; i < texts.size(); ++i) write_text(out / ("text_" + std::to_string(i) + ".json"), texts[i]);
  // Nesting at the limit (64 levels) and far past it (100k, 200 KB: the
  // inputs that overflowed the stack before render/json_text.h).
  const auto nested = [](std::size_t n) { return std::string(n, '[') + std::string(n, ']'); };
  write_text(out / "nested_63.json", R"({"tissues": [{"iso": 1}], "x": )" + nested(63) + "}");
  write_text(out / "nested_100k.json", R"({"tissues": )" + nested(100000) + "}");
  // Every accepted scene as scene_to_json writes it (all fields present).
  for (std::size_t i = 0; i < texts.size(); ++i) {
    try {
      write_text(out / ("canonical_" + std::to_string(i) + ".json"), isocast::scene_to_json(isocast::parse_scene(texts[i])));
    } catch (const std::invalid_argument&) {
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: fuzz_make_corpus OUT\n");
    return 2;
  }
  const fs::path out = argv[1];
  for (const char* sub : {"dicom", "nifti", "nrrd", "scene"}) fs::create_directories(out / sub);
  write_dicom(out / "dicom");
  write_volumes(out / "nifti", out / "nrrd");
  write_scenes(out / "scene");
  std::printf("fuzz_make_corpus: wrote %s/{dicom,nifti,nrrd,scene}\n", out.c_str());
  return 0;
}
