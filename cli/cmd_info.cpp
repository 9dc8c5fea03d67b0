// `isocast info PATH`: what a NIfTI / NRRD file or a DICOM folder holds, by
// SeriesNumber (server/series_list.h, as GET /v1/series lists it).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <optional>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cli/command.h"
#include "io/load.h"
#include "server/series_list.h"

namespace isocast::cli {
namespace {

struct InfoOptions {
  std::string path;
  bool json = false;
  std::string series;
  bool allow_nonuniform = false;
  int volume_index = 0;
};

// The LPS direction each index axis points to most: "L", "P", "S" or the
// opposites "R", "A", "I".
std::string orientation(const Mat4& m) {
  static const char* pos = "LPS";
  static const char* neg = "RAI";
  std::string s;
  for (int c = 0; c < 3; ++c) {
    const Vec3 v = m.column(c);
    int best = 0;
    for (int a = 1; a < 3; ++a)
      if (std::abs(v[a]) > std::abs(v[best])) best = a;
    s += v[best] >= 0 ? pos[best] : neg[best];
  }
  return s;
}

// Negative zeros print as 0.
double tidy(double x) { return x == 0 ? 0.0 : x; }

void print_text(const SeriesInfo& s, std::optional<long> number, std::size_t n, std::size_t count) {
  std::ostringstream o;
  o << "series " << n + 1 << " of " << count << ": " << (s.uid ? *s.uid : "(no UID)") << "\n";
  if (number) o << "  number:      " << *number << " (SeriesNumber)\n";
  o
    << "  dims:        " << s.dims[0] << " x " << s.dims[1] << " x " << s.dims[2] << "\n"
    << "  spacing:     " << s.spacing.x << " x " << s.spacing.y << " x " << s.spacing.z << " mm\n"
    << "  orientation: " << orientation(s.affine) << " (direction of +i, +j, +k in LPS)\n"
    << "  affine:      (voxel -> LPS mm)\n";
  for (int r = 0; r < 4; ++r) {
    char row[160];
    std::snprintf(row, sizeof row, "    %12.6f %12.6f %12.6f %12.6f\n", tidy(s.affine(r, 0)),
                  tidy(s.affine(r, 1)), tidy(s.affine(r, 2)), tidy(s.affine(r, 3)));
    o << row;
  }
  o << "  type:        " << to_string(s.type) << "\n"
    << "  modality:    " << (s.modality.empty() ? "(unknown)" : s.modality) << "\n"
    << "  description: " << s.description << "\n"
    << "  files:       " << s.files << "\n"
    << "  confidence:  " << s.confidence << "\n";
  for (const auto& w : s.warnings) o << "  warning: " << w << "\n";
  for (const auto& p : s.problems) o << "  problem: " << p << "\n";
  std::cout << o.str();
}

void run_info(const InfoOptions& opt) {
  LoadOptions load;
  if (!opt.series.empty()) load.series_uid = opt.series;
  load.allow_nonuniform = opt.allow_nonuniform;
  load.volume_index = opt.volume_index;
  std::vector<std::string> unreadable;  // "path: problem"
  const auto series = list_series(opt.path, load, &unreadable);
  if (opt.json) {
    nlohmann::json out = {{"series", nlohmann::json::array()}, {"unreadable", unreadable}};
    for (const auto& s : series) out["series"].push_back(series_json(s.info, s.number));
    // Paths in warnings may hold bytes that are not UTF-8 (descriptions are, io/dicom_text.h).
    std::cout << out.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) << "\n";
  } else {
    std::cout << opt.path << ": " << series.size() << " series\n";
    for (std::size_t n = 0; n < series.size(); ++n) print_text(series[n].info, series[n].number, n, series.size());
    for (const auto& u : unreadable) std::cout << "unreadable file: " << u << "\n";
  }
  // Nothing convert, render or serve would load: a failure, after the listing.
  const auto loadable = std::count_if(series.begin(), series.end(), [](const auto& s) { return s.info.problems.empty(); });
  if (loadable == 0) {
    std::cerr << "isocast: error: " << opt.path << ": no loadable series (" << series.size()
              << " with problems, " << unreadable.size() << " unreadable file(s))\n";
    exit_code() = 1;
  }
}

void add_info_command(CLI::App& app) {
  auto opt = std::make_shared<InfoOptions>();
  CLI::App* cmd = app.add_subcommand("info", "Describe a NIfTI / NRRD file or a DICOM folder");
  cmd->add_option("PATH", opt->path, "NIfTI (.nii, .nii.gz, .hdr), NRRD (.nrrd, .nhdr) or DICOM folder")
      ->required();
  cmd->add_flag("--json", opt->json, "Print one JSON object");
  cmd->add_option("--series", opt->series, "DICOM SeriesInstanceUID to describe");
  cmd->add_flag("--allow-nonuniform", opt->allow_nonuniform,
                "Accept DICOM series with irregular slice spacing");
  cmd->add_option("--volume-index", opt->volume_index, "Volume of a 4D file (from 0)")
      ->check(CLI::NonNegativeNumber);
  cmd->callback([opt] { run_info(*opt); });
}

}  // namespace

ISOCAST_COMMAND("info", add_info_command);

}  // namespace isocast::cli
