// `isocast convert PATH --out FILE`: any loadable volume to NIfTI or NRRD.
#include <algorithm>
#include <cctype>
#include <filesystem>
#include <iostream>
#include <memory>
#include <stdexcept>

#include "cli/command.h"
#include "io/load.h"
#include "io/nrrd.h"

namespace isocast::cli {
namespace {

namespace fs = std::filesystem;

struct ConvertOptions {
  std::string path;
  std::string out;
  std::string series;
  bool allow_nonuniform = false;
  int volume_index = 0;
  std::string nrrd_encoding = "gzip";
};

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// The file of a .hdr/.img pair that is not `p`.
fs::path analyze_partner(const fs::path& p) {
  fs::path q = p;
  const std::string e = p.extension().string();
  if (e == ".hdr") return q.replace_extension(".img");
  if (e == ".img") return q.replace_extension(".hdr");
  return {};
}

bool same_file(const fs::path& a, const fs::path& b) {
  std::error_code ec;
  if (fs::weakly_canonical(a, ec) == fs::weakly_canonical(b, ec)) return true;
  return fs::exists(a, ec) && fs::exists(b, ec) && fs::equivalent(a, b, ec);
}

// Refuses an output that would overwrite the input or land inside an input
// folder (a DICOM series must stay untouched).
void check_output(const fs::path& in, const fs::path& out) {
  std::string n = out.filename().string();
  std::transform(n.begin(), n.end(), n.begin(), [](unsigned char c) { return std::tolower(c); });
  if (!ends_with(n, ".nii") && !ends_with(n, ".nii.gz") && !ends_with(n, ".nrrd"))
    throw std::invalid_argument("--out must end in .nii, .nii.gz or .nrrd: " + out.string());
  if (same_file(in, out) || (!analyze_partner(in).empty() && same_file(analyze_partner(in), out)))
    throw std::invalid_argument("--out " + out.string() + " would overwrite the input");
  std::error_code ec;
  if (fs::is_directory(in, ec)) {
    const fs::path base = fs::weakly_canonical(in, ec);
    const fs::path rel = fs::weakly_canonical(out, ec).lexically_relative(base);
    if (!rel.empty() && *rel.begin() != "..")
      throw std::invalid_argument("--out " + out.string() + " lies inside the input folder");
  }
  if (fs::is_directory(out, ec)) throw std::invalid_argument("--out " + out.string() + " is a folder");
}

void run_convert(const ConvertOptions& opt) {
  check_output(opt.path, opt.out);
  auto progress = make_terminal_progress();
  LoadOptions load;
  if (!opt.series.empty()) load.series_uid = opt.series;
  load.allow_nonuniform = opt.allow_nonuniform;
  load.volume_index = opt.volume_index;
  load.progress = progress.get();
  const Volume v = load_volume(opt.path, load);
  if (progress) progress->done();
  for (const auto& w : v.warnings) std::cerr << "isocast: warning: " << w << "\n";
  std::string lower = opt.out;
  std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ends_with(lower, ".nrrd"))
    save_nrrd(v, opt.out, opt.nrrd_encoding == "raw" ? NrrdEncoding::Raw : NrrdEncoding::Gzip);
  else
    save_volume(v, opt.out);
  std::cout << "wrote " << opt.out << ": " << v.dims[0] << " x " << v.dims[1] << " x " << v.dims[2]
            << " " << to_string(v.type()) << "\n";
}

void add_convert_command(CLI::App& app) {
  auto opt = std::make_shared<ConvertOptions>();
  CLI::App* cmd = app.add_subcommand("convert", "Write a volume as NIfTI (.nii, .nii.gz) or NRRD (.nrrd)");
  cmd->add_option("PATH", opt->path, "NIfTI, NRRD or DICOM folder")->required();
  cmd->add_option("--out", opt->out, "Output FILE.nii.gz, FILE.nii or FILE.nrrd")->required();
  cmd->add_option("--series", opt->series, "DICOM SeriesInstanceUID to convert");
  cmd->add_flag("--allow-nonuniform", opt->allow_nonuniform,
                "Accept DICOM series with irregular slice spacing");
  cmd->add_option("--volume-index", opt->volume_index, "Volume of a 4D file (from 0)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--nrrd-encoding", opt->nrrd_encoding, "NRRD sample encoding")
      ->check(CLI::IsMember({"raw", "gzip"}));
  cmd->callback([opt] { run_convert(*opt); });
}

}  // namespace

ISOCAST_COMMAND("convert", add_convert_command);

}  // namespace isocast::cli
