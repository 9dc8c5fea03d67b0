// `isocast phantom`: write a built-in phantom as a DICOM CT series or a
// NIfTI file, or list the phantoms.
//   isocast phantom --list
//   isocast phantom NAME --out DIR [--format dicom|nifti] [--force]
//                   [--slices N] [--noise HU] [--seed S]
#include <cstdio>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "cli/command.h"
#include "io/error.h"
#include "io/load.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"

namespace isocast::cli {
namespace {

namespace fs = std::filesystem;

struct PhantomCommandOptions {
  std::string name, out, format = "dicom";
  bool list = false, force = false;
  PhantomOptions phantom;
};

void print_list() {
  for (const PhantomInfo& p : phantom_list())
    std::printf("%-12s %s\n", p.name.c_str(), p.description.c_str());
}

// The output folder must be creatable, and empty unless --force.
void prepare_folder(const fs::path& dir, bool force) {
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec))
    throw IoError(dir.string(), "exists and is not a folder");
  if (fs::is_directory(dir, ec) && !fs::is_empty(dir, ec) && !force)
    throw IoError(dir.string(), "folder is not empty (use --force to write into it)");
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) throw IoError(dir.string(), "cannot create folder: " + ec.message());
}

void print_volume(const Volume& v) {
  const Vec3 s = v.spacing();
  const auto [lo, hi] = v.range();
  std::printf("dims %lld x %lld x %lld, spacing %g x %g x %g mm, %s, values %g to %g\n",
              static_cast<long long>(v.dims[0]), static_cast<long long>(v.dims[1]),
              static_cast<long long>(v.dims[2]), s.x, s.y, s.z, to_string(v.type()), lo, hi);
}

void run_phantom(const PhantomCommandOptions& o) {
  if (o.list) return print_list();
  if (o.name.empty()) throw std::invalid_argument("phantom: give a NAME (see --list)");
  if (o.out.empty()) throw std::invalid_argument("phantom: --out DIR is required");
  Volume volume = make_phantom(o.name, o.phantom);  // rejects unknown names first
  const fs::path dir = o.out;
  prepare_folder(dir, o.force);
  std::vector<fs::path> files;
  if (o.format == "dicom") {
    DicomWriteOptions w;
    w.series_description = volume.series_description.empty() ? "isocast phantom " + o.name
                                                             : volume.series_description;
    files = write_dicom_series(volume, dir, w);
  } else {
    const fs::path file = dir / (o.name + ".nii.gz");
    save_volume(volume, file);
    files.push_back(file);
  }
  std::printf("phantom %s: ", o.name.c_str());
  print_volume(volume);
  if (files.size() == 1)
    std::printf("wrote %s\n", files[0].string().c_str());
  else
    std::printf("wrote %zu files in %s (%s ... %s)\n", files.size(), dir.string().c_str(),
                files.front().filename().string().c_str(), files.back().filename().string().c_str());
}

void add_phantom_command(CLI::App& app) {
  auto opt = std::make_shared<PhantomCommandOptions>();
  CLI::App* cmd = app.add_subcommand("phantom", "Write a built-in phantom as DICOM or NIfTI");
  cmd->add_option("NAME", opt->name, "Phantom name (see --list)");
  cmd->add_flag("--list", opt->list, "List the phantoms and exit");
  cmd->add_option("--out", opt->out, "Output folder (DICOM files or NAME.nii.gz go there)");
  cmd->add_option("--format", opt->format, "Output format")
      ->check(CLI::IsMember({"dicom", "nifti"}))
      ->capture_default_str();
  cmd->add_flag("--force", opt->force, "Write into a folder that is not empty");
  cmd->add_option("--slices", opt->phantom.slices, "sphere: number of slices (default 64)")
      ->check(CLI::Range(1, 4096));
  cmd->add_option("--noise", opt->phantom.noise_sigma, "head: Gaussian noise sigma in HU")
      ->check(CLI::Range(0.0, 10000.0));
  cmd->add_option("--seed", opt->phantom.seed, "head: noise seed")->capture_default_str();
  cmd->callback([opt] { run_phantom(*opt); });
}

ISOCAST_COMMAND("phantom", add_phantom_command);

}  // namespace
}  // namespace isocast::cli
